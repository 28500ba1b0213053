// Driving some of a stream's channels and generating the rest (lip-sync in,
// a living face and body around it).
//
// A client sends values for a subset of the model's channels (the mouth
// shapes, the eyes, a body's root path) at time codes on the stream's clock
// (seconds, as FrameChunk.time_codes). Two parts, for the two threads that
// touch them:
//
//   DrivenSamples    the samples waiting, filled by the client's pushes and
//                    read once per frame: the values for the frame at time
//                    t are the samples' linear interpolation around t, or
//                    the newest sample before t held for `hold` seconds
//                    (a late or missing sample is held, then released);
//                    past the hold the channels go back to generation.
//   ChannelFollower  the frame's side: writes the driven values into the
//                    frame after the output stage (clamped to the model's
//                    range) and into the policy's window, so the next step
//                    continues from them and the rest of the frame is
//                    generated around them; chooses tokens that agree with
//                    them (the codebook entry nearest on the driven
//                    channels, with hysteresis); and starts and stops
//                    without a jump: until a channel's output has reached
//                    its driven value it moves towards it by at most 1.5
//                    standard deviations of the data's frame-to-frame
//                    change (the policy's step bound x 0.375), then it is
//                    exact; a released channel goes from its last driven
//                    value to what the policy makes by the same step (the
//                    policy's window following), then it is the policy's.
//
// Neither class is thread-safe; Session keeps DrivenSamples under its lock
// and the follower on the engine thread.
#ifndef UNDRIVEN_ENGINE_MODEL_CHANNEL_DRIVE_H_
#define UNDRIVEN_ENGINE_MODEL_CHANNEL_DRIVE_H_

#include <cstdint>
#include <deque>
#include <utility>
#include <vector>

#include "Eigen/Core"
#include "absl/status/status.h"
#include "engine/model/channel_push.h"
#include "engine/model/motion_model.h"

namespace undriven {

// What the frame at one time is driven with: channel indices and raw values.
struct DrivenTargets {
  std::vector<int> channels;
  Eigen::VectorXf values;  // channels.size()
  bool empty() const { return channels.empty(); }
};

class DrivenSamples {
 public:
  // At most this many samples wait at once, and none more than
  // kMaxAheadSeconds ahead of the frame being made.
  static constexpr int kMaxPending = 4096;
  static constexpr double kMaxAheadSeconds = 600;

  // Adds a push's samples; `now` is the time code of the next frame to be
  // made. A push with other channels than the ones driven replaces them (the
  // dropped ones go back to generation from where they are). InvalidArgument
  // for time codes before the newest sample already pushed (they may not go
  // backwards) or too far ahead; ResourceExhausted past kMaxPending.
  // All-or-nothing. The channels, times and values were checked by the
  // caller (server/request_validation.h).
  absl::Status Push(const ChannelPush& push, double now);
  // The values for the frame at time `t` into `out` (no channels: nothing
  // driven; its storage reused), dropping samples no later frame needs.
  // Times only increase.
  void At(double t, DrivenTargets* out);
  int pending() const { return static_cast<int>(samples_.size()); }
  const std::vector<int>& channels() const { return channels_; }

 private:
  struct Sample {
    double time;
    Eigen::VectorXf values;
  };
  std::vector<int> channels_;
  std::deque<Sample> samples_;
  double hold_ = kDefaultHoldSeconds;
  double newest_ = -1e300;
};

class ChannelFollower {
 public:
  ChannelFollower() = default;
  explicit ChannelFollower(const MotionModel& model);

  // The frame about to be made is driven with `targets` (maybe empty).
  void SetTargets(const DrivenTargets& targets);
  bool driving() const { return !targets_.empty(); }
  // Driving, or a released channel still on its way back to generation.
  bool active() const { return driving() || releasing_ > 0; }
  // The token to make the frame from: `proposed` (what the session's token
  // source chose) while it fits the driven values about as well as the best
  // codebook entry, else that entry, held at least a few frames.
  int ChooseToken(int proposed);
  // After the output stage: the driven channels of `raw` (dim values, raw
  // units) set, moving from `previous` (the frame before, raw) by at most
  // the step limit until caught up, and their normalised values written into
  // `window_col` (the policy's x_{t-1} for the next step).
  void Apply(float* raw, const Eigen::VectorXf& previous, Eigen::Ref<Eigen::VectorXf> window_col);
  // Writes what the last Apply set into `raw` again (after an output stage
  // that ran on the frame Apply made has moved them).
  void Reapply(float* raw) const;
  // Whether channel c is driven, or released and on its way back.
  bool drives(int c) const {
    const size_t u = static_cast<size_t>(c);
    return u < driven_.size() && (driven_[u] || releasing_now_[u]);
  }

 private:
  double Distance(int token) const;  // over the driven channels, normalised units

  Eigen::MatrixXf codes_;  // d x K decoded tokens, normalised
  Eigen::VectorXf mean_, std_, lo_, hi_, step_;
  DrivenTargets targets_;
  Eigen::VectorXf target_norm_;         // targets_, normalised
  std::vector<uint8_t> caught_up_;      // per channel: output reached its driven value
  std::vector<uint8_t> driven_;         // per channel: driven in this frame
  std::vector<uint8_t> releasing_now_;  // per channel: released, not yet back to generation
  int releasing_ = 0;                   // how many are
  std::vector<uint8_t> scratch_;
  std::vector<std::pair<int, float>> applied_;  // the last Apply's (channel, value)
  int chosen_ = -1;  // the token the follower chose last, -1: the source's
  int held_ = 0;     // frames it has been held
};

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_MODEL_CHANNEL_DRIVE_H_
