// A session that outlives the replica holding it (issue 15).
//
//   ResumableSession::Options o;
//   o.on_resume = [](const ResumeEvent& e) { ... };
//   auto s = ResumableSession::Create(&client, request, o);
//   (*s)->Run([&](const v1::FrameChunk& ch) { ...; return keep_going; });
//
// Routing: every call about the session carries the metadata
// "x-undriven-session-key: <key>" (a random 128-bit hex string chosen here),
// which a gRPC-aware proxy hashes on so that Create, Subscribe, PushTokens and
// CloseSession reach the same replica (deploy/nginx/undriven.conf).
//
// Failover: when the stream breaks (UNAVAILABLE: the replica was killed,
// drained or the connection reset; INTERNAL, CANCELLED or an end without a
// status from a proxy whose upstream vanished or shut its calls down; a
// deadline on a replica that held a call), the session is created again through the
// proxy from what this client already has: the last ModelInfo.window frames
// it received (initial_frames: no jump), the next sequence number
// (first_sequence: no gap, no repeat), the same request otherwise (the seed
// moved on by the sequence, so random tokens do not replay), and the pushed
// tokens still queued — or, when none are, the token it was playing for the
// rest of its clip, with the session's own mode as the fallback after it. Each attempt uses a new
// routing key ("<key>.<n>"), so a replica that refuses (draining) is not asked again; attempts back
// off from 50 ms to 1 s for up to Options::give_up. Time codes continue from the last received one
// at the session's fps.
#ifndef UNDRIVEN_CLIENT_RESUME_H_
#define UNDRIVEN_CLIENT_RESUME_H_

#include <deque>
#include <functional>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "client/client.h"

namespace undriven {

struct ResumeEvent {
  std::string old_session, new_session;
  absl::Status cause;             // why the stream broke
  uint64_t next_sequence = 0;     // the first frame the new session sent
  absl::Duration without_frames;  // last frame before the break -> first frame after
  int attempts = 0;               // CreateSession calls it took
};

class ResumableSession {
 public:
  struct Options {
    bool resume = true;
    absl::Duration give_up = absl::Seconds(60);
    // Called on the Run thread before the first chunk of a resumed session.
    std::function<void(const ResumeEvent&)> on_resume;
  };

  // Creates the session through `client` (which must outlive this).
  static absl::StatusOr<std::unique_ptr<ResumableSession>> Create(
      MotionClient* client, const v1::CreateSessionRequest& request, Options options);

  const v1::StreamHeader& header() const { return header_; }
  std::string session_id() const;
  const std::string& routing_key() const { return key_; }
  int resumes() const;

  // Reads frames until `on_chunk` returns false (CANCELLED), the session ends
  // (its final status: OK when closed), or a break cannot be resumed.
  absl::Status Run(const MotionClient::ChunkFn& on_chunk);
  // Thread-safe with Run. Recorded, so a resumed session still plays them.
  absl::StatusOr<int64_t> PushTokens(const std::vector<std::pair<int, int>>& segments,
                                     bool replace);
  absl::StatusOr<uint64_t> Close();

 private:
  ResumableSession(MotionClient* client, v1::CreateSessionRequest request, Options options);
  MotionClient Routed(int attempt) const;
  // Creates the next session after a break; fills `event`.
  absl::Status Recreate(const absl::Status& cause, ResumeEvent* event);

  MotionClient* client_;
  v1::CreateSessionRequest request_;
  Options options_;
  std::string key_;
  v1::StreamHeader header_;
  int dim_ = 0, window_ = 0;
  double fps_ = 30;

  mutable absl::Mutex mu_;
  std::string session_ ABSL_GUARDED_BY(mu_);
  int attempt_ ABSL_GUARDED_BY(mu_) = 0;
  int resumes_ ABSL_GUARDED_BY(mu_) = 0;
  std::deque<std::pair<int, int>> queued_ ABSL_GUARDED_BY(mu_);  // pushed, not yet played

  // Run thread only.
  std::deque<std::vector<float>> last_frames_;
  uint64_t next_sequence_ = 0;
  double last_time_ = -1;
  double time_offset_ = 0;
  bool first_after_resume_ = false;
  int last_token_ = -1, run_length_ = 0;  // the token of the last frame, for how many frames
};

}  // namespace undriven

#endif  // UNDRIVEN_CLIENT_RESUME_H_
