// A crowd: many characters that share one frame stream. Each character is a
// Session (own policy state, seed, token queue, output stage) stepped in the
// engine's batches like any other; what a crowd adds is the transport. Its
// characters are created together, at one fps and one start time, so they
// are all due in the same tick; the engine writes each tick's frames straight
// into a packed block (character-major, raw units) of the crowd's ring, and
// the crowd's stream sends each block as one or more CrowdFrames messages.
//
// Threads: the engine thread fills the ring's next block (BeginTick, Put,
// CommitTick) and owns the members' generation state; everything else is
// guarded by mu_, which the stream reactor (the CrowdSink) shares.
#ifndef UNDRIVEN_SERVER_CROWD_H_
#define UNDRIVEN_SERVER_CROWD_H_

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "Eigen/Core"
#include "absl/status/status.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "proto/undriven/v1/motion.pb.h"
#include "server/liveness.h"
#include "server/session.h"

namespace undriven {

class Crowd;

// The receiving end of a crowd's frames (a stream reactor). Called with the
// crowd's lock held; same rules as FrameSink.
class CrowdSink {
 public:
  virtual ~CrowdSink() = default;
  virtual void OnCrowdReady(Crowd* crowd) = 0;
  virtual void OnReplaced(Crowd* crowd) = 0;
};

// The uint16 code of `value` in [lo, lo + 65535 * scale] (clamped), and back.
inline uint16_t QuantizeValue(float value, float lo, float scale) {
  if (!(scale > 0)) return 0;
  const float q = (value - lo) / scale + 0.5f;
  return q <= 0 ? 0 : q >= 65535.0f ? 65535 : static_cast<uint16_t>(q);
}
inline float DequantizeValue(uint16_t q, float lo, float scale) { return lo + scale * q; }

class Crowd {
 public:
  // `members` were made by the engine for this crowd, in index order, all
  // with the same fps and start time. `ring_ticks`: ticks buffered before
  // the crowd stalls (flow control, as a session's outbox).
  Crowd(std::string id, CrowdOptions options, std::vector<std::shared_ptr<Session>> members,
        int ring_ticks, absl::Time now);

  const std::string& id() const { return id_; }
  const CrowdOptions& options() const { return options_; }
  int count() const { return static_cast<int>(members_.size()); }
  int dim() const { return dim_; }
  double fps() const { return members_[0]->fps(); }
  const std::vector<std::shared_ptr<Session>>& members() const { return members_; }
  Session* member(int i) const { return members_[static_cast<size_t>(i)].get(); }
  const undriven::v1::CrowdHeader& header() const { return header_; }

  // --- any thread ---
  // `sink` takes the stream over, for characters [first, end) (REQUIRES:
  // 0 <= first < end <= count()) or, when `indices` is not empty, for those
  // characters (REQUIRES: strictly ascending, each in [0, count())).
  bool Attach(CrowdSink* sink, absl::Time now, int first, int end, std::vector<int> indices = {})
      ABSL_LOCKS_EXCLUDED(mu_);
  void Detach(CrowdSink* sink, absl::Time now) ABSL_LOCKS_EXCLUDED(mu_);
  // Ends the crowd: ticks still buffered are sent, then `status`.
  void Close(const absl::Status& status) ABSL_LOCKS_EXCLUDED(mu_);
  bool closed() const ABSL_LOCKS_EXCLUDED(mu_);
  uint64_t frames_generated() const ABSL_LOCKS_EXCLUDED(mu_);
  Session::Readiness CheckReady(absl::Time now) ABSL_LOCKS_EXCLUDED(mu_);
  bool ShouldClose(absl::Time now, absl::Duration idle_timeout, absl::Duration stall_timeout,
                   absl::Status* status) const ABSL_LOCKS_EXCLUDED(mu_);

  // --- engine thread ---
  absl::Time DueTime() const { return members_[0]->DueTime(); }
  // How long before DueTime() a tick starts: the last ticks' stepping time,
  // so a large crowd's tick is done by its time, not started at it (frames
  // carry time codes: early is harmless). Set by the engine after each tick.
  absl::Duration lead() const { return lead_; }
  void set_lead(absl::Duration d) { lead_ = d; }
  // Character `index`'s frame of the tick being filled (raw, after the
  // output stage). Lock-free: the block is not visible until CommitTick.
  // Safe from several stepping threads for different indices.
  void Put(int index, const float* raw, int token, int64_t version);
  // Publishes the tick being filled (every character Put) to the stream.
  void CommitTick() ABSL_LOCKS_EXCLUDED(mu_);
  void NotifySink() ABSL_LOCKS_EXCLUDED(mu_);

  // --- with mu_ held (CrowdSink callbacks) ---
  absl::Mutex& mu() ABSL_LOCK_RETURNED(mu_) { return mu_; }
  bool HasFramesLocked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return ready_ > 0; }
  // Fills `out` with the next subscribed characters of the oldest buffered
  // tick (at most max_characters_per_message); true when that finished the
  // tick (its block is free again: the engine may be waiting for it).
  bool TakeLocked(undriven::v1::CrowdFrames* out) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  bool ClosedLocked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return closed_; }
  bool DrainedLocked(absl::Status* status) const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  uint64_t frames_sent_locked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return frames_sent_; }

 private:
  struct Block {
    Eigen::MatrixXf values;  // dim x count
    std::vector<int32_t> tokens;
    std::vector<int64_t> versions;
    uint64_t tick = 0;
  };

  const std::string id_;
  const CrowdOptions options_;
  const std::vector<std::shared_ptr<Session>> members_;
  const int dim_;
  int per_message_;
  Eigen::VectorXf quant_lo_, quant_scale_, quant_inv_;
  // Appends the values of `n` characters (dim floats each, contiguous from
  // `v`) to `out` in the crowd's encoding.
  void PackValues(const float* v, int n, undriven::v1::CrowdFrames* out) const;
  undriven::v1::CrowdHeader header_;
  std::vector<Block> ring_;

  // Engine thread only.
  uint64_t next_tick_ = 0;
  absl::Duration lead_ = absl::ZeroDuration();

  mutable absl::Mutex mu_;
  int head_ ABSL_GUARDED_BY(mu_) = 0;   // oldest committed block
  int ready_ ABSL_GUARDED_BY(mu_) = 0;  // committed blocks not yet sent
  // The subscriber's characters: [sub_first_, sub_end_), or sub_set_ when it
  // is not empty. cursor_: the head block's next character to send (for a
  // set, its position in sub_set_).
  int cursor_ ABSL_GUARDED_BY(mu_) = 0;
  int sub_first_ ABSL_GUARDED_BY(mu_) = 0;
  int sub_end_ ABSL_GUARDED_BY(mu_) = 0;
  std::vector<int> sub_set_ ABSL_GUARDED_BY(mu_);
  CrowdSink* sink_ ABSL_GUARDED_BY(mu_) = nullptr;
  Liveness live_ ABSL_GUARDED_BY(mu_);
  bool closed_ ABSL_GUARDED_BY(mu_) = false;
  absl::Status close_status_ ABSL_GUARDED_BY(mu_);
  uint64_t frames_sent_ ABSL_GUARDED_BY(mu_) = 0;
  uint64_t ticks_committed_ ABSL_GUARDED_BY(mu_) = 0;
};

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_CROWD_H_
