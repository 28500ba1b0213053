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

// One shard's episodes (columns [b0, b0 + bs) of the batch), rolled out on
// its own thread with its own random stream, drawn from the trainer's in
// shard order: the same episodes for any number of threads.
struct PpoTrainer::CollectShard {
  int b0 = 0, bs = 0;
  Rng rng;
  std::vector<Eigen::MatrixXf> X;  // W + T frames, d x bs
  Eigen::MatrixXf win, din, mu;
  Mlp::Workspace pw, vw, dw;
  double mag = 0, hits = 0, steps_alive = 0, terminated = 0;
  double loss_real = 0, loss_corr = 0, loss_div = 0;
};

// One shard's columns of a minibatch: the policy's and the value's gradients.
struct PpoTrainer::UpdateShard {
  int j0 = 0, js = 0;
  Eigen::MatrixXf in, dmu, dv;
  Mlp::Cache pc, vc;
  Mlp::Grads pg, vg;
  double clipped = 0, vloss = 0;
};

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
  const int S = std::max(1, options.shards);
  for (int s = 0; s < std::min(S, options.batch); ++s) {
    auto sh = std::make_unique<CollectShard>();
    const Columns c = ShardColumns(options.batch, std::min(S, options.batch), s);
    sh->b0 = c.first;
    sh->bs = c.count;
    collect_.push_back(std::move(sh));
  }
  for (int s = 0; s < S; ++s) update_.push_back(std::make_unique<UpdateShard>());
}

PpoTrainer::~PpoTrainer() = default;

void PpoTrainer::CollectColumns(CollectShard* sh, Batch* bt) {
  const int T = ppo_.horizon, W = config().window, d = config().dim, n = config().noise_dim;
  const int b0 = sh->b0, bs = sh->bs;
  const RewardWeights& w = options().weights;
  sh->mag = sh->hits = sh->steps_alive = sh->terminated = 0;
  sh->loss_real = sh->loss_corr = sh->loss_div = 0;
  sh->X.resize(W + T);
  for (int i = 0; i < W + T; ++i) {
    if (i < W) {
      sh->X[i] = bt->X[i].middleCols(b0, bs);
    } else {
      sh->X[i].resize(d, bs);
    }
  }
  sh->win.resize(d, W);
  std::vector<bool> alive(bs, true);
  const Mlp& policy = net();
  const Mlp& critic = disc();
  const float mean_bound = bound().mean();
  for (int t = 0; t < T; ++t) {
    for (int b = 0; b < bs; ++b) {
      for (int i = 0; i < W; ++i) sh->win.col(i) = sh->X[t + i].col(b);
      view().AssembleInput(bt->tok[t][b0 + b], sh->win, bt->eps[t].col(b0 + b),
                           bt->inputs[t].col(b0 + b));
    }
    const auto inputs = bt->inputs[t].middleCols(b0, bs);
    sh->mu = policy.Infer(inputs, &sh->pw);
    sh->mag += sh->mu.cwiseAbs().sum();
    sh->mu = (sh->mu.array().colwise() * bound().array()).matrix();
    const Eigen::MatrixXf v = value_.Infer(inputs, &sh->vw);
    for (int b = 0; b < bs; ++b) {
      double lp = 0;
      for (int k = 0; k < d; ++k) {
        const float z = static_cast<float>(sh->rng.Normal());
        bt->actions[t](k, b0 + b) = sh->mu(k, b) + sigma_[k] * z;
        lp -= 0.5 * z * z;
      }
      bt->logp[t][b0 + b] = static_cast<float>(lp);
      bt->val[t][b0 + b] = v(0, b);
    }
    sh->X[W + t] = sh->X[W + t - 1] + bt->actions[t].middleCols(b0, bs);
    DiscInput(sh->X, t, &sh->din);
    const Eigen::MatrixXf o = critic.Infer(sh->din, &sh->dw);
    std::vector<int> got = vqvae().Tokenize(sh->X[W + t]);
    for (int b = 0; b < bs; ++b) {
      const int c = b0 + b;
      if (!alive[b]) {
        bt->rew[t][c] = 0;
        continue;
      }
      const bool hit = got[b] == bt->tok[t][c];
      sh->hits += hit;
      const float r_real = RealismReward(o(0, b));
      const float r_corr = CorrespondenceReward(hit, sh->X[W + t - 1].col(b), sh->X[W + t].col(b),
                                                bt->target_frames[t].col(c), mean_bound);
      const float r_div = n > 0 ? DiversityReward(bt->eps[t].col(c), o.col(b).tail(n)) : 0.0f;
      bt->rew[t][c] = CombinedReward(w, r_real, r_corr, r_div);
      sh->loss_real += r_real;
      sh->loss_corr += r_corr;
      sh->loss_div += r_div;
      sh->steps_alive += 1;
      const bool out = ((sh->X[W + t].col(b) - hi()).array() > ppo_.terminate_margin).any() ||
                       ((sh->X[W + t].col(b) - lo()).array() < -ppo_.terminate_margin).any();
      if (out) {
        bt->done[t][c] = 1;
        alive[b] = false;
        bt->length[c] = t + 1;
        sh->terminated += 1;
      }
    }
  }
}

void PpoTrainer::Collect(Batch* bt, PpoStepStats* st) {
  const int B = options().batch, T = ppo_.horizon, W = config().window, d = config().dim;
  SampleEpisodes(B, T, &bt->X, &bt->tok, &bt->eps, &bt->target_frames);
  bt->inputs.assign(T, Eigen::MatrixXf(config().input_dim(), B));
  bt->actions.assign(T, Eigen::MatrixXf(d, B));
  bt->logp.assign(T, std::vector<float>(B));
  bt->val.assign(T, std::vector<float>(B));
  bt->rew.assign(T, std::vector<float>(B));
  bt->done.assign(T, std::vector<uint8_t>(B, 0));
  bt->length.assign(B, T);
  for (const std::unique_ptr<CollectShard>& sh : collect_) sh->rng.Seed(rng().Next());
  pool().ParallelFor(static_cast<int>(collect_.size()),
                     [&](int s) { CollectColumns(collect_[static_cast<size_t>(s)].get(), bt); });
  for (const std::unique_ptr<CollectShard>& sh : collect_) {
    for (int i = W; i < W + T; ++i) bt->X[i].middleCols(sh->b0, sh->bs) = sh->X[i];
    bt->mag += sh->mag / (static_cast<double>(d) * B);
    bt->hits += sh->hits;
    bt->steps_alive += sh->steps_alive;
    st->terminated += sh->terminated / B;
    st->base.loss_real += sh->loss_real;
    st->base.loss_corr += sh->loss_corr;
    st->base.loss_div += sh->loss_div;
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

void PpoTrainer::UpdateColumns(const Batch& bt, const std::vector<int>& order, int start, int M,
                               UpdateShard* sh) {
  const int d = config().dim, js = sh->js;
  sh->in.resize(config().input_dim(), js);
  sh->dmu.resize(d, js);
  sh->dv.resize(1, js);
  sh->clipped = sh->vloss = 0;
  for (int j = 0; j < js; ++j) {
    const auto [t, b] = bt.index[order[start + sh->j0 + j]];
    sh->in.col(j) = bt.inputs[t].col(b);
  }
  const Mlp& policy = net();
  const Eigen::MatrixXf& th = policy.Forward(sh->in, &sh->pc);  // tanh outputs
  for (int j = 0; j < js; ++j) {
    const int k = order[start + sh->j0 + j];
    const auto [t, b] = bt.index[k];
    // log N(a; mu, sigma) up to a constant, and d logp / d mu = (a - mu) / sigma^2.
    Eigen::VectorXf z =
        (bt.actions[t].col(b) - bound().cwiseProduct(th.col(j))).cwiseQuotient(sigma_);
    const float lp = -0.5f * z.squaredNorm();
    float dl;
    PpoSurrogate(lp, bt.logp[t][b], bt.adv[k], ppo_.clip, &dl);
    sh->clipped += dl == 0.0f;
    // d loss / d tanh = dl * (a - mu) / sigma^2 * bound.
    sh->dmu.col(j) = (dl / M) * z.cwiseQuotient(sigma_).cwiseProduct(bound());
  }
  policy.ZeroGrads(&sh->pg);
  policy.Backward(sh->pc, sh->dmu, &sh->pg, false);
  // The value network's step does not depend on the policy's: both here.
  const Eigen::MatrixXf& vp = value_.Forward(sh->in, &sh->vc);
  for (int j = 0; j < js; ++j) {
    const float err = vp(0, j) - bt.target[order[start + sh->j0 + j]];
    sh->vloss += 0.5 * err * err / M;
    sh->dv(0, j) = err / M;
  }
  value_.ZeroGrads(&sh->vg);
  value_.Backward(sh->vc, sh->dv, &sh->vg, false);
}

void PpoTrainer::UpdateMinibatch(const Batch& bt, const std::vector<int>& order, int start, int M,
                                 double* clipped, double* vloss) {
  const int S = static_cast<int>(update_.size());
  for (int s = 0; s < S; ++s) {
    const Columns c = ShardColumns(M, S, s);
    update_[static_cast<size_t>(s)]->j0 = c.first;
    update_[static_cast<size_t>(s)]->js = c.count;
  }
  pool().ParallelFor(
      S, [&](int s) { UpdateColumns(bt, order, start, M, update_[static_cast<size_t>(s)].get()); });
  net().ZeroGrad();
  value_.ZeroGrad();
  for (const std::unique_ptr<UpdateShard>& sh : update_) {
    net().AddGrads(sh->pg);
    value_.AddGrads(sh->vg);
    *clipped += sh->clipped;
    *vloss += sh->vloss;
  }
  optimizer().Step();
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
