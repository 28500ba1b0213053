// Free-running generation by the low-level policy alone (normalised frames,
// no output stage or head model): what the trainers measure while a model
// is being made (rollout statistics, the recorded held-out score). Frames
// as clients get them come from the engine's pipeline instead
// (engine/model/motion_stream.h: MakeStreamRollouts).
#ifndef UNDRIVEN_ENGINE_POLICY_GENERATE_H_
#define UNDRIVEN_ENGINE_POLICY_GENERATE_H_

#include <functional>
#include <memory>
#include <vector>

#include "Eigen/Core"
#include "engine/data/dataset.h"
#include "engine/policy/policy.h"
#include "engine/tokens/token_source.h"

namespace undriven {

struct Rollouts {
  std::vector<Eigen::MatrixXf> frames;   // per sequence, d x length, normalised
  std::vector<std::vector<int>> tokens;  // the token asked for at each frame
};

// Makes a token source for sequence i.
using TokenSourceFactory = std::function<std::unique_ptr<TokenSource>(int i)>;

// `seqs` sequences of `length` frames, each starting from a random real
// window of `start_clips` (normalised), batched through Step().
Rollouts GeneratePolicyRollouts(const LowLevelPolicy& policy,
                                const std::vector<MotionClip>& start_clips, int seqs, int length,
                                const TokenSourceFactory& tokens, uint64_t seed);

// Share of frames whose token Q(E(x_t)) is the one asked for.
double HitRate(const VqVae& vqvae, const Rollouts& r);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_POLICY_GENERATE_H_
