// MotionEngine: owns the sessions and generates their frames on a thread of
// its own. Each Tick() steps every session that is due with one batched
// policy pass per model version, so per-frame cost is shared across sessions.
//
// Pacing: a paced session's frame n is due at start + n / fps on the engine's
// clock; it is generated at the first tick at or after one tick interval
// before that time (a delay past its time is recorded as lateness, never
// hidden by skipping frames). Unpaced sessions
// run as fast as their outbox drains (flow control).
//
// Tests pass a FakeClock and call Tick() themselves (no thread, no sleeps).
// Thread-safe.
#ifndef UNDRIVEN_SERVER_MOTION_ENGINE_H_
#define UNDRIVEN_SERVER_MOTION_ENGINE_H_

#include <atomic>
#include <map>
#include <memory>
#include <queue>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "server/clock.h"
#include "server/crowd.h"
#include "server/metrics.h"
#include "server/model_manager.h"
#include "server/request_validation.h"
#include "server/session.h"

namespace undriven {

// A non-zero seed from the OS's random bytes: what a request's seed 0 gets
// (the service picks it; the engine takes every seed as it is).
uint64_t NewRandomSeed();

struct EngineOptions {
  int max_sessions = 4096;
  // fps, clip length, top-k, temperature: the limits the service's request
  // checks use too (one set).
  SessionLimits session_limits;
  int outbox_frames = 64;  // frames buffered per session before flow control
  int64_t max_queued_token_frames = 30 * 60 * 10;   // ten minutes at 30 fps
  absl::Duration idle_timeout = absl::Seconds(30);  // unsubscribed sessions are closed after this
  absl::Duration slow_client_timeout =
      absl::Seconds(7);  // a paced outbox full this long ends the session
  // Paced ticks are at least this far apart, so frames of many sessions are
  // generated in one batch. Frames are made up to this long before their
  // time, so the tick quantum makes them early, not late.
  absl::Duration tick_interval = absl::Milliseconds(4);
  // Crowd characters the server animates at most, over all crowds.
  int max_crowd_characters = 65536;
  int crowd_ring_ticks = 8;  // ticks a crowd buffers before its reader stalls it
  // Threads that step a batch: with 2, a helper thread and the engine
  // thread claim chunks of batches of at least parallel_min_batch frames.
  int step_threads = 1;
  int parallel_min_batch = 512;
};

class MotionEngine {
 public:
  // `models`, `clock` and `metrics` (nullable) must outlive the engine.
  MotionEngine(ModelManager* models, const Clock* clock, ServerMetrics* metrics,
               EngineOptions options);
  ~MotionEngine();

  // A new session with a fresh 128-bit random id. `max_per_owner` > 0: at
  // most that many sessions of the same owner (API key).
  absl::StatusOr<std::shared_ptr<Session>> CreateSession(SessionOptions options,
                                                         int max_per_owner = 0);
  // While draining, CreateSession answers UNAVAILABLE (a load balancer moves
  // new sessions elsewhere); running sessions go on.
  void SetDraining(bool draining) { draining_ = draining; }
  std::shared_ptr<Session> Find(const std::string& id) const;
  // A crowd of `options.count` characters (server/crowd.h), each a session
  // made from `options.defaults` and its own overrides, checked as
  // CreateSession checks a session (the error names the character). A crowd
  // counts as one session towards `max_per_owner`; its characters count
  // towards EngineOptions::max_crowd_characters and, when
  // `max_characters_per_owner` > 0, towards that many for its owner (one key
  // cannot take every character from the others).
  absl::StatusOr<std::shared_ptr<Crowd>> CreateCrowd(CrowdOptions options, int max_per_owner = 0,
                                                     int max_characters_per_owner = 0);
  std::shared_ptr<Crowd> FindCrowd(const std::string& id) const;
  absl::StatusOr<uint64_t> CloseCrowd(const std::string& id,
                                      const absl::Status& status = absl::OkStatus());
  int num_crowd_characters() const;
  // Closes and forgets a session; NotFound if unknown.
  absl::StatusOr<uint64_t> CloseSession(const std::string& id,
                                        const absl::Status& status = absl::OkStatus());
  int num_sessions() const;
  int64_t max_queued_token_frames() const { return options_.max_queued_token_frames; }

  // One generation pass at the clock's now: every due session gets one frame
  // (collect the due sessions, choose their tokens, step each model's batch,
  // hand the frames to the writer). Returns the number of frames generated.
  int Tick();
  // True if the last Tick() stepped an unpaced session (more may be ready at once).
  bool last_tick_unpaced() const { return last_tick_unpaced_; }
  // Closes idle and stalled sessions and forgets closed ones.
  void Reap();

  // Runs Tick()/Reap() on an engine thread until Stop(), and a writer thread
  // that hands each tick's frames to their sinks (the gRPC writes), so
  // generation and transport overlap. Without Start(), Tick() notifies the
  // sinks itself before it returns.
  void Start();
  void Stop();
  // Wakes the engine thread (an outbox drained, tokens arrived).
  void Wake();
  // Returns once the writer thread is not inside a batch of writes. A sink's
  // write-completion handler calls it first: gRPC completes a loopback write
  // inside StartWrite and would otherwise wake a completion thread for every
  // write of the batch, which then contends for the session lock the writer
  // holds (measured: ~1 futex wake and context switch per frame). Waiting here
  // parks the completion threads until the batch is written, and they then
  // drain its completions back to back.
  void AwaitWriteBatch() ABSL_LOCKS_EXCLUDED(write_batch_mu_);
  // Closes every session with `status` (shutdown).
  void CloseAll(const absl::Status& status);
  // Closes every session and crowd with an owner that is not in `owners`
  // (keys revoked or replaced); unowned ones (no keys) stay. How many closed.
  int CloseOwnedExcept(const std::set<std::string>& owners, const absl::Status& status);

 private:
  class StepHelper;
  struct Scratch;
  // Checks `o` against the model it names and the engine's limits and fills
  // in what it left to the model; the model to start on.
  absl::StatusOr<std::shared_ptr<const ServableModel>> Resolve(SessionOptions* o) const;
  // Steps due_[start, end) with `sc` and delivers the frames; the number of
  // frames reset (not finite). Any stepping thread.
  int StepRange(size_t start, size_t end, Scratch* sc);
  // StepRange on `chunk` sessions at a time of due_[.., end), claimed from
  // next_chunk_ until none is left: both stepping threads of a split batch
  // run it, so the one that gets more of its core (the other shares it with
  // the writer and gRPC's threads) steps more of the batch. Any stepping
  // thread. Adds the frames it stepped to *frames.
  int StepClaimed(size_t end, size_t chunk, Scratch* sc, size_t* frames);
  void UpdateModeGauges();
  // Tick's stages. Queues the sessions created since the last tick.
  void AdmitNewSessions();
  // Fills due_ with the sessions to step now (paced ones taken off the queue
  // into held_, unpaced ones with room).
  void CollectDue(absl::Time now);
  // The next token of every due session; then due_ grouped by the version
  // each steps with (in first-seen order, moved only when versions interleave).
  void ChooseTokens();
  // One batched step for due_[start, end) (one model version); delivers the frames.
  void StepBatch(size_t start, size_t end, absl::Time now);
  // Puts the paced sessions taken off the queue this tick back at their next
  // due time and sets next_due_.
  void RequeuePaced(absl::Time now);
  // Hands this tick's delivered sessions to their sinks (see Tick()).
  void Notify();
  // When a paced session is taken off the queue: its next frame's time less
  // one tick interval.
  absl::Time QueueKey(const Session& s) const;
  // ResourceExhausted when `owner` would hold more than `max_per_owner` (> 0)
  // crowd characters with `count` more.
  absl::Status CheckOwnerCharactersLocked(const std::string& owner, int count,
                                          int max_per_owner) const
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);

  ModelManager* models_;
  const Clock* clock_;
  ServerMetrics* metrics_;
  const EngineOptions options_;
  mutable absl::Mutex mu_;
  std::map<std::string, std::shared_ptr<Session>> sessions_ ABSL_GUARDED_BY(mu_);
  int mode_counts_[kSessionModes] ABSL_GUARDED_BY(
      mu_) = {};  // sessions_ by SessionModeIndex (the gauges)
  std::map<std::string, int> owner_counts_ ABSL_GUARDED_BY(mu_);  // sessions_ by owner
  // Crowd characters per owner (API key id), for max_characters_per_owner.
  std::map<std::string, int> owner_characters_ ABSL_GUARDED_BY(mu_);
  std::atomic<bool> draining_{false};
  bool stop_ ABSL_GUARDED_BY(mu_) = false;
  bool wake_ ABSL_GUARDED_BY(mu_) = false;
  std::thread thread_;
  // Engine-thread scratch, reused every tick: one workspace per policy, so
  // stepping several models in a tick reallocates nothing.
  struct Scratch {
    StreamStepScratch step;  // StepStreams'
    uint64_t last_tick = 0;  // the last tick that stepped this policy
  };
  std::unique_ptr<StepHelper> helper_;  // step_threads >= 2
  std::atomic<size_t> next_chunk_{0};   // StepClaimed's next chunk of due_
  std::map<const LowLevelPolicy*, Scratch> scratch_;
  // Policies whose first parallel batch gave each thread a chunk (StepBatch).
  std::set<const LowLevelPolicy*> helper_warmed_;
  uint64_t ticks_ = 0;  // ticks that stepped something; scratch unused for 1,024 of them is freed
  // Sessions created since the last tick, for the engine thread to queue.
  std::vector<std::shared_ptr<Session>> new_sessions_ ABSL_GUARDED_BY(mu_);
  // Engine thread only: paced sessions by their next due time (earliest on
  // top), so a tick touches the sessions that are due, not all of them;
  // unpaced sessions, each checked every tick; the paced ones taken this tick.
  struct Due {
    absl::Time time;
    std::shared_ptr<Session> session;
    bool operator>(const Due& o) const { return time > o.time; }
  };
  std::priority_queue<Due, std::vector<Due>, std::greater<Due>> paced_;
  std::vector<std::shared_ptr<Session>> unpaced_;
  struct Held {
    std::shared_ptr<Session> session;
    bool full;  // its outbox was full: not stepped this tick
  };
  std::vector<Held> held_;
  std::vector<std::shared_ptr<Session>>
      due_;  // stepped this tick; their sinks are notified after it
  // ChooseTokens' grouping of due_ by stepping version, kept across ticks.
  std::vector<const ServableModel*> due_models_;
  std::vector<std::shared_ptr<Session>> regrouped_;
  // The writer thread: starts the sinks' writes of each tick's frames.
  std::thread writer_;
  absl::Mutex writer_mu_;
  std::vector<std::shared_ptr<Session>> to_write_ ABSL_GUARDED_BY(writer_mu_);
  bool writer_stop_ ABSL_GUARDED_BY(writer_mu_) = false;
  absl::Mutex write_batch_mu_;                // held by the writer thread while it writes a batch
  std::atomic<std::thread::id> writer_id_{};  // set by the writer thread itself
  // Crowds: by id, those created since the last tick, the paced queue of
  // crowds (one entry per crowd, not per character), those taken this tick.
  std::map<std::string, std::shared_ptr<Crowd>> crowds_ ABSL_GUARDED_BY(mu_);
  int crowd_characters_ ABSL_GUARDED_BY(mu_) = 0;
  std::vector<std::shared_ptr<Crowd>> new_crowds_ ABSL_GUARDED_BY(mu_);
  struct DueCrowdEntry {
    absl::Time time;
    std::shared_ptr<Crowd> crowd;
    bool operator>(const DueCrowdEntry& o) const { return time > o.time; }
  };
  std::priority_queue<DueCrowdEntry, std::vector<DueCrowdEntry>, std::greater<DueCrowdEntry>>
      paced_crowds_;
  struct DueCrowd {
    std::shared_ptr<Crowd> crowd;
    double lateness;  // seconds
  };
  std::vector<DueCrowd> due_crowds_;
  struct HeldCrowd {
    std::shared_ptr<Crowd> crowd;
    bool full;
  };
  std::vector<HeldCrowd> held_crowds_;
  std::vector<std::shared_ptr<Crowd>> to_write_crowds_ ABSL_GUARDED_BY(writer_mu_);
  bool last_tick_unpaced_ = false;
  absl::Time next_due_ = absl::InfinitePast();  // earliest paced due time seen by the last Tick()
};

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_MOTION_ENGINE_H_
