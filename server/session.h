// One animated character: its policy state, its token sources, and the
// frames waiting to be sent.
//
// Threads: the engine thread owns the generation state (policy state, model,
// auto token source, frame counter) and touches it only through the "engine
// thread" methods. Every other field is guarded by mu_, shared by the engine,
// RPC handlers and the stream reactor that sends the frames (its FrameSink).
#ifndef UNDRIVEN_SERVER_SESSION_H_
#define UNDRIVEN_SERVER_SESSION_H_

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "Eigen/Core"
#include "absl/status/status.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "engine/model/channel_drive.h"
#include "engine/model/head_motion.h"
#include "engine/model/motion_stream.h"
#include "engine/policy/policy.h"
#include "engine/tokens/token_source.h"
#include "proto/undriven/v1/motion.pb.h"
#include "server/frame_outbox.h"
#include "server/liveness.h"
#include "server/model_manager.h"
#include "server/session_options.h"

namespace undriven {

class Session;
class Crowd;

// The StreamHeader of a stream of `model`'s frames at `fps` (session_id `id`).
// What plays, as a StreamHeader (and a CrowdHeader) says it.
undriven::v1::Mode HeaderMode(const SessionOptions& o);

undriven::v1::StreamHeader MakeStreamHeader(const std::string& id, const ServableModel& model,
                                            double fps, const SessionOptions& options);

// The receiving end of a session's frames (a stream reactor).
class FrameSink {
 public:
  virtual ~FrameSink() = default;
  // Frames or the final status became available. Called with the session's
  // lock held: must not block or call the session's public methods; use the
  // *Locked accessors.
  virtual void OnSessionReady(Session* session) = 0;
  // A new subscriber took the session over (a client reconnecting while its
  // old stream is not yet gone): the sink ends its stream. Same rules.
  virtual void OnReplaced(Session* session) = 0;
};

class Session {
 public:
  Session(std::string id, SessionOptions options, std::shared_ptr<const ServableModel> model,
          int outbox_capacity, absl::Time now);

  const std::string& id() const { return id_; }
  const SessionOptions& options() const { return options_; }
  bool unpaced() const { return options_.unpaced; }
  double fps() const { return fps_; }

  // --- any thread ---
  // Attaches the one sink, replacing (and ending) the one attached before,
  // if any: the newest subscriber wins, as a reconnecting client needs.
  // False if the session is closed.
  bool Attach(FrameSink* sink, absl::Time now) ABSL_LOCKS_EXCLUDED(mu_);
  void Detach(FrameSink* sink, absl::Time now) ABSL_LOCKS_EXCLUDED(mu_);
  // Queues client tokens. InvalidArgument for a token outside [0, K) or
  // frames <= 0; ResourceExhausted past `max_queued_frames`. All-or-nothing.
  absl::Status PushTokens(const std::vector<std::pair<int, int>>& segments, bool replace,
                          int64_t max_queued_frames, int64_t* queued) ABSL_LOCKS_EXCLUDED(mu_);
  // Plays `action` in `style` (either may be empty = any) from the start of
  // one of its takes, for `frames` frames (0: once through the take), then
  // returns to what the session did before; a later push replaces it.
  // InvalidArgument for a label the model does not know (listing its
  // labels), FailedPrecondition for a model without labels. Returns the
  // frames it will play.
  absl::StatusOr<int64_t> PushAction(const std::string& action, const std::string& style,
                                     int64_t frames) ABSL_LOCKS_EXCLUDED(mu_);
  // Drives some channels (engine/model/channel_drive.h): the push's samples
  // wait for the frames at their time codes, which carry their values; the
  // rest of each frame is generated around them. FailedPrecondition for a
  // closed session or a crowd's character; the rest as DrivenSamples::Push.
  // Returns the samples waiting.
  absl::StatusOr<int> PushChannels(const ChannelPush& push) ABSL_LOCKS_EXCLUDED(mu_);
  // Ends the session: frames still queued are sent, then `status`.
  void Close(const absl::Status& status) ABSL_LOCKS_EXCLUDED(mu_);
  bool closed() const ABSL_LOCKS_EXCLUDED(mu_);
  uint64_t frames_generated() const ABSL_LOCKS_EXCLUDED(mu_);
  // Header of this session's stream (model as of creation).
  const undriven::v1::StreamHeader& header() const { return header_; }
  int codebook_size() const { return codebook_size_; }

  // Whether the engine can step this session now: closed, outbox full (a
  // paced session is then marked stalled from `now`), or ready.
  enum class Readiness { kClosed, kFull, kReady };
  Readiness CheckReady(absl::Time now) ABSL_LOCKS_EXCLUDED(mu_);
  // Whether the reaper should end the session at `now`, and with what:
  // closed (its own status), idle without a subscriber past `idle_timeout`,
  // or a paced outbox full past `stall_timeout`.
  bool ShouldClose(absl::Time now, absl::Duration idle_timeout, absl::Duration stall_timeout,
                   absl::Status* status) const ABSL_LOCKS_EXCLUDED(mu_);

  // --- engine thread: the generation state ---
  // Chooses the next frame's token into the policy state (moving to `latest`
  // at a token boundary when it may) and returns the version to step with.
  const ServableModel& PrepareStep(const std::shared_ptr<const ServableModel>& latest)
      ABSL_LOCKS_EXCLUDED(mu_);
  const ServableModel& stepping_model() const { return *model_; }
  // The frame pipeline's state (engine/model/motion_stream.h): what
  // StepStreams steps.
  MotionStream* stream() { return &*stream_; }
  // When the next frame is generated: its own time, or `lead_` frames earlier
  // when frames go out in groups (see SessionOptions::frames_per_message).
  absl::Time DueTime() const {
    return start_ + absl::Seconds(static_cast<double>(frame_index_ - lead_) / fps_);
  }
  // Appends the frame just made (StepStreams: raw units, finished by the
  // stream; `good`: false when it replaced one that was not finite) to the
  // outbox, or to the crowd's block, with the token PrepareStep chose.
  // Returns `good`. REQUIRES: CheckReady() said kReady this tick.
  bool Deliver(Eigen::Ref<const Eigen::VectorXf> raw, bool good) ABSL_LOCKS_EXCLUDED(mu_);
  // Tells the attached sink that frames are ready (it starts a write).
  void NotifySink() ABSL_LOCKS_EXCLUDED(mu_);
  // Crowd characters: Deliver puts the frame into `crowd`'s tick block at
  // `index` instead of the outbox. Set once, before the first step.
  void SetCrowd(Crowd* crowd, int index) {
    crowd_ = crowd;
    crowd_index_ = index;
  }
  Crowd* crowd() const { return crowd_; }
  // Frame 0 is due at `now` (a crowd's characters: once all are made, so
  // making a large crowd does not put its first ticks behind). Before the
  // session is stepped.
  void RestartClock(absl::Time now) ABSL_LOCKS_EXCLUDED(mu_) {
    start_ = now;
    absl::MutexLock l(&mu_);
    live_.IdleFrom(now);
  }

  // --- with mu_ held (FrameSink callbacks) ---
  absl::Mutex& mu() ABSL_LOCK_RETURNED(mu_) { return mu_; }
  // Moves up to `max` queued frames into `chunk` (paced, open: whole groups
  // of frames_per_message); returns how many.
  int TakeFramesLocked(int max, undriven::v1::FrameChunk* chunk) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  bool HasFramesLocked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return !outbox_.empty(); }
  // True if a message should go out now: a whole group of frames_per_message
  // (paced), any frame (unpaced), or what is left of a closed session.
  bool ReadyToSendLocked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    return !outbox_.empty() && (outbox_.size() >= send_group_ || closed_);
  }
  bool OutboxFullLocked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return outbox_.full(); }
  bool ClosedLocked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return closed_; }
  // Set once the session is closed and every frame was taken.
  bool DrainedLocked(absl::Status* status) const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  uint64_t frames_sent_locked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return frames_sent_; }

 private:
  int ChooseTokenLocked(const std::shared_ptr<const ServableModel>& latest)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void SwitchModel(const std::shared_ptr<const ServableModel>& to)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void MakeAutoSource(TokenSourceChoice source, int first_token);
  // The output stage's root motion for the session's source.
  RootMotion RootMotionOfSource() const;

  const std::string id_;
  const SessionOptions options_;
  double fps_;
  int codebook_size_;  // the same for every version a session may move to
  undriven::v1::StreamHeader header_;

  // Engine thread only.
  std::shared_ptr<const ServableModel> model_;
  std::optional<MotionStream> stream_;  // made in the constructor
  std::unique_ptr<TokenSource> auto_source_;
  uint64_t output_seed_ = 0;
  int64_t frame_index_ = 0;
  absl::Time start_;
  const int lead_;        // frames generated ahead of their time (paced)
  const int send_group_;  // frames per message once caught up
  int last_token_ = 0;
  DrivenTargets drive_now_;  // the driven channels' values this frame, reused frame to frame
  Crowd* crowd_ = nullptr;
  int crowd_index_ = 0;

  mutable absl::Mutex mu_;
  ScriptedTokens scripted_ ABSL_GUARDED_BY(mu_);
  // model_'s model for pushes from other threads (its labels, its token
  // bridges), and a pushed action playing over whatever else makes the
  // tokens, with its frames left (-1: until its take ends).
  std::shared_ptr<const MotionModel> push_model_ ABSL_GUARDED_BY(mu_);
  std::unique_ptr<ClipTokens> action_ ABSL_GUARDED_BY(mu_);
  std::deque<std::pair<int, int>> bridge_ ABSL_GUARDED_BY(mu_);  // into action_'s first token
  int64_t action_left_ ABSL_GUARDED_BY(mu_) = 0;
  uint64_t actions_pushed_ ABSL_GUARDED_BY(mu_) = 0;
  DrivenSamples driven_ ABSL_GUARDED_BY(mu_);
  FrameSink* sink_ ABSL_GUARDED_BY(mu_) = nullptr;
  Liveness live_ ABSL_GUARDED_BY(mu_);
  bool closed_ ABSL_GUARDED_BY(mu_) = false;
  absl::Status close_status_ ABSL_GUARDED_BY(mu_);
  uint64_t frames_sent_ ABSL_GUARDED_BY(mu_) = 0;
  uint64_t frames_generated_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t model_version_ ABSL_GUARDED_BY(mu_) = 0;
  FrameOutbox outbox_ ABSL_GUARDED_BY(mu_);
};

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_SESSION_H_
