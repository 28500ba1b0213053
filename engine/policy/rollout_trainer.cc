#include "engine/policy/rollout_trainer.h"

#include <chrono>
#include <cmath>

#include "engine/policy/discriminator.h"

namespace undriven {
RolloutTrainer::RolloutTrainer(const PolicyConfig& config, std::shared_ptr<const VqVae> vqvae,
                               const std::vector<MotionClip>* train,
                               const RolloutTrainOptions& options)
    : PolicyTrainerBase(config, std::move(vqvae), train, options, options.unroll) {}

RolloutStepStats RolloutTrainer::Step() {
  auto t0 = std::chrono::steady_clock::now();
  const int B = options().batch, U = options().unroll, W = config().window, d = config().dim;
  const int n = config().noise_dim, k = config().latent;
  const RewardWeights& w = options().weights;
  std::vector<Eigen::MatrixXf> X, eps;
  std::vector<std::vector<int>> tok;
  SampleEpisodes(B, U, &X, &tok, &eps);
  // Forward, with the losses' input gradients collected per frame.
  std::vector<Mlp::Cache> pcache(U);
  std::vector<Eigen::MatrixXf> dX(W + U, Eigen::MatrixXf::Zero(d, B));
  Eigen::MatrixXf input(config().input_dim(), B), dwin, dout(1 + n, B);
  RolloutStepStats st;
  double hits = 0, mag = 0;
  const float inv = 1.0f / (static_cast<float>(B) * U);
  for (int t = 0; t < U; ++t) {
    for (int b = 0; b < B; ++b) {
      Eigen::MatrixXf win(d, W);
      for (int i = 0; i < W; ++i) win.col(i) = X[t + i].col(b);
      view().AssembleInput(tok[t][b], win, eps[t].col(b), input.col(b));
    }
    const Eigen::MatrixXf& a = net().Forward(input, &pcache[t]);
    mag += a.cwiseAbs().mean();
    X[W + t] = X[W + t - 1] + (a.array().colwise() * bound().array()).matrix();
    // Discriminator / encoder on (x_{t-W..t-1}, x_t) = X[t .. t+W].
    DiscInput(X, t, &dwin);
    Mlp::Cache dc;
    const Eigen::MatrixXf& o = disc().Forward(dwin, &dc);
    dout.setZero();
    Eigen::MatrixXf target(d, B);
    for (int b = 0; b < B; ++b) target.col(b) = vqvae().code_frames().col(tok[t][b]);
    Eigen::MatrixXf err = X[W + t] - target;
    std::vector<int> got = vqvae().Tokenize(X[W + t]);
    for (int b = 0; b < B; ++b) {
      hits += got[b] == tok[t][b];
      float logit = o(0, b);
      st.loss_real += Softplus(-logit);
      dout(0, b) = w.real * (Sigmoid(logit) - 1.0f) * inv;
      if (n > 0) {
        Eigen::VectorXf e = o.col(b).tail(n) - eps[t].col(b);
        st.loss_div += e.squaredNorm() / n;
        dout.col(b).tail(n) = w.div * 2.0f / n * inv * e;
      }
    }
    st.loss_corr += err.cwiseAbs().sum() / d;
    if (w.real != 0 || w.div != 0) {
      ScatterDiscGrad(disc().Backward(dc, dout), t, &dX);
    }
    if (w.corr != 0)
      dX[W + t] += (w.corr / d * inv) * err.unaryExpr([](float v) {
        return v > 0 ? 1.0f : v < 0 ? -1.0f : 0.0f;
      });
  }
  // Backpropagation through time.
  net().ZeroGrad();
  for (int t = U - 1; t >= 0; --t) {
    const Eigen::MatrixXf& g = dX[W + t];
    dX[W + t - 1] += g;
    Eigen::MatrixXf da = (g.array().colwise() * bound().array()).matrix();
    Eigen::MatrixXf din = net().Backward(pcache[t], da);
    dX[W + t - 1] -= din.middleRows(k, d);  // offset term D(c_q) - x_{t-1}
    for (int i = 0; i < W; ++i) dX[t + i] += din.middleRows(k + d + i * d, d);
  }
  optimizer().Step();
  st.loss_real /= B * U;
  st.loss_div /= B * U;
  st.loss_corr /= static_cast<double>(B) * U;
  st.hit = hits / (static_cast<double>(B) * U);
  st.action_mag = mag / U;
  TrainCritic(X, eps, U, &st);
  st.step = FinishStep();
  st.steps_per_s =
      1.0 / std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return st;
}

}  // namespace undriven
