// What both policy trainers share (the differentiable-rollout trainer and
// PPO): their options and statistics, the data statistics (step bound, range,
// frame-difference scale, the data's tokens), the discriminator / noise
// encoder and its training (eq. 4 with an R1 penalty, eq. 6), episode
// sampling, and model selection by free-running rollouts.
#ifndef UNDRIVEN_ENGINE_POLICY_TRAINER_BASE_H_
#define UNDRIVEN_ENGINE_POLICY_TRAINER_BASE_H_

#include <memory>
#include <vector>

#include "absl/status/status.h"
#include "engine/data/dataset.h"
#include "engine/nn/adam.h"
#include "engine/policy/policy.h"
#include "engine/util/thread_pool.h"

namespace undriven {

struct RewardWeights {
  float real = 1.0f;
  float corr = 1.0f;
  float div = 0.5f;
};

// What the correspondence term pulls a frame towards (eq. 5's target).
//   kToken: the token's decoded frame D(c_q) for every rollout (the paper).
//   kTake:  for a rollout that follows a take's own tokens, the take's own
//           frame (it encodes to that token too, and carries what the token
//           alone cannot: where in the token's cell the actor was); random
//           tokens keep D(c_q). The policy then learns to play a take's token
//           sequence back closer to the take than decoding each token does.
enum class CorrTarget { kToken, kTake };

// A quantile bound's headroom over the change it must allow: tanh reaches
// 1 / 1.1 of its range at a pre-activation of 1.5, not at infinity.
inline constexpr float kStepBoundMargin = 1.1f;

struct RolloutTrainOptions {
  int batch = 128;
  int unroll = 48;
  int steps = 1500;
  float lr = 2e-4f;
  float disc_lr = 2e-4f;
  RewardWeights weights;
  float gradient_penalty = 5.0f;
  int disc_hidden = 256;
  int disc_layers = 2;
  int clip = 20;
  float data_token_prob = 0.5f;
  CorrTarget corr_target = CorrTarget::kToken;
  // The per-channel step bound (delta = bound (.) tanh(P)): 4 x the RMS
  // frame-to-frame change of the training frames, or, where larger,
  // kStepBoundMargin x the `step_bound_quantile` quantile of |change| (0:
  // 4 x RMS alone, the original; 1: the largest change). 4 x RMS is below
  // the changes of fast actions: a dash's upper legs exceed it in half its
  // frames, and a policy that cannot make the step plays a dash at a run's
  // pace (RESULTS 11.12).
  double step_bound_quantile = 0;
  // Balances actions in what the trainer sees: the episodes' start windows
  // and the discriminator's real windows are drawn with a clip's weight its
  // action's share of the training frames to the power -`action_balance`
  // (ActionBalanceWeights; 0: every window alike, the original; 1: every
  // action alike). The discriminator otherwise sees a dash in 1 % of its
  // real windows, a call in 0.3 % (RESULTS 11.13: at 1, with the take
  // target, 19 of 21 actions stream closer to their held-out takes than
  // their own clips shuffled, 18 before).
  double action_balance = 0;
  uint64_t seed = 1;
  int eval_every = 100;
  int eval_seqs = 8;
  int eval_length = 2000;
  bool standardize_pca = false;  // PCA for model selection (true for bodies)
  // Threads a step uses, and the fixed number of shards its batch is cut
  // into (the result depends on `shards`, never on `threads`).
  int threads = 1;
  int shards = 8;
};

struct RolloutStepStats {
  int step = 0;
  double loss_real = 0, loss_corr = 0, loss_div = 0;
  double disc_loss = 0, disc_acc_real = 0, disc_acc_fake = 0, enc_loss = 0;
  double hit = 0;          // share of rollout frames that encode to their token
  double action_mag = 0;   // mean |tanh output|: near 0 means collapse to stillness
  double steps_per_s = 0;  // training steps per second
};

struct RolloutEvalStats {
  int step = 0;
  double fd5 = 0, vel_fd5 = 0, hit = 0;
  double out_of_range =
      0;  // share of values held at the range guard (training range + clamp margin)
  double score = 0;
  bool best = false;
};

class PolicyTrainerBase {
 public:
  RolloutEvalStats Evaluate();
  // The current and best policies (best by Evaluate()).
  std::shared_ptr<const LowLevelPolicy> Current() const;
  std::shared_ptr<const LowLevelPolicy> Best() const;
  const Mlp& discriminator() const { return disc_; }
  // Starts from another policy's network (same config); e.g. PPO from the
  // differentiable-rollout result.
  absl::Status InitPolicy(const LowLevelPolicy& from);
  int steps_done() const { return step_; }
  // Clips the periodic evaluation (model selection) starts from and scores
  // against instead of the training clips: held-out takes, so the kept
  // policy is the one that generalises best. Null: the training clips.
  // `clips` must outlive the trainer.
  void SetSelectionClips(const std::vector<MotionClip>* clips) { selection_ = clips; }

 protected:
  PolicyTrainerBase(const PolicyConfig& config, std::shared_ptr<const VqVae> vqvae,
                    const std::vector<MotionClip>* train, const RolloutTrainOptions& options,
                    int horizon);

  // B episodes of U frames: X[0..W-1] real start windows (d x B each),
  // tok[t][b] the token of frame t, eps[t] the noise (n x B), target[t] the
  // correspondence term's target for frame t (d x B; options().corr_target).
  void SampleEpisodes(int B, int U, std::vector<Eigen::MatrixXf>* X,
                      std::vector<std::vector<int>>* tok, std::vector<Eigen::MatrixXf>* eps,
                      std::vector<Eigen::MatrixXf>* target);
  // Discriminator input of frames X[t..t+W] for every column.
  void DiscInput(const std::vector<Eigen::MatrixXf>& X, int t, Eigen::MatrixXf* in) const;
  // Adds d loss / d X[t..t+W] given d loss / d (discriminator input).
  void ScatterDiscGrad(const Eigen::MatrixXf& g, int t, std::vector<Eigen::MatrixXf>* dX) const;
  // One update of D (real vs the generated windows in X) and of E (eps).
  void TrainCritic(const std::vector<Eigen::MatrixXf>& X, const std::vector<Eigen::MatrixXf>& eps,
                   int U, RolloutStepStats* st);

  // For the derived trainers' steps.
  const PolicyConfig& config() const { return config_; }
  const RolloutTrainOptions& options() const { return options_; }
  const VqVae& vqvae() const { return *vqvae_; }
  // The policy network being trained, and its optimiser (ReplaceOptimizer:
  // other Adam settings, e.g. PPO's).
  Mlp& net() { return net_; }
  Adam& optimizer() { return *adam_; }
  void ReplaceOptimizer(const AdamOptions& options);
  // The discriminator / noise encoder (realism logit, then the noise estimate).
  Mlp& disc() { return disc_; }
  // Per channel (normalised units): the step bound (4 std of frame
  // differences), the std itself, and the training data's range.
  const Eigen::VectorXf& bound() const { return bound_; }
  const Eigen::VectorXf& diff_std() const { return diff_std_; }
  const Eigen::VectorXf& lo() const { return lo_; }
  const Eigen::VectorXf& hi() const { return hi_; }
  Rng& rng() { return rng_; }
  // Config and VQ-VAE without a network: for LowLevelPolicy::AssembleInput.
  const LowLevelPolicy& view() const { return view_; }
  // Counts a finished training step; returns how many there have been.
  int FinishStep() { return ++step_; }
  // The threads a step's shards run on (options().threads of them).
  ThreadPool& pool() { return pool_; }
  // Columns [first, first + count) of shard s when `n` columns are cut into
  // `shards` (the same cut for any number of threads).
  struct Columns {
    int first = 0, count = 0;
  };
  static Columns ShardColumns(int n, int shards, int s) {
    const int first = static_cast<int>(static_cast<int64_t>(n) * s / shards);
    return {first, static_cast<int>(static_cast<int64_t>(n) * (s + 1) / shards) - first};
  }

 private:
  PolicyConfig config_;
  std::shared_ptr<const VqVae> vqvae_;
  const std::vector<MotionClip>* train_;
  const std::vector<MotionClip>* selection_ = nullptr;
  RolloutTrainOptions options_;
  std::vector<std::vector<int>> train_tokens_;
  Eigen::VectorXf bound_, lo_, hi_;
  Eigen::VectorXf diff_std_, inv_diff_std_;  // std of frame differences per channel, and 1 / it
  Mlp net_;
  Mlp disc_;
  std::unique_ptr<Adam> adam_, disc_adam_;
  Rng rng_;
  WindowSampler episode_windows_;
  WindowSampler real_windows_;
  LowLevelPolicy view_;  // config and VQ-VAE, for AssembleInput
  ThreadPool pool_;
  int step_ = 0;
  double best_score_ = 1e300;
  TensorMap best_net_;
  bool have_best_ = false;
};

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_POLICY_TRAINER_BASE_H_
