// The differentiable-rollout trainer ("Ours-R (No RL)" and its unrolled
// variant): the three rewards of eq. 8 used as losses through a free-running
// rollout of U frames, backpropagated through time through the policy and
// the frames it feeds back to itself.
//
// Each step:
//   1. B rollouts start from real windows of W frames. Their tokens follow
//      the data's own tokens (with probability `data_token_prob`) or random
//      tokens switching every `clip` frames, so the policy learns both
//      following real motion and making transitions.
//   2. For t < U: x_t = x_{t-1} + bound (.) tanh(P(s_t)); the losses at t are
//        realism   w_real * softplus(-logit D(x_{t-W..t-1}, x_t))  (non-saturating GAN)
//        corresp.  w_corr * |x_t - D_vq(c_{q_t})|_1 / d          (pull to the token's frame;
//                                                      the take's with CorrTarget::kTake)
//        diversity w_div  * |eps_t - E(x_{t-W..t-1}, x_t)|^2 / n  (eq. 6-7)
//   3. Gradients flow back through D and E into the frames, and through
//      every policy step into earlier frames; one Adam step on the policy.
//   4. D is trained with eq. 4 on real windows vs. detached generated ones,
//      with an R1 gradient penalty on real windows (computed by a central
//      difference of parameter gradients along the input gradient, which
//      needs no second-order backprop); E is trained with eq. 6 on the
//      generated windows.
// U = 1 is the paper's single-step supervised variant.
//
// Threads: the batch is cut into `shards` (8) column ranges whatever
// `threads` is; each shard's rollouts, losses and policy gradient are
// computed on some thread of the pool and summed in shard order, so the
// same seed gives the same parameters, bit for bit, for any thread count.
//
// Every `eval_every` steps it generates free-running rollouts with random
// tokens and keeps the parameters with the best FD-5 + velocity FD-5 against
// the training data (model selection by long rollouts, not by the loss).
#ifndef UNDRIVEN_ENGINE_POLICY_ROLLOUT_TRAINER_H_
#define UNDRIVEN_ENGINE_POLICY_ROLLOUT_TRAINER_H_

#include <memory>
#include <vector>

#include "engine/policy/trainer_base.h"

namespace undriven {

class RolloutTrainer : public PolicyTrainerBase {
 public:
  // `train` are normalised training clips (they must outlive the trainer).
  RolloutTrainer(const PolicyConfig& config, std::shared_ptr<const VqVae> vqvae,
                 const std::vector<MotionClip>* train, const RolloutTrainOptions& options);
  ~RolloutTrainer();

  RolloutStepStats Step();

 private:
  struct Shard;
  void RunShard(Shard* shard, const std::vector<Eigen::MatrixXf>& X,
                const std::vector<std::vector<int>>& tok, const std::vector<Eigen::MatrixXf>& eps,
                const std::vector<Eigen::MatrixXf>& target);

  std::vector<std::unique_ptr<Shard>> shards_;
};

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_POLICY_ROLLOUT_TRAINER_H_
