#include "engine/policy/trainer_base.h"

#include <algorithm>
#include <chrono>
#include <cmath>

#include "engine/metrics/frechet.h"
#include "engine/metrics/pca.h"
#include "engine/policy/discriminator.h"
#include "engine/policy/generate.h"

namespace undriven {
PolicyTrainerBase::PolicyTrainerBase(const PolicyConfig& config, std::shared_ptr<const VqVae> vqvae,
                                     const std::vector<MotionClip>* train,
                                     const RolloutTrainOptions& options, int horizon)
    : config_(config),
      vqvae_(std::move(vqvae)),
      train_(train),
      options_(options),
      rng_(options.seed),
      episode_windows_(train, config.window + horizon),
      real_windows_(train, config.window + 1),
      view_(config, vqvae_, Mlp(), Eigen::VectorXf(), Eigen::VectorXf(), Eigen::VectorXf()),
      pool_(std::max(1, options.threads)) {
  const int d = config.dim;
  // Step bound: 4 x the standard deviation of frame-to-frame differences, per
  // channel, or the margin over a quantile of |difference| where that is larger.
  Eigen::VectorXd sq = Eigen::VectorXd::Zero(d);
  double n = 0;
  const bool quantile = options.step_bound_quantile > 0;
  std::vector<std::vector<float>> changes(quantile ? d : 0);
  lo_ = Eigen::VectorXf::Constant(d, 1e30f);
  hi_ = Eigen::VectorXf::Constant(d, -1e30f);
  for (const MotionClip& c : *train) {
    if (c.num_frames() >= 2) {
      Eigen::MatrixXf diff =
          c.frames.rightCols(c.num_frames() - 1) - c.frames.leftCols(c.num_frames() - 1);
      sq += diff.cast<double>().array().square().matrix().rowwise().sum();
      n += static_cast<double>(diff.cols());
      for (int k = 0; k < static_cast<int>(changes.size()); ++k)
        for (Eigen::Index t = 0; t < diff.cols(); ++t) changes[k].push_back(std::abs(diff(k, t)));
    }
    lo_ = lo_.cwiseMin(c.frames.rowwise().minCoeff());
    hi_ = hi_.cwiseMax(c.frames.rowwise().maxCoeff());
    train_tokens_.push_back(vqvae_->Tokenize(c.frames));
  }
  diff_std_ = (sq / std::max(1.0, n)).cwiseSqrt().cast<float>().cwiseMax(1e-4f);
  bound_ = 4.0f * diff_std_;
  for (int k = 0; k < static_cast<int>(changes.size()); ++k) {
    std::vector<float>& v = changes[k];
    if (v.empty()) continue;
    const double q = std::min(1.0, options.step_bound_quantile);
    const size_t at = static_cast<size_t>(q * static_cast<double>(v.size() - 1));
    std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(at), v.end());
    bound_[k] = std::max(bound_[k], kStepBoundMargin * v[at]);
  }
  inv_diff_std_ = diff_std_.cwiseInverse();
  if (options.action_balance > 0) {
    const std::vector<double> w = ActionBalanceWeights(*train, options.action_balance);
    episode_windows_.SetClipWeights(w);
    real_windows_.SetClipWeights(w);
  }
  Rng init(options.seed + 1);
  net_ = MakePolicyNet(config, &init);
  disc_ = MakeDiscriminator(d, config.window, config.noise_dim, options.disc_hidden,
                            options.disc_layers, &init);
  adam_ = std::make_unique<Adam>(net_.Params(),
                                 AdamOptions{.lr = options.lr, .beta1 = 0.5f, .beta2 = 0.9f});
  disc_adam_ = std::make_unique<Adam>(
      disc_.Params(), AdamOptions{.lr = options.disc_lr, .beta1 = 0.5f, .beta2 = 0.9f});
}

absl::Status PolicyTrainerBase::InitPolicy(const LowLevelPolicy& from) {
  TensorMap t;
  from.net().SaveTo(&t);
  return net_.LoadFrom(t);
}

void PolicyTrainerBase::ReplaceOptimizer(const AdamOptions& options) {
  adam_ = std::make_unique<Adam>(net_.Params(), options);
}

std::shared_ptr<const LowLevelPolicy> PolicyTrainerBase::Current() const {
  return std::make_shared<const LowLevelPolicy>(config_, vqvae_, net_, bound_, lo_, hi_);
}

std::shared_ptr<const LowLevelPolicy> PolicyTrainerBase::Best() const {
  if (!have_best_) return Current();
  Mlp net = net_;
  (void)net.LoadFrom(best_net_);
  return std::make_shared<const LowLevelPolicy>(config_, vqvae_, std::move(net), bound_, lo_, hi_);
}

void PolicyTrainerBase::SampleEpisodes(int B, int U, std::vector<Eigen::MatrixXf>* X,
                                       std::vector<std::vector<int>>* tok,
                                       std::vector<Eigen::MatrixXf>* eps,
                                       std::vector<Eigen::MatrixXf>* target) {
  const int W = config_.window, d = config_.dim, n = config_.noise_dim;
  X->assign(W + U, Eigen::MatrixXf(d, B));
  tok->assign(U, std::vector<int>(B));
  eps->assign(U, Eigen::MatrixXf(n, B));
  target->assign(U, Eigen::MatrixXf(d, B));
  const bool take_target = options_.corr_target == CorrTarget::kTake;
  for (int b = 0; b < B; ++b) {
    auto win = episode_windows_.Sample(&rng_);
    const MotionClip& clip = (*train_)[win.first];
    for (int f = 0; f < W; ++f) (*X)[f].col(b) = clip.frames.col(win.second + f);
    const bool data_tokens = rng_.Uniform() < options_.data_token_prob;
    const int phase = static_cast<int>(rng_.Below(options_.clip));
    int random_token = static_cast<int>(rng_.Below(vqvae_->codebook_size()));
    Eigen::VectorXf noise(n);
    for (int t = 0; t < U; ++t) {
      if (data_tokens) {
        (*tok)[t][b] = train_tokens_[win.first][win.second + W + t];
      } else {
        if (t > 0 && (t + phase) % options_.clip == 0)
          random_token = static_cast<int>(rng_.Below(vqvae_->codebook_size()));
        (*tok)[t][b] = random_token;
      }
      if (t % config_.noise_hold == 0) {
        for (int i = 0; i < n; ++i) noise[i] = static_cast<float>(rng_.Normal());
      }
      (*eps)[t].col(b) = noise;
      (*target)[t].col(b) = data_tokens && take_target ? clip.frames.col(win.second + W + t)
                                                       : vqvae_->code_frames().col((*tok)[t][b]);
    }
  }
}

void PolicyTrainerBase::DiscInput(const std::vector<Eigen::MatrixXf>& X, int t,
                                  Eigen::MatrixXf* in) const {
  const int d = config_.dim, W = config_.window, B = static_cast<int>(X[0].cols());
  in->resize(DiscriminatorInputDim(d, W), B);
  for (int b = 0; b < B; ++b) {
    BuildDiscriminatorInput(
        d, W, inv_diff_std_, [&](int i) { return X[t + i].col(b); }, in->col(b));
  }
}

void PolicyTrainerBase::ScatterDiscGrad(const Eigen::MatrixXf& g, int t,
                                        std::vector<Eigen::MatrixXf>* dX) const {
  const int d = config_.dim, W = config_.window, off = d * (W + 1);
  for (int i = 0; i <= W; ++i) (*dX)[t + i] += g.middleRows(i * d, d);
  for (int i = 1; i <= W; ++i) {
    Eigen::MatrixXf gd =
        (g.middleRows(off + (i - 1) * d, d).array().colwise() * inv_diff_std_.array()).matrix();
    (*dX)[t + i] += gd;
    (*dX)[t + i - 1] -= gd;
  }
}

void PolicyTrainerBase::TrainCritic(const std::vector<Eigen::MatrixXf>& X,
                                    const std::vector<Eigen::MatrixXf>& eps, int U,
                                    RolloutStepStats* stp) {
  RolloutStepStats& st = *stp;
  const int B = static_cast<int>(X[0].cols()), W = config_.window, d = config_.dim,
            n = config_.noise_dim;
  const int din_dim = DiscriminatorInputDim(d, W);
  const RewardWeights& w = options_.weights;
  std::vector<Eigen::MatrixXf> fake(1, Eigen::MatrixXf(din_dim, B));
  std::vector<Eigen::MatrixXf> fake_eps(1, Eigen::MatrixXf(n, B));
  for (int b = 0; b < B; ++b) {
    int t = static_cast<int>(rng_.Below(U));
    BuildDiscriminatorInput(
        d, W, inv_diff_std_, [&](int i) { return X[t + i].col(b); }, fake[0].col(b));
    fake_eps[0].col(b) = eps[t].col(b);
  }
  // Real windows.
  Eigen::MatrixXf real(din_dim, B);
  for (int b = 0; b < B; ++b) {
    auto win = real_windows_.Sample(&rng_);
    const MotionClip& clip = (*train_)[win.first];
    BuildDiscriminatorInput(
        d, W, inv_diff_std_, [&](int i) { return clip.frames.col(win.second + i); }, real.col(b));
  }
  if (w.real != 0 || w.div != 0) {
    Mlp::Cache c;
    // R1 penalty (gamma/2) E|d logit/dx|^2 on real windows: its parameter gradient is
    // (gamma/B) sum_b H_b g_b, a directional derivative of the logit's gradient along g_b,
    // taken as a central difference.
    disc_.ZeroGrad();
    Eigen::MatrixXf ones = Eigen::MatrixXf::Zero(1 + n, B);
    ones.row(0).setOnes();
    disc_.Forward(real, &c);
    Eigen::MatrixXf g = disc_.Backward(c, ones);
    disc_.ZeroGrad();
    if (options_.gradient_penalty > 0 && w.real != 0) {
      const float gmax = std::max(1e-6f, g.colwise().norm().maxCoeff());
      const float h = 1e-2f / gmax;
      Eigen::MatrixXf up = Eigen::MatrixXf::Zero(1 + n, B), down = up;
      up.row(0).setConstant(options_.gradient_penalty / (2 * h * B));
      down.row(0).setConstant(-options_.gradient_penalty / (2 * h * B));
      Eigen::MatrixXf xp = real + h * g, xm = real - h * g;
      disc_.Forward(xp, &c);
      disc_.Backward(c, up, false);
      disc_.Forward(xm, &c);
      disc_.Backward(c, down, false);
    }
    const Eigen::MatrixXf& lr = disc_.Forward(real, &c);
    Eigen::MatrixXf dr = Eigen::MatrixXf::Zero(1 + n, B);
    for (int b = 0; b < B; ++b) {
      st.disc_loss += Softplus(-lr(0, b));
      st.disc_acc_real += lr(0, b) > 0;
      dr(0, b) = (w.real != 0 ? (Sigmoid(lr(0, b)) - 1.0f) : 0.0f) / B;
    }
    disc_.Backward(c, dr, false);
    const Eigen::MatrixXf& lf = disc_.Forward(fake[0], &c);
    Eigen::MatrixXf df = Eigen::MatrixXf::Zero(1 + n, B);
    for (int b = 0; b < B; ++b) {
      st.disc_loss += Softplus(lf(0, b));
      st.disc_acc_fake += lf(0, b) < 0;
      df(0, b) = (w.real != 0 ? Sigmoid(lf(0, b)) : 0.0f) / B;
      if (n > 0) {
        Eigen::VectorXf e = lf.col(b).tail(n) - fake_eps[0].col(b);
        st.enc_loss += e.squaredNorm() / n;
        df.col(b).tail(n) = 2.0f / (n * B) * e;
      }
    }
    disc_.Backward(c, df, false);
    disc_adam_->Step();
    st.disc_loss /= B;
    st.disc_acc_real /= B;
    st.disc_acc_fake /= B;
    st.enc_loss /= B;
  }
}

RolloutEvalStats PolicyTrainerBase::Evaluate() {
  RolloutEvalStats ev;
  ev.step = step_;
  // Selection runs the policy as it is served (with its range guard), and
  // reports how often the guard had to act.
  LowLevelPolicy policy(config_, vqvae_, net_, bound_, lo_, hi_);
  const int K = vqvae_->codebook_size();
  const int clip = options_.clip;
  const std::vector<MotionClip>& against = selection_ != nullptr ? *selection_ : *train_;
  Rollouts r = GeneratePolicyRollouts(
      policy, against, options_.eval_seqs, options_.eval_length,
      [&](int i) { return std::make_unique<RandomTokens>(K, clip, options_.seed * 7919 + i); },
      options_.seed + 99);
  std::vector<Eigen::MatrixXd> gen, ref;
  double out = 0, total = 0;
  for (const auto& f : r.frames) {
    gen.push_back(f.cast<double>());
    const float m = std::max(0.0f, config_.clamp_margin) - 1e-6f;
    out += ((f.colwise() - hi_).array() >= m).count() + ((f.colwise() - lo_).array() <= -m).count();
    total += static_cast<double>(f.size());
  }
  for (const MotionClip& c : against) ref.push_back(c.frames.cast<double>());
  Eigen::MatrixXd all = ConcatFrames(against).cast<double>();
  if (!gen.empty() && !gen[0].allFinite()) {
    ev.fd5 = ev.vel_fd5 = ev.score = 1e30;
    return ev;
  }
  Pca pca = Pca::Fit(all, 20, options_.standardize_pca);
  std::vector<Eigen::MatrixXd> gp, rp;
  for (const auto& g : gen) gp.push_back(pca.Project(g));
  for (const auto& x : ref) rp.push_back(pca.Project(x));
  Rng rng(options_.seed + 5);
  ev.fd5 = FdT(gp, rp, 5, 20000, &rng);
  ev.vel_fd5 = FdT(Differences(gp), Differences(rp), 5, 20000, &rng);
  ev.hit = HitRate(*vqvae_, r);
  ev.out_of_range = out / total;
  ev.score = ev.fd5 + ev.vel_fd5;
  if (std::isfinite(ev.score) && ev.score < best_score_) {
    best_score_ = ev.score;
    best_net_.clear();
    net_.SaveTo(&best_net_);
    have_best_ = true;
    ev.best = true;
  }
  return ev;
}

}  // namespace undriven
