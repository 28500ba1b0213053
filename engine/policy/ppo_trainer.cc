#include "engine/policy/ppo_trainer.h"

#include <chrono>
#include <cmath>
#include <numeric>

#include "engine/policy/discriminator.h"

namespace undriven {
float RealismReward(float logit) { return Sigmoid(logit); }

float CorrespondenceReward(bool hit, const Eigen::Ref<const Eigen::VectorXf>& x_prev,
                           const Eigen::Ref<const Eigen::VectorXf>& x,
                           const Eigen::Ref<const Eigen::VectorXf>& target, float scale) {
  if (hit) return 1.0f;
  const float before = (x_prev - target).cwiseAbs().mean() / scale;
  const float after = (x - target).cwiseAbs().mean() / scale;
  return std::min(0.8f, std::max(-1.0f, before - after));
}

float DiversityReward(const Eigen::Ref<const Eigen::VectorXf>& eps,
                      const Eigen::Ref<const Eigen::VectorXf>& eps_hat) {
  if (eps.size() == 0) return 0.0f;
  return -(eps - eps_hat).squaredNorm() / static_cast<float>(eps.size());
}

void ComputeGae(const std::vector<float>& rewards, const std::vector<float>& values,
                const std::vector<bool>& done, float bootstrap, float gamma, float lambda,
                std::vector<float>* advantages, std::vector<float>* targets) {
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

float PpoSurrogate(float logp_new, float logp_old, float advantage, float clip,
                   float* dloss_dlogp) {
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
                       const std::vector<MotionClip>* train, const RolloutTrainOptions& options,
                       const PpoOptions& ppo)
    : PolicyTrainerBase(config, std::move(vqvae), train, options, ppo.horizon), ppo_(ppo) {
  Rng init(options.seed + 2);
  std::vector<int> sizes = {config.input_dim()};
  for (int i = 0; i < config.layers; ++i) sizes.push_back(config.hidden);
  sizes.push_back(1);
  value_ = Mlp(sizes, Activation::kRelu, Activation::kIdentity, &init, 0.1f, "value");
  value_adam_ = std::make_unique<Adam>(value_.Params(), AdamOptions{.lr = ppo.value_lr});
  sigma_ = ppo.sigma_scale * diff_std();
  // PPO uses plain Adam moments for the policy (the GAN-style betas suit the adversarial losses).
  ReplaceOptimizer(AdamOptions{.lr = options.lr, .max_grad_norm = 1.0f});
}

void PpoTrainer::Collect(Batch* bt, PpoStepStats* st) {
  const int B = options().batch, T = ppo_.horizon, W = config().window, d = config().dim,
            n = config().noise_dim;
  const RewardWeights& w = options().weights;
  SampleEpisodes(B, T, &bt->X, &bt->tok, &bt->eps);
  std::vector<Eigen::MatrixXf>& X = bt->X;
  bt->inputs.assign(T, Eigen::MatrixXf(config().input_dim(), B));
  bt->actions.assign(T, Eigen::MatrixXf(d, B));
  bt->logp.assign(T, std::vector<float>(B));
  bt->val.assign(T, std::vector<float>(B));
  bt->rew.assign(T, std::vector<float>(B));
  bt->done.assign(T, std::vector<bool>(B, false));
  bt->length.assign(B, T);
  std::vector<bool> alive(B, true);
  Mlp::Workspace pw, vw, dw;
  Eigen::MatrixXf win(d, W), din;
  const float mean_bound = bound().mean();
  for (int t = 0; t < T; ++t) {
    for (int b = 0; b < B; ++b) {
      for (int i = 0; i < W; ++i) win.col(i) = X[t + i].col(b);
      view().AssembleInput(bt->tok[t][b], win, bt->eps[t].col(b), bt->inputs[t].col(b));
    }
    Eigen::MatrixXf mu = net().Infer(bt->inputs[t], &pw);
    bt->mag += mu.cwiseAbs().mean();
    mu = (mu.array().colwise() * bound().array()).matrix();
    Eigen::MatrixXf v = value_.Infer(bt->inputs[t], &vw);
    for (int b = 0; b < B; ++b) {
      double lp = 0;
      for (int k = 0; k < d; ++k) {
        const float z = static_cast<float>(rng().Normal());
        bt->actions[t](k, b) = mu(k, b) + sigma_[k] * z;
        lp -= 0.5 * z * z;
      }
      bt->logp[t][b] = static_cast<float>(lp);
      bt->val[t][b] = v(0, b);
    }
    X[W + t] = X[W + t - 1] + bt->actions[t];
    DiscInput(X, t, &din);
    Eigen::MatrixXf o = disc().Infer(din, &dw);
    std::vector<int> got = vqvae().Tokenize(X[W + t]);
    for (int b = 0; b < B; ++b) {
      if (!alive[b]) {
        bt->rew[t][b] = 0;
        continue;
      }
      const bool hit = got[b] == bt->tok[t][b];
      bt->hits += hit;
      const float r_real = RealismReward(o(0, b));
      const float r_corr =
          CorrespondenceReward(hit, X[W + t - 1].col(b), X[W + t].col(b),
                               vqvae().code_frames().col(bt->tok[t][b]), mean_bound);
      const float r_div = n > 0 ? DiversityReward(bt->eps[t].col(b), o.col(b).tail(n)) : 0.0f;
      bt->rew[t][b] = CombinedReward(w, r_real, r_corr, r_div);
      st->base.loss_real += r_real;
      st->base.loss_corr += r_corr;
      st->base.loss_div += r_div;
      bt->steps_alive += 1;
      const bool out = ((X[W + t].col(b) - hi()).array() > ppo_.terminate_margin).any() ||
                       ((X[W + t].col(b) - lo()).array() < -ppo_.terminate_margin).any();
      if (out) {
        bt->done[t][b] = true;
        alive[b] = false;
        bt->length[b] = t + 1;
        st->terminated += 1.0 / B;
      }
    }
  }
}

void PpoTrainer::Advantages(Batch* bt) {
  const int B = options().batch, T = ppo_.horizon, W = config().window, d = config().dim;
  // GAE per episode, bootstrapped at the horizon.
  Eigen::MatrixXf last_input(config().input_dim(), B), win(d, W);
  for (int b = 0; b < B; ++b) {
    for (int i = 0; i < W; ++i) win.col(i) = bt->X[T + i].col(b);
    view().AssembleInput(bt->tok[T - 1][b], win, bt->eps[T - 1].col(b), last_input.col(b));
  }
  Mlp::Workspace vw;
  Eigen::MatrixXf v_last = value_.Infer(last_input, &vw);
  for (int b = 0; b < B; ++b) {
    const int L = bt->length[b];
    std::vector<float> r(L), v(L), a, tg;
    std::vector<bool> dn(L);
    for (int t = 0; t < L; ++t) {
      r[t] = bt->rew[t][b];
      v[t] = bt->val[t][b];
      dn[t] = bt->done[t][b];
    }
    ComputeGae(r, v, dn, dn[L - 1] ? 0.0f : v_last(0, b), ppo_.gamma, ppo_.lambda, &a, &tg);
    for (int t = 0; t < L; ++t) {
      bt->adv.push_back(a[t]);
      bt->target.push_back(tg[t]);
      bt->index.emplace_back(t, b);
    }
  }
  // Advantage normalisation.
  const int N = static_cast<int>(bt->adv.size());
  double mean = std::accumulate(bt->adv.begin(), bt->adv.end(), 0.0) / N, var = 0;
  for (float a : bt->adv) var += (a - mean) * (a - mean);
  const float inv_std = 1.0f / static_cast<float>(std::sqrt(var / N) + 1e-8);
  for (float& a : bt->adv) a = static_cast<float>((a - mean) * inv_std);
}

void PpoTrainer::UpdateMinibatch(const Batch& bt, const std::vector<int>& order, int start, int M,
                                 double* clipped, double* vloss) {
  const int d = config().dim;
  Eigen::MatrixXf mb_in(config().input_dim(), M), dmu(d, M), dv(1, M);
  for (int j = 0; j < M; ++j) {
    const auto [t, b] = bt.index[order[start + j]];
    mb_in.col(j) = bt.inputs[t].col(b);
  }
  net().ZeroGrad();
  Mlp::Cache pc;
  const Eigen::MatrixXf& th = net().Forward(mb_in, &pc);  // tanh outputs
  for (int j = 0; j < M; ++j) {
    const int k = order[start + j];
    const auto [t, b] = bt.index[k];
    // log N(a; mu, sigma) up to a constant, and d logp / d mu = (a - mu) / sigma^2.
    Eigen::VectorXf z =
        (bt.actions[t].col(b) - bound().cwiseProduct(th.col(j))).cwiseQuotient(sigma_);
    const float lp = -0.5f * z.squaredNorm();
    float dl;
    PpoSurrogate(lp, bt.logp[t][b], bt.adv[k], ppo_.clip, &dl);
    *clipped += dl == 0.0f;
    // d loss / d tanh = dl * (a - mu) / sigma^2 * bound.
    dmu.col(j) = (dl / M) * z.cwiseQuotient(sigma_).cwiseProduct(bound());
  }
  net().Backward(pc, dmu, false);
  optimizer().Step();
  value_.ZeroGrad();
  Mlp::Cache vc;
  const Eigen::MatrixXf& vp = value_.Forward(mb_in, &vc);
  for (int j = 0; j < M; ++j) {
    const float err = vp(0, j) - bt.target[order[start + j]];
    *vloss += 0.5 * err * err / M;
    dv(0, j) = err / M;
  }
  value_.Backward(vc, dv, false);
  value_adam_->Step();
}

PpoStepStats PpoTrainer::Step() {
  auto t0 = std::chrono::steady_clock::now();
  PpoStepStats st;
  Batch bt;
  Collect(&bt, &st);
  Advantages(&bt);
  // Mini-epochs of clipped-surrogate and value updates.
  const int N = static_cast<int>(bt.adv.size());
  std::vector<int> order(N);
  std::iota(order.begin(), order.end(), 0);
  const int M = std::min(ppo_.minibatch, N);
  double clipped = 0, vloss = 0;
  int updates = 0;
  for (int e = 0; e < ppo_.mini_epochs; ++e) {
    for (int i = N; i > 1; --i) std::swap(order[i - 1], order[rng().Below(i)]);
    for (int start = 0; start + M <= N; start += M) {
      UpdateMinibatch(bt, order, start, M, &clipped, &vloss);
      ++updates;
    }
  }
  // Discriminator and noise encoder on this iteration's (surviving) windows.
  TrainCritic(bt.X, bt.eps, ppo_.horizon, &st.base);
  const double alive = std::max(1.0, bt.steps_alive);
  st.base.step = FinishStep();
  st.base.loss_real /= alive;
  st.base.loss_corr /= alive;
  st.base.loss_div /= alive;
  st.base.hit = bt.hits / alive;
  st.base.action_mag = bt.mag / ppo_.horizon;
  double total = 0;
  for (const auto& rt : bt.rew) total += std::accumulate(rt.begin(), rt.end(), 0.0);
  st.reward = total / alive;
  st.value_loss = updates ? vloss / updates : 0;
  st.clip_fraction = updates ? clipped / (static_cast<double>(updates) * M) : 0;
  st.entropy = sigma_.array().log().sum() + 0.5 * config().dim * (1.0 + std::log(2.0 * M_PI));
  st.base.steps_per_s =
      1.0 / std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return st;
}

}  // namespace undriven
