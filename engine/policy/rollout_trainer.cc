#include "engine/policy/rollout_trainer.h"

#include <algorithm>
#include <chrono>
#include <cmath>

#include "engine/policy/discriminator.h"

namespace undriven {

// One shard's columns of a step's batch, and everything it computes on its
// own thread: its rollouts, the losses' gradients through them and the
// policy's parameter gradient. Kept across steps (nothing reallocated).
struct RolloutTrainer::Shard {
  int b0 = 0, bs = 0;                  // columns [b0, b0 + bs) of the batch
  std::vector<Eigen::MatrixXf> X, dX;  // W + U frames, d x bs
  std::vector<Mlp::Cache> pcache;      // the policy's, per rollout step
  Mlp::Cache dcache;
  Eigen::MatrixXf input, dwin, dout;
  Mlp::Grads grads;  // the policy's, this shard's columns
  double loss_real = 0, loss_div = 0, loss_corr = 0, hits = 0, mag = 0;
};

RolloutTrainer::RolloutTrainer(const PolicyConfig& config, std::shared_ptr<const VqVae> vqvae,
                               const std::vector<MotionClip>* train,
                               const RolloutTrainOptions& options)
    : PolicyTrainerBase(config, std::move(vqvae), train, options, options.unroll) {
  const int B = options.batch;
  const int S = std::max(1, std::min(options.shards, B));
  for (int s = 0; s < S; ++s) {
    auto sh = std::make_unique<Shard>();
    const Columns c = ShardColumns(B, S, s);
    sh->b0 = c.first;
    sh->bs = c.count;
    shards_.push_back(std::move(sh));
  }
}

RolloutTrainer::~RolloutTrainer() = default;

void RolloutTrainer::RunShard(Shard* sh, const std::vector<Eigen::MatrixXf>& X,
                              const std::vector<std::vector<int>>& tok,
                              const std::vector<Eigen::MatrixXf>& eps,
                              const std::vector<Eigen::MatrixXf>& target) {
  const int B = options().batch, U = options().unroll, W = config().window, d = config().dim;
  const int n = config().noise_dim, k = config().latent;
  const RewardWeights& w = options().weights;
  const int b0 = sh->b0, bs = sh->bs;
  const float inv = 1.0f / (static_cast<float>(B) * U);
  sh->X.resize(W + U);
  sh->dX.resize(W + U);
  for (int i = 0; i < W + U; ++i) {
    if (i < W) {
      sh->X[i] = X[i].middleCols(b0, bs);
    } else {
      sh->X[i].resize(d, bs);
    }
    sh->dX[i].setZero(d, bs);
  }
  sh->pcache.resize(U);
  sh->input.resize(config().input_dim(), bs);
  sh->dout.resize(1 + n, bs);
  sh->loss_real = sh->loss_div = sh->loss_corr = sh->hits = sh->mag = 0;
  const Mlp& policy = net();
  const Mlp& critic = disc();
  Eigen::MatrixXf win(d, W);
  // Forward, with the losses' input gradients collected per frame.
  for (int t = 0; t < U; ++t) {
    for (int b = 0; b < bs; ++b) {
      for (int i = 0; i < W; ++i) win.col(i) = sh->X[t + i].col(b);
      view().AssembleInput(tok[t][b0 + b], win, eps[t].col(b0 + b), sh->input.col(b));
    }
    const Eigen::MatrixXf& a = policy.Forward(sh->input, &sh->pcache[t]);
    sh->mag += a.cwiseAbs().sum();
    sh->X[W + t] = sh->X[W + t - 1] + (a.array().colwise() * bound().array()).matrix();
    // Discriminator / encoder on (x_{t-W..t-1}, x_t) = X[t .. t+W].
    DiscInput(sh->X, t, &sh->dwin);
    const Eigen::MatrixXf& o = critic.Forward(sh->dwin, &sh->dcache);
    sh->dout.setZero();
    Eigen::MatrixXf err = sh->X[W + t] - target[t].middleCols(b0, bs);
    std::vector<int> got = vqvae().Tokenize(sh->X[W + t]);
    for (int b = 0; b < bs; ++b) {
      sh->hits += got[b] == tok[t][b0 + b];
      const float logit = o(0, b);
      sh->loss_real += Softplus(-logit);
      sh->dout(0, b) = w.real * (Sigmoid(logit) - 1.0f) * inv;
      if (n > 0) {
        Eigen::VectorXf e = o.col(b).tail(n) - eps[t].col(b0 + b);
        sh->loss_div += e.squaredNorm() / n;
        sh->dout.col(b).tail(n) = w.div * 2.0f / n * inv * e;
      }
    }
    sh->loss_corr += err.cwiseAbs().sum() / d;
    if (w.real != 0 || w.div != 0) {
      ScatterDiscGrad(critic.BackwardInput(sh->dcache, sh->dout), t, &sh->dX);
    }
    if (w.corr != 0)
      sh->dX[W + t] += (w.corr / d * inv) * err.unaryExpr([](float v) {
        return v > 0 ? 1.0f : v < 0 ? -1.0f : 0.0f;
      });
  }
  // Backpropagation through time, into this shard's gradient.
  policy.ZeroGrads(&sh->grads);
  for (int t = U - 1; t >= 0; --t) {
    const Eigen::MatrixXf& g = sh->dX[W + t];
    sh->dX[W + t - 1] += g;
    Eigen::MatrixXf da = (g.array().colwise() * bound().array()).matrix();
    Eigen::MatrixXf din = policy.Backward(sh->pcache[t], da, &sh->grads);
    sh->dX[W + t - 1] -= din.middleRows(k, d);  // offset term D(c_q) - x_{t-1}
    for (int i = 0; i < W; ++i) sh->dX[t + i] += din.middleRows(k + d + i * d, d);
  }
}

RolloutStepStats RolloutTrainer::Step() {
  auto t0 = std::chrono::steady_clock::now();
  const int B = options().batch, U = options().unroll, W = config().window, d = config().dim;
  std::vector<Eigen::MatrixXf> X, eps, target;
  std::vector<std::vector<int>> tok;
  SampleEpisodes(B, U, &X, &tok, &eps, &target);
  // The shards in parallel; then their gradients and losses in shard order.
  pool().ParallelFor(static_cast<int>(shards_.size()), [&](int s) {
    RunShard(shards_[static_cast<size_t>(s)].get(), X, tok, eps, target);
  });
  RolloutStepStats st;
  double hits = 0, mag = 0;
  net().ZeroGrad();
  for (const std::unique_ptr<Shard>& sh : shards_) {
    net().AddGrads(sh->grads);
    st.loss_real += sh->loss_real;
    st.loss_div += sh->loss_div;
    st.loss_corr += sh->loss_corr;
    hits += sh->hits;
    mag += sh->mag;
    for (int i = W; i < W + U; ++i) X[i].middleCols(sh->b0, sh->bs) = sh->X[i];
  }
  optimizer().Step();
  st.loss_real /= B * U;
  st.loss_div /= B * U;
  st.loss_corr /= static_cast<double>(B) * U;
  st.hit = hits / (static_cast<double>(B) * U);
  st.action_mag = mag / (static_cast<double>(d) * B * U);
  TrainCritic(X, eps, U, &st);
  st.step = FinishStep();
  st.steps_per_s =
      1.0 / std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return st;
}

}  // namespace undriven
