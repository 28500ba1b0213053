#include "engine/policy/ppo_trainer.h"

#include <chrono>
#include <cmath>
#include <numeric>

#include "engine/policy/discriminator.h"

namespace undriven {
namespace {

float Sigmoid(float x) { return 1.0f / (1.0f + std::exp(-x)); }

}  // namespace

float RealismReward(float logit) { return Sigmoid(logit); }

float CorrespondenceReward(bool hit, const Eigen::Ref<const Eigen::VectorXf>& x_prev,
                           const Eigen::Ref<const Eigen::VectorXf>& x, const Eigen::Ref<const Eigen::VectorXf>& target,
                           float scale) {
  if (hit) return 1.0f;
  const float before = (x_prev - target).cwiseAbs().mean() / scale;
  const float after = (x - target).cwiseAbs().mean() / scale;
  return std::min(0.8f, std::max(-1.0f, before - after));
}

float DiversityReward(const Eigen::Ref<const Eigen::VectorXf>& eps, const Eigen::Ref<const Eigen::VectorXf>& eps_hat) {
  if (eps.size() == 0) return 0.0f;
  return -(eps - eps_hat).squaredNorm() / static_cast<float>(eps.size());
}

void ComputeGae(const std::vector<float>& rewards, const std::vector<float>& values, const std::vector<bool>& done,
                float bootstrap, float gamma, float lambda, std::vector<float>* advantages, std::vector<float>* targets) {
  const int T = static_cast<int>(rewards.size());
  advantages->assign(T, 0.0f);
  targets->assign(T, 0.0f);
  float next_value = bootstrap, next_adv = 0.0f;
  for (int t = T - 1; t >= 0; --t) {
    const float nonterminal = done[t] ? 0.0f : 1.0f;
    const float delta = rewards[t] + gamma * next_value * nonterminal - values[t];
    const float a = delta + gamma * lambda * nonterminal * next_adv;
    (*advantages)[t] = a;
    (*targets)[t] = a + values[t];
    next_value = values[t];
    next_adv = a;
  }
}

float PpoSurrogate(float logp_new, float logp_old, float advantage, float clip, float* dloss_dlogp) {
  const float ratio = std::exp(logp_new - logp_old);
  const float unclipped = ratio * advantage;
  const float clipped = std::min(std::max(ratio, 1.0f - clip), 1.0f + clip) * advantage;
  if (unclipped <= clipped) {
    *dloss_dlogp = -advantage * ratio;  // the unclipped branch is the min: it carries the gradient
    return -unclipped;
  }
  *dloss_dlogp = 0.0f;
  return -clipped;
}

PpoTrainer::PpoTrainer(const PolicyConfig& config, std::shared_ptr<const VqVae> vqvae,
                       const std::vector<MotionClip>* train, const RolloutTrainOptions& options, const PpoOptions& ppo)
    : PolicyTrainerBase(config, std::move(vqvae), train, options, ppo.horizon), ppo_(ppo) {
  Rng init(options.seed + 2);
  std::vector<int> sizes = {config.input_dim()};
  for (int i = 0; i < config.layers; ++i) sizes.push_back(config.hidden);
  sizes.push_back(1);
  value_ = Mlp(sizes, Activation::kRelu, Activation::kIdentity, &init, 0.1f, "value");
  value_adam_ = std::make_unique<Adam>(value_.Params(), AdamOptions{.lr = ppo.value_lr});
  sigma_ = ppo.sigma_scale * diff_std_;
  // PPO uses plain Adam moments for the policy (the GAN-style betas suit the adversarial losses).
  adam_ = std::make_unique<Adam>(net_.Params(), AdamOptions{.lr = options.lr, .max_grad_norm = 1.0f});
}

PpoStepStats PpoTrainer::Step() {
  auto t0 = std::chrono::steady_clock::now();
  const int B = options_.batch, T = ppo_.horizon, W = config_.window, d = config_.dim, n = config_.noise_dim;
  const RewardWeights& w = options_.weights;
  std::vector<Eigen::MatrixXf> X, eps;
  std::vector<std::vector<int>> tok;
  SampleEpisodes(B, T, &X, &tok, &eps);
  // Rollout with the current policy. Per step: inputs, actions, log-probs, values, rewards.
  std::vector<Eigen::MatrixXf> inputs(T, Eigen::MatrixXf(config_.input_dim(), B));
  std::vector<Eigen::MatrixXf> actions(T, Eigen::MatrixXf(d, B));
  std::vector<std::vector<float>> logp(T, std::vector<float>(B)), val(T, std::vector<float>(B)),
      rew(T, std::vector<float>(B));
  std::vector<std::vector<bool>> done(T, std::vector<bool>(B, false));
  std::vector<bool> alive(B, true);
  std::vector<int> length(B, T);
  PpoStepStats st;
  double hits = 0, mag = 0, steps_alive = 0;
  Mlp::Workspace pw, vw, dw;
  Eigen::MatrixXf win(d, W), din;
  const float mean_bound = bound_.mean();
  for (int t = 0; t < T; ++t) {
    for (int b = 0; b < B; ++b) {
      for (int i = 0; i < W; ++i) win.col(i) = X[t + i].col(b);
      view_.AssembleInput(tok[t][b], win, eps[t].col(b), inputs[t].col(b));
    }
    Eigen::MatrixXf mu = net_.Infer(inputs[t], &pw);
    mag += mu.cwiseAbs().mean();
    mu = (mu.array().colwise() * bound_.array()).matrix();
    Eigen::MatrixXf v = value_.Infer(inputs[t], &vw);
    for (int b = 0; b < B; ++b) {
      double lp = 0;
      for (int k = 0; k < d; ++k) {
        const float z = static_cast<float>(rng_.Normal());
        actions[t](k, b) = mu(k, b) + sigma_[k] * z;
        lp -= 0.5 * z * z;
      }
      logp[t][b] = static_cast<float>(lp);
      val[t][b] = v(0, b);
    }
    X[W + t] = X[W + t - 1] + actions[t];
    DiscInput(X, t, &din);
    Eigen::MatrixXf o = disc_.Infer(din, &dw);
    std::vector<int> got = vqvae_->Tokenize(X[W + t]);
    for (int b = 0; b < B; ++b) {
      if (!alive[b]) {
        rew[t][b] = 0;
        continue;
      }
      const bool hit = got[b] == tok[t][b];
      hits += hit;
      const float r_real = RealismReward(o(0, b));
      const float r_corr = CorrespondenceReward(hit, X[W + t - 1].col(b), X[W + t].col(b),
                                                vqvae_->code_frames().col(tok[t][b]), mean_bound);
      const float r_div = n > 0 ? DiversityReward(eps[t].col(b), o.col(b).tail(n)) : 0.0f;
      rew[t][b] = CombinedReward(w, r_real, r_corr, r_div);
      st.base.loss_real += r_real;
      st.base.loss_corr += r_corr;
      st.base.loss_div += r_div;
      steps_alive += 1;
      const bool out = ((X[W + t].col(b) - hi_).array() > ppo_.terminate_margin).any() ||
                       ((X[W + t].col(b) - lo_).array() < -ppo_.terminate_margin).any();
      if (out) {
        done[t][b] = true;
        alive[b] = false;
        length[b] = t + 1;
        st.terminated += 1.0 / B;
      }
    }
  }
  // Advantages per episode (GAE), bootstrapped at the horizon.
  Eigen::MatrixXf last_input(config_.input_dim(), B);
  for (int b = 0; b < B; ++b) {
    for (int i = 0; i < W; ++i) win.col(i) = X[T + i].col(b);
    view_.AssembleInput(tok[T - 1][b], win, eps[T - 1].col(b), last_input.col(b));
  }
  Eigen::MatrixXf v_last = value_.Infer(last_input, &vw);
  std::vector<float> adv_all, tgt_all;
  std::vector<std::pair<int, int>> idx;  // (t, b) of each sample
  for (int b = 0; b < B; ++b) {
    const int L = length[b];
    std::vector<float> r(L), v(L), a, tg;
    std::vector<bool> dn(L);
    for (int t = 0; t < L; ++t) {
      r[t] = rew[t][b];
      v[t] = val[t][b];
      dn[t] = done[t][b];
    }
    ComputeGae(r, v, dn, dn[L - 1] ? 0.0f : v_last(0, b), ppo_.gamma, ppo_.lambda, &a, &tg);
    for (int t = 0; t < L; ++t) {
      adv_all.push_back(a[t]);
      tgt_all.push_back(tg[t]);
      idx.emplace_back(t, b);
    }
  }
  // Advantage normalisation.
  const int N = static_cast<int>(adv_all.size());
  double mean = std::accumulate(adv_all.begin(), adv_all.end(), 0.0) / N, var = 0;
  for (float a : adv_all) var += (a - mean) * (a - mean);
  const float inv_std = 1.0f / static_cast<float>(std::sqrt(var / N) + 1e-8);
  for (float& a : adv_all) a = static_cast<float>((a - mean) * inv_std);
  // Mini-epochs of clipped-surrogate and value updates.
  std::vector<int> order(N);
  std::iota(order.begin(), order.end(), 0);
  const int M = std::min(ppo_.minibatch, N);
  Eigen::MatrixXf mb_in(config_.input_dim(), M), dmu(d, M), dv(1, M);
  double clipped = 0, vloss = 0;
  int updates = 0;
  for (int e = 0; e < ppo_.mini_epochs; ++e) {
    for (int i = N; i > 1; --i) std::swap(order[i - 1], order[rng_.Below(i)]);
    for (int start = 0; start + M <= N; start += M) {
      for (int j = 0; j < M; ++j) {
        const auto [t, b] = idx[order[start + j]];
        mb_in.col(j) = inputs[t].col(b);
      }
      net_.ZeroGrad();
      Mlp::Cache pc;
      const Eigen::MatrixXf& th = net_.Forward(mb_in, &pc);  // tanh outputs
      for (int j = 0; j < M; ++j) {
        const int k = order[start + j];
        const auto [t, b] = idx[k];
        // log N(a; mu, sigma) up to a constant, and d logp / d mu = (a - mu) / sigma^2.
        Eigen::VectorXf z = (actions[t].col(b) - bound_.cwiseProduct(th.col(j))).cwiseQuotient(sigma_);
        const float lp = -0.5f * z.squaredNorm();
        float dl;
        PpoSurrogate(lp, logp[t][b], adv_all[k], ppo_.clip, &dl);
        clipped += dl == 0.0f;
        // d loss / d tanh = dl * (a - mu) / sigma^2 * bound.
        dmu.col(j) = (dl / M) * z.cwiseQuotient(sigma_).cwiseProduct(bound_);
      }
      net_.Backward(pc, dmu, false);
      adam_->Step();
      value_.ZeroGrad();
      Mlp::Cache vc;
      const Eigen::MatrixXf& vp = value_.Forward(mb_in, &vc);
      for (int j = 0; j < M; ++j) {
        const float err = vp(0, j) - tgt_all[order[start + j]];
        vloss += 0.5 * err * err / M;
        dv(0, j) = err / M;
      }
      value_.Backward(vc, dv, false);
      value_adam_->Step();
      ++updates;
    }
  }
  // Discriminator and noise encoder on this iteration's (surviving) windows.
  TrainCritic(X, eps, T, &st.base);
  ++step_;
  st.base.step = step_;
  st.base.loss_real /= std::max(1.0, steps_alive);
  st.base.loss_corr /= std::max(1.0, steps_alive);
  st.base.loss_div /= std::max(1.0, steps_alive);
  st.base.hit = hits / std::max(1.0, steps_alive);
  st.base.action_mag = mag / T;
  double total = 0;
  for (const auto& rt : rew) total += std::accumulate(rt.begin(), rt.end(), 0.0);
  st.reward = total / std::max(1.0, steps_alive);
  st.value_loss = updates ? vloss / updates : 0;
  st.clip_fraction = updates ? clipped / (static_cast<double>(updates) * M) : 0;
  st.entropy = sigma_.array().log().sum() + 0.5 * d * (1.0 + std::log(2.0 * M_PI));
  st.base.steps_per_s = 1.0 / std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return st;
}

}  // namespace undriven
