// One stream of a model's frames as a client receives them, and the batched
// step that makes the next frame of many: the one frame pipeline the
// server's sessions and the tools' rollouts share.
//
// Per frame, for every stream of one model version:
//   1. its token (MotionStream::SetToken: the caller's, or the driven
//      channels' nearest code) and its head model's;
//   2. the low-level policy, all streams in one Step (in chunks of
//      LowLevelPolicy::kStepChunk), back to raw units: x = mean + std * x_n;
//   3. the head models, in a Step of their own;
//   4. MotionStream::Finish: driven channels in (before the output stage, so
//      a body's feet pin against a driven root), the output stage (ranges,
//      feet, blinks), the head channels, driven channels again (exact); a
//      frame that is not finite is replaced by the last good one, there and
//      in the policy's window.
//
//   MotionStream s(model, options);
//   s.SetToken(token);
//   StepStreams(model, 1, [&](int) { return &s; }, &scratch,
//               [&](int, Eigen::Ref<Eigen::VectorXf> frame, bool good) { ... });
//
// Thread-compatible: a stream is stepped by one thread at a time; scratch
// is per thread.
#ifndef UNDRIVEN_ENGINE_MODEL_MOTION_STREAM_H_
#define UNDRIVEN_ENGINE_MODEL_MOTION_STREAM_H_

#include <algorithm>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <vector>

#include "Eigen/Core"
#include "engine/data/dataset.h"
#include "engine/model/channel_drive.h"
#include "engine/model/head_motion.h"
#include "engine/model/motion_model.h"
#include "engine/model/output_stage.h"
#include "engine/policy/policy.h"
#include "engine/tokens/token_source.h"

namespace undriven {

class MotionStream {
 public:
  struct Options {
    uint64_t policy_seed = 0;  // the policy's noise
    int first_token = 0;
    // The policy's window to start from, normalised (d x k, oldest first;
    // fewer than the window's columns are padded by the policy).
    Eigen::MatrixXf window;
    uint64_t output_seed = 0;  // the output stage's (blinks)
    RootMotion root_motion = RootMotion::kTokensWhenStill;
    // With a head model: its seed and the raw frames it starts from.
    uint64_t head_seed = 0;
    Eigen::MatrixXf head_initial;
  };

  MotionStream(const MotionModel& model, const Options& options);

  // This frame's token: `proposed`, or the code nearest the driven channels
  // when they call for another (ChannelFollower::ChooseToken); the head
  // model's token too.
  void SetToken(int proposed) {
    state_.token = follow_.ChooseToken(proposed);
    if (head_) head_->ChooseToken();
  }
  int token() const { return state_.token; }

  // The driven channels' targets for this frame (before SetToken).
  void SetDriven(const DrivenTargets& targets) { follow_.SetTargets(targets); }
  // Whether channels are driven now (not counting a release under way).
  bool driving() const { return follow_.driving(); }

  // What the batched step reads and writes.
  PolicyState* policy_state() { return &state_; }
  HeadMotion* head() { return head_ ? &*head_ : nullptr; }

  // Step 4 above on the policy's frame `raw` (raw units; `head_out`: this
  // stream's column of the head policy's step, or null). False when the
  // frame (or the head's) was not finite and was replaced.
  bool Finish(Eigen::Ref<Eigen::VectorXf> raw, const float* head_out);

  // Moves to `to`, a version of the same model (MotionModel::CompatibleWith
  // `from`): the window through raw units into its normalisation, a
  // follower of its own (a drive goes on), its head model (kept, switched,
  // started from the window, or dropped), a new output stage.
  void SwitchTo(const MotionModel& from, const MotionModel& to, uint64_t output_seed,
                uint64_t new_head_seed, RootMotion root_motion);

  const Eigen::VectorXf& last_good() const { return last_good_; }

 private:
  void ResetOutput(const MotionModel& m, uint64_t seed, RootMotion root_motion);

  PolicyState state_;
  ChannelFollower follow_;
  std::optional<OutputStage> output_;
  std::optional<HeadMotion> head_;
  Eigen::VectorXf last_good_;  // the last frame finished, raw
};

// What StepStreams keeps between calls so that a step allocates nothing.
struct StreamStepScratch {
  std::vector<MotionStream*> streams;  // this chunk's
  std::vector<PolicyState*> states, head_states;
  LowLevelPolicy::Workspace ws, head_ws;
  Eigen::MatrixXf out, head_out;
};

// Steps streams 0..n-1 of `model` (stream(i) gives each; every one's token
// set) one frame, steps 2-4 above, and hands each finished frame to
// deliver(i, frame, good) while it is in cache. Returns the frames that were
// replaced.
template <typename StreamAt, typename Deliver>
int StepStreams(const MotionModel& model, size_t n, StreamAt&& stream, StreamStepScratch* sc,
                Deliver&& deliver) {
  constexpr size_t kChunk = LowLevelPolicy::kStepChunk;
  const LowLevelPolicy& policy = *model.policy();
  const bool heads = model.head() != nullptr;  // then every stream of it has one
  int replaced = 0;
  for (size_t c0 = 0; c0 < n; c0 += kChunk) {
    const size_t c1 = std::min(n, c0 + kChunk);
    const Eigen::Index B = static_cast<Eigen::Index>(c1 - c0);
    sc->streams.clear();
    sc->states.clear();
    for (size_t i = c0; i < c1; ++i) {
      MotionStream* s = stream(i);
      sc->streams.push_back(s);
      sc->states.push_back(s->policy_state());
    }
    if (sc->out.rows() != model.dim() || sc->out.cols() < B)
      sc->out.resize(model.dim(), std::max<Eigen::Index>(B, sc->out.cols()));
    policy.Step(sc->states, &sc->ws, &sc->out);
    auto block = sc->out.leftCols(B);
    block.array().colwise() *= model.norm().std.array();
    block.colwise() += model.norm().mean;
    if (heads) {
      sc->head_states.clear();
      for (MotionStream* s : sc->streams) sc->head_states.push_back(s->head()->state());
      if (sc->head_out.rows() != 3 || sc->head_out.cols() < B)
        sc->head_out.resize(3, std::max<Eigen::Index>(B, sc->head_out.cols()));
      model.head()->policy()->Step(sc->head_states, &sc->head_ws, &sc->head_out);
    }
    for (size_t i = c0; i < c1; ++i) {
      const Eigen::Index col = static_cast<Eigen::Index>(i - c0);
      const bool good = sc->streams[static_cast<size_t>(col)]->Finish(
          sc->out.col(col), heads ? sc->head_out.col(col).data() : nullptr);
      if (!good) ++replaced;
      deliver(i, sc->out.col(col), good);
    }
  }
  return replaced;
}

// The tools' streams (evaluation, the trainer's scoring): `seqs` streams of
// `length` frames of `model` made exactly as the server makes a session's,
// each starting from a random real window of `start_clips` (normalised) and
// taking its tokens from tokens(i). Seeds: the windows and the policies'
// noise from `seed`; stream i's output stage from seed * 13 + i (its head
// model's from that ^ 0x4ead, starting from its window).
struct StreamRolloutOptions {
  int seqs = 0, length = 0;
  uint64_t seed = 0;
  std::optional<RootMotion> root_motion;  // none: DefaultRootMotion(false)
};
struct StreamRollouts {
  std::vector<Eigen::MatrixXf> frames;   // per stream, d x length, raw units, as streamed
  std::vector<std::vector<int>> tokens;  // the token each frame was made for
  int replaced = 0;                      // frames that were not finite (replaced)
};
StreamRollouts MakeStreamRollouts(const MotionModel& model,
                                  const std::vector<MotionClip>& start_clips,
                                  const StreamRolloutOptions& options,
                                  const std::function<std::unique_ptr<TokenSource>(int i)>& tokens);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_MODEL_MOTION_STREAM_H_
