// PPO for the low-level policy (paper sec. 4.2, Algorithm 1): the rewards of
// eq. 3, 5, 7 combined by eq. 8, GAE(lambda) advantages and TD(lambda) value
// targets with gamma = 0.98 (eq. 9), a clipped surrogate, advantage
// normalisation and several mini-epochs per iteration.
//
// Actions are Gaussian around the bounded policy mean,
//   a_t ~ N(mu_t, sigma^2),  mu_t = bound (.) tanh(P(s_t)),  sigma = sigma_scale x std(dx)
// per channel (a fixed sigma well below the bound, as the reference attempt
// found stable), and x_t = x_{t-1} + a_t. Rewards per step:
//   r_real = D(x_{t-W..t-1}, x_t)                          (sigmoid, eq. 3)
//   r_corr = 1 if Q(E(x_t)) = q_t, else clip(l1(x_{t-1}, c) - l1(x_t, c), -1, 0.8)
//            with l1 the mean absolute distance to the token's frame (the take's
//            with CorrTarget::kTake) in units of the step bound
//            (eq. 5)
//   r_div  = -|eps - E(x_{t-W..t-1}, x_t)|^2 / n           (eq. 7)
// An episode ends (no bootstrap) when a frame leaves the training range by
// more than `terminate_margin` (normalised units); at the horizon it is
// bootstrapped with V. D and E are trained on each iteration's windows as in
// the differentiable-rollout trainer; model selection is the same.
#ifndef UNDRIVEN_ENGINE_POLICY_PPO_TRAINER_H_
#define UNDRIVEN_ENGINE_POLICY_PPO_TRAINER_H_

#include <cstdint>
#include <memory>
#include <vector>

#include "engine/policy/rollout_trainer.h"

namespace undriven {

struct PpoOptions {
  int horizon = 32;  // steps per episode per iteration
  int mini_epochs = 4;
  int minibatch = 1024;
  float clip = 0.2f;
  float gamma = 0.98f;
  float lambda = 0.95f;
  float sigma_scale = 0.3f;
  float value_lr = 1e-3f;
  float terminate_margin = 1.0f;
};

// GAE(lambda) over one episode segment. rewards[t], values[t] (t < T),
// bootstrap = V(s_T) (0 if the episode terminated at T-1), done[t] = the
// episode ended at t (no value beyond it). Fills advantages and targets (A + V).
void ComputeGae(const std::vector<float>& rewards, const std::vector<float>& values,
                const std::vector<bool>& done, float bootstrap, float gamma, float lambda,
                std::vector<float>* advantages, std::vector<float>* targets);

// The per-step reward terms (eq. 3, 5, 7) and their combination (eq. 8).
float RealismReward(float logit);  // D = sigmoid(logit)
// 1 on a hit; otherwise how much closer x moved to the token's frame (mean |.|
// over channels, in units of `scale`), clipped to [-1, 0.8].
float CorrespondenceReward(bool hit, const Eigen::Ref<const Eigen::VectorXf>& x_prev,
                           const Eigen::Ref<const Eigen::VectorXf>& x,
                           const Eigen::Ref<const Eigen::VectorXf>& target, float scale);
float DiversityReward(const Eigen::Ref<const Eigen::VectorXf>& eps,
                      const Eigen::Ref<const Eigen::VectorXf>& eps_hat);
inline float CombinedReward(const RewardWeights& w, float real, float corr, float div) {
  return w.real * real + w.corr * corr + w.div * div;
}

// The clipped surrogate of one sample: loss = -min(r A, clip(r, 1-e, 1+e) A)
// with r = exp(logp_new - logp_old); returns the loss and d loss / d logp_new.
float PpoSurrogate(float logp_new, float logp_old, float advantage, float clip, float* dloss_dlogp);

struct PpoStepStats {
  RolloutStepStats base;  // reward terms (as means over steps), D stats, hit, |a|
  double reward = 0;      // mean total reward per step
  double value_loss = 0;
  double clip_fraction = 0;
  double terminated = 0;  // share of episodes that left the data range
  double entropy = 0;     // policy entropy per step (nats); fixed sigma keeps it constant
};

class PpoTrainer : public PolicyTrainerBase {
 public:
  PpoTrainer(const PolicyConfig& config, std::shared_ptr<const VqVae> vqvae,
             const std::vector<MotionClip>* train, const RolloutTrainOptions& options,
             const PpoOptions& ppo);

  ~PpoTrainer();

  // One PPO iteration: `options.batch` episodes of `horizon` steps, then
  // updates. The episodes and each minibatch are cut into `options.shards`
  // column shards that run on `options.threads` threads (their gradients
  // summed in shard order): the same seed trains the same parameters for
  // any number of threads.
  PpoStepStats Step();

 private:
  // One iteration's episodes: frames X (W start frames, then one per step),
  // tokens, noise, and per step (t, episode b) the policy input, action,
  // log-probability, value and reward; then advantages and value targets
  // per sample (t, b) in `index`.
  struct Batch {
    std::vector<Eigen::MatrixXf> X, eps, inputs, actions;
    std::vector<Eigen::MatrixXf> target_frames;  // the correspondence term's, per step
    std::vector<std::vector<int>> tok;
    std::vector<std::vector<float>> logp, val, rew;
    std::vector<std::vector<uint8_t>> done;  // bytes: shards write neighbouring columns
    std::vector<int> length;                 // steps until the episode ended (T if it did not)
    double hits = 0, mag = 0, steps_alive = 0;
    std::vector<float> adv, target;
    std::vector<std::pair<int, int>> index;
  };
  struct CollectShard;
  struct UpdateShard;
  // Rolls the current policy out (rewards, termination outside the range),
  // a shard of episodes per task.
  void Collect(Batch* batch, PpoStepStats* stats);
  void CollectColumns(CollectShard* shard, Batch* batch);
  // GAE advantages, normalised, and TD(lambda) targets.
  void Advantages(Batch* batch);
  // One clipped-surrogate step of the policy and one value step on samples order[start, start + M).
  void UpdateMinibatch(const Batch& batch, const std::vector<int>& order, int start, int M,
                       double* clipped, double* value_loss);
  // One shard's columns of that minibatch: its gradients, nothing shared written.
  void UpdateColumns(const Batch& batch, const std::vector<int>& order, int start, int M,
                     UpdateShard* shard);

  PpoOptions ppo_;
  Mlp value_;
  std::unique_ptr<Adam> value_adam_;
  Eigen::VectorXf sigma_;
  std::vector<std::unique_ptr<CollectShard>> collect_;
  std::vector<std::unique_ptr<UpdateShard>> update_;
};

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_POLICY_PPO_TRAINER_H_
