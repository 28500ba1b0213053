#include "engine/policy/policy.h"

#include <algorithm>
#include <cassert>

#include "Eigen/Eigenvalues"
#include "absl/strings/str_cat.h"

namespace undriven {

absl::Status PolicyConfig::Validate() const {
  if (dim <= 0 || latent <= 0)
    return absl::InvalidArgumentError("policy dim and latent must be positive");
  if (window < 1 || window > 256)
    return absl::InvalidArgumentError(
        absl::StrCat("policy window ", window, " out of range (1..256)"));
  if (noise_dim < 0 || noise_dim > 1024)
    return absl::InvalidArgumentError("policy noise_dim out of range");
  if (noise_hold < 1) return absl::InvalidArgumentError("policy noise_hold must be >= 1");
  if (hidden < 1 || layers < 0 || layers > 16)
    return absl::InvalidArgumentError("policy hidden/layers out of range");
  return absl::OkStatus();
}

void PolicyConfig::SaveTo(std::map<std::string, std::string>* c) const {
  (*c)["policy.dim"] = absl::StrCat(dim);
  (*c)["policy.latent"] = absl::StrCat(latent);
  (*c)["policy.window"] = absl::StrCat(window);
  (*c)["policy.noise_dim"] = absl::StrCat(noise_dim);
  (*c)["policy.noise_hold"] = absl::StrCat(noise_hold);
  (*c)["policy.hidden"] = absl::StrCat(hidden);
  (*c)["policy.layers"] = absl::StrCat(layers);
  (*c)["policy.clamp_margin"] = absl::StrCat(clamp_margin);
}

absl::StatusOr<PolicyConfig> PolicyConfig::FromCheckpoint(const Checkpoint& ckpt) {
  PolicyConfig c;
  struct IntField {
    const char* key;
    int* out;
  };
  for (IntField f :
       {IntField{"policy.dim", &c.dim}, IntField{"policy.latent", &c.latent},
        IntField{"policy.window", &c.window}, IntField{"policy.noise_dim", &c.noise_dim},
        IntField{"policy.noise_hold", &c.noise_hold}, IntField{"policy.hidden", &c.hidden},
        IntField{"policy.layers", &c.layers}}) {
    absl::StatusOr<int64_t> v = ckpt.GetInt(f.key);
    if (!v.ok()) return v.status();
    *f.out = static_cast<int>(*v);
  }
  absl::StatusOr<double> m = ckpt.GetDouble("policy.clamp_margin");
  if (!m.ok()) return m.status();
  c.clamp_margin = static_cast<float>(*m);
  if (absl::Status s = c.Validate(); !s.ok()) return s;
  if (c.dim != ckpt.spec.dim()) {
    return absl::InvalidArgumentError(
        absl::StrCat("policy dim ", c.dim, " does not match the ", ckpt.spec.dim(), " features"));
  }
  return c;
}

Mlp MakePolicyNet(const PolicyConfig& config, Rng* rng) {
  std::vector<int> sizes = {config.input_dim()};
  for (int i = 0; i < config.layers; ++i) sizes.push_back(config.hidden);
  sizes.push_back(config.dim);
  // A small last layer: the untrained policy starts near "hold still".
  return Mlp(sizes, Activation::kRelu, Activation::kTanh, rng, 0.1f, "policy.net");
}

LowLevelPolicy::LowLevelPolicy(const PolicyConfig& config, std::shared_ptr<const VqVae> vqvae,
                               Mlp net, Eigen::VectorXf bound, Eigen::VectorXf lo,
                               Eigen::VectorXf hi, PackedMlp::Kernel kernel,
                               PackedMlp::Precision precision, LowRank low_rank)
    : config_(config),
      vqvae_(std::move(vqvae)),
      net_(std::move(net)),
      bound_(std::move(bound)),
      lo_(std::move(lo)),
      hi_(std::move(hi)) {
  // A policy without a network (a trainer's view, for AssembleInput) has no serving form.
  if (net_.num_layers() == 0 || net_.in_dim() != config_.input_dim()) return;
  // First-layer columns of the trained input: [code k | offset d | window d*W | noise n].
  const int k = config_.latent, d = config_.dim, W = config_.window, n = config_.noise_dim;
  const Eigen::MatrixXf& W0 = net_.weight(0);
  const auto w_code = W0.leftCols(k);
  const auto w_offset = W0.middleCols(k, d);
  Eigen::MatrixXf w(W0.rows(), d * W + n);
  w.leftCols(d * W) = W0.middleCols(k + d, d * W);
  w.middleCols(d * (W - 1), d) -=
      w_offset;  // offset = D(c_q) - x_{t-1}, x_{t-1} = window's last frame
  w.rightCols(n) = W0.rightCols(n);
  token_bias_ = w_code * vqvae_->codebook_values() + w_offset * vqvae_->code_frames();
  token_bias_.colwise() += net_.bias(0).col(0);
  serving_ = PackedMlp(net_.WithFirstLayer(std::move(w), Eigen::VectorXf::Zero(W0.rows())), kernel,
                       precision);
  if (low_rank.window < 0 || low_rank.window >= MaxUsefulWindowRank(config_)) low_rank.window = 0;
  if (low_rank.hidden < 0 || low_rank.hidden >= MaxUsefulHiddenRank(config_)) low_rank.hidden = 0;
  if (low_rank.window > 0 || low_rank.hidden > 0) MakeLowRank(low_rank, kernel, precision);
}

int LowLevelPolicy::MaxUsefulWindowRank(const PolicyConfig& config) {
  const int64_t dw = static_cast<int64_t>(config.dim) * config.window;
  // r (d*W + hidden) < hidden * d*W  <=>  r < hidden * d*W / (d*W + hidden).
  return static_cast<int>((config.hidden * dw + dw + config.hidden - 1) / (dw + config.hidden));
}

int LowLevelPolicy::MaxUsefulHiddenRank(const PolicyConfig& config) {
  // r (hidden + hidden) < hidden^2  <=>  r < hidden / 2.
  return config.layers >= 2 ? (config.hidden + 1) / 2 : 0;
}

namespace {

// Running mean and covariance of column samples, in double.
class Moments {
 public:
  explicit Moments(int dim)
      : sum_(Eigen::VectorXd::Zero(dim)), outer_(Eigen::MatrixXd::Zero(dim, dim)) {}
  void Add(const Eigen::MatrixXf& columns) {
    const Eigen::MatrixXd x = columns.cast<double>();
    sum_ += x.rowwise().sum();
    outer_.noalias() += x * x.transpose();
    n_ += x.cols();
  }
  Eigen::VectorXd Mean() const { return sum_ / static_cast<double>(n_); }
  Eigen::MatrixXd Covariance() const {
    const Eigen::VectorXd m = Mean();
    return outer_ / static_cast<double>(n_) - m * m.transpose();
  }

 private:
  Eigen::VectorXd sum_;
  Eigen::MatrixXd outer_;
  int64_t n_ = 0;
};

// The top `rank` principal directions of the samples (dim x rank), and the
// fraction of their variance the other directions hold.
Eigen::MatrixXf PrincipalDirections(const Moments& m, int rank, double* residual) {
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(m.Covariance());
  const Eigen::VectorXd ev = es.eigenvalues().cwiseMax(0.0);  // ascending
  const double total = ev.sum();
  *residual = total > 0 ? ev.head(ev.size() - rank).sum() / total : 0.0;
  return es.eigenvectors().rightCols(rank).cast<float>();
}

// A network of the given layers (weights out x in, biases out), for PackedMlp.
Mlp LayersNet(const std::vector<Eigen::MatrixXf>& w, const std::vector<Eigen::VectorXf>& b,
              Activation hidden, Activation output) {
  std::vector<int> sizes = {static_cast<int>(w[0].cols())};
  for (const Eigen::MatrixXf& l : w) sizes.push_back(static_cast<int>(l.rows()));
  Mlp net(sizes, hidden, output, nullptr, 1.0f, "stage");
  TensorMap t;
  for (size_t l = 0; l < w.size(); ++l) {
    t[absl::StrCat("stage.", l, ".w")] = w[l];
    t[absl::StrCat("stage.", l, ".b")] = b[l];
  }
  const absl::Status s = net.LoadFrom(t);
  assert(s.ok());
  (void)s;
  return net;
}

}  // namespace

void LowLevelPolicy::MakeLowRank(LowRank ranks, PackedMlp::Kernel kernel,
                                 PackedMlp::Precision precision) {
  // Calibration: the exact serving form streams with uniform tokens held 20
  // frames (the random high-level policy), from a fixed seed so a load is
  // reproducible; the first frames, whose windows still hold a repeated
  // start frame, are skipped. Samples: the window term W_win x_window and
  // the second layer's product W_1 h_1 of each session's next input.
  constexpr int kSessions = 64, kFrames = 320, kTokenFrames = 20;
  constexpr uint64_t kCalibrationSeed = 0x10a4a4c0ffeeull;
  const int d = config_.dim, W = config_.window, n = config_.noise_dim;
  const int dw = d * W, hidden = config_.hidden, K = vqvae_->codebook_size();
  const int skip = std::max(2 * W, kTokenFrames);
  const Mlp& exact = serving_.net();  // [window, noise] -> ... (token part in token_bias_)
  const Eigen::MatrixXf w_first = exact.weight(0);
  Rng rng(kCalibrationSeed);
  std::vector<PolicyState> states;
  states.reserve(kSessions);
  for (int i = 0; i < kSessions; ++i)
    states.push_back(NewState(rng.Next(), static_cast<int>(rng.Below(K)), Eigen::MatrixXf()));
  std::vector<PolicyState*> ptrs;
  for (PolicyState& s : states) ptrs.push_back(&s);
  Workspace ws;
  Eigen::MatrixXf out(d, kSessions), inputs(dw + n, kSessions), h1(hidden, kSessions);
  Moments window_term(hidden), second_term(hidden);
  for (int t = 0; t < kFrames; ++t) {
    if (t % kTokenFrames == 0) {
      for (PolicyState& s : states) s.token = static_cast<int>(rng.Below(K));
    }
    Step(ptrs, &ws, &out);
    if (t < skip) continue;
    for (int b = 0; b < kSessions; ++b) {
      inputs.col(b).head(dw) = Eigen::Map<const Eigen::VectorXf>(states[b].window.data(), dw);
      inputs.col(b).tail(n) = states[b].noise;
    }
    if (ranks.window > 0) window_term.Add(w_first.leftCols(dw) * inputs.topRows(dw));
    if (ranks.hidden > 0) {
      h1.noalias() = w_first * inputs;
      for (int b = 0; b < kSessions; ++b) h1.col(b) += token_bias_.col(states[b].token);
      Activate(exact.hidden_activation(), h1);
      second_term.Add(exact.weight(1) * h1);
    }
  }
  // The window projection V (with a window rank), then the first layer over
  // [V x_window, noise] or [window, noise].
  Eigen::MatrixXf first = w_first;
  if (ranks.window > 0) {
    const int r = ranks.window;
    const Eigen::MatrixXf u = PrincipalDirections(window_term, r, &window_residual_);
    // W_win x ~= U U^T W_win (x - mean_x) + W_win mean_x = U (V x) + (I - U U^T) mean.
    const Eigen::VectorXf mean = window_term.Mean().cast<float>();
    token_bias_.colwise() += mean - u * (u.transpose() * mean);
    stages_.push_back(
        {PackedMlp(LayersNet({u.transpose() * w_first.leftCols(dw)}, {Eigen::VectorXf::Zero(r)},
                             Activation::kIdentity, Activation::kIdentity),
                   kernel, precision)});
    first.resize(hidden, r + n);
    first.leftCols(r) = u;
    first.rightCols(n) = w_first.rightCols(n);
  }
  stages_.push_back({PackedMlp(LayersNet({first}, {Eigen::VectorXf::Zero(hidden)},
                                         exact.hidden_activation(), exact.hidden_activation()),
                               kernel, precision),
                     true});
  // V_1 (with a hidden rank), then the rest of the network from V_1 h_1 or h_1.
  std::vector<Eigen::MatrixXf> rest_w;
  std::vector<Eigen::VectorXf> rest_b;
  for (int l = 1; l < exact.num_layers(); ++l) {
    rest_w.push_back(exact.weight(l));
    rest_b.push_back(exact.bias(l).col(0));
  }
  if (ranks.hidden > 0) {
    const int r = ranks.hidden;
    const Eigen::MatrixXf u = PrincipalDirections(second_term, r, &hidden_residual_);
    const Eigen::VectorXf mean = second_term.Mean().cast<float>();
    stages_.push_back({PackedMlp(LayersNet({u.transpose() * rest_w[0]}, {Eigen::VectorXf::Zero(r)},
                                           Activation::kIdentity, Activation::kIdentity),
                                 kernel, precision)});
    rest_b[0] += mean - u * (u.transpose() * mean);
    rest_w[0] = u;
  }
  stages_.push_back(
      {PackedMlp(LayersNet(rest_w, rest_b, exact.hidden_activation(), exact.output_activation()),
                 kernel, precision)});
  low_rank_ = ranks;
}

std::string DescribeLowRank(const LowLevelPolicy& p) {
  std::string out;
  auto part = [&](const char* name, int rank, double residual) {
    if (rank == 0) return;
    absl::StrAppend(&out, out.empty() ? "" : ", ", name, " rank ", rank, " (",
                    absl::SixDigits(100 * residual), " % of its term's variance left out)");
  };
  part("window", p.window_rank(), p.window_residual());
  part("hidden", p.hidden_rank(), p.hidden_residual());
  return out.empty() ? "exact" : out;
}

int64_t LowLevelPolicy::StepMacsPerFrame() const {
  if (stages_.empty()) return serving_.net().MacsPerSample();
  int64_t macs = 0;
  for (const Stage& st : stages_) macs += st.net.net().MacsPerSample();
  return macs;
}

absl::StatusOr<std::shared_ptr<const LowLevelPolicy>> LowLevelPolicy::FromCheckpoint(
    const Checkpoint& ckpt, PackedMlp::Kernel kernel, PackedMlp::Precision precision,
    LowRank low_rank) {
  absl::StatusOr<VqVae> vq = VqVae::FromCheckpoint(ckpt);
  if (!vq.ok()) return vq.status();
  absl::StatusOr<PolicyConfig> config = PolicyConfig::FromCheckpoint(ckpt);
  if (!config.ok()) return config.status();
  if (config->latent != vq->config().latent) {
    return absl::InvalidArgumentError("policy latent size differs from the VQ-VAE's");
  }
  if (const int max_rank = MaxUsefulWindowRank(*config);
      low_rank.window < 0 || low_rank.window >= max_rank) {
    return absl::InvalidArgumentError(absl::StrCat(
        "window rank ", low_rank.window, " is out of range: 0 (exact) or 1..", max_rank - 1,
        " for this policy (", config->dim * config->window, " window inputs, ", config->hidden,
        " hidden units; a rank of ", max_rank, " or more saves nothing)"));
  }
  if (const int max_rank = MaxUsefulHiddenRank(*config);
      low_rank.hidden < 0 || (low_rank.hidden > 0 && low_rank.hidden >= max_rank)) {
    return absl::InvalidArgumentError(
        max_rank == 0
            ? absl::StrCat("hidden rank ", low_rank.hidden,
                           " is out of range: this policy has one hidden layer (0 only)")
            : absl::StrCat("hidden rank ", low_rank.hidden, " is out of range: 0 (exact) or 1..",
                           max_rank - 1, " for this policy (", config->hidden,
                           " hidden units; a rank of ", max_rank, " or more saves nothing)"));
  }
  Mlp net = MakePolicyNet(*config, nullptr);  // zeros, loaded next
  if (absl::Status s = net.LoadFrom(ckpt.tensors); !s.ok()) return s;
  Eigen::VectorXf parts[3];
  const char* names[3] = {"policy.bound", "policy.lo", "policy.hi"};
  for (int i = 0; i < 3; ++i) {
    absl::StatusOr<const Eigen::MatrixXf*> t = ckpt.GetTensor(names[i]);
    if (!t.ok()) return t.status();
    if ((*t)->size() != config->dim || !(*t)->allFinite()) {
      return absl::InvalidArgumentError(
          absl::StrCat("tensor ", names[i], " has the wrong size or non-finite values"));
    }
    parts[i] = Eigen::Map<const Eigen::VectorXf>((*t)->data(), config->dim);
  }
  return std::make_shared<const LowLevelPolicy>(
      *config, std::make_shared<const VqVae>(*std::move(vq)), std::move(net), parts[0], parts[1],
      parts[2], kernel, precision, low_rank);
}

void LowLevelPolicy::SaveTo(Checkpoint* ckpt) const {
  vqvae_->SaveTo(ckpt);
  config_.SaveTo(&ckpt->config);
  net_.SaveTo(&ckpt->tensors);
  ckpt->tensors["policy.bound"] = bound_;
  ckpt->tensors["policy.lo"] = lo_;
  ckpt->tensors["policy.hi"] = hi_;
}

PolicyState LowLevelPolicy::NewState(uint64_t seed, int token,
                                     const Eigen::MatrixXf& frames) const {
  PolicyState s;
  s.rng.Seed(seed);
  s.token = token;
  const int d = config_.dim, W = config_.window;
  s.window.resize(d, W);
  if (frames.cols() == 0) {
    s.window.colwise() = vqvae_->code_frames().col(token);
  } else {
    const int k = static_cast<int>(std::min<Eigen::Index>(frames.cols(), W));
    for (int i = 0; i < W - k; ++i) s.window.col(i) = frames.col(frames.cols() - k);
    s.window.rightCols(k) = frames.rightCols(k);
  }
  s.noise.resize(config_.noise_dim);
  for (int i = 0; i < config_.noise_dim; ++i) s.noise[i] = static_cast<float>(s.rng.Normal());
  return s;
}

void LowLevelPolicy::AssembleInput(int token, const Eigen::Ref<const Eigen::MatrixXf>& window,
                                   const Eigen::Ref<const Eigen::VectorXf>& noise,
                                   Eigen::Ref<Eigen::VectorXf> col) const {
  const int d = config_.dim, W = config_.window, k = config_.latent;
  col.head(k) = vqvae_->codebook_values().col(token);
  col.segment(k, d) = vqvae_->code_frames().col(token) - window.col(W - 1);
  for (int i = 0; i < W; ++i) col.segment(k + d + i * d, d) = window.col(i);
  col.tail(config_.noise_dim) = noise;
}

void LowLevelPolicy::Step(absl::Span<PolicyState* const> states, Workspace* ws,
                          Eigen::MatrixXf* out) const {
  for (size_t c0 = 0; c0 < states.size(); c0 += kStepChunk)
    StepChunk(states.subspan(c0, std::min(kStepChunk, states.size() - c0)), ws, out,
              static_cast<int>(c0));
}

ColBlock LowLevelPolicy::StepNetwork(const Eigen::Ref<const Eigen::MatrixXf>& input,
                                     Workspace* ws) const {
  if (stages_.empty()) return serving_.Infer(input, &ws->mlp, &ws->first_bias);
  if (ws->stages.size() != stages_.size()) ws->stages.resize(stages_.size());
  const int r = low_rank_.window;
  if (r == 0) return RunStages(input, ws);
  // The window rows alone (a strided view: the kernels take the stride),
  // then [V x_window, noise] for the next stage.
  const int B = static_cast<int>(input.cols()), dw = config_.dim * config_.window;
  const int n = config_.noise_dim;
  if (ws->reduced.rows() != r + n || ws->reduced.cols() < B) {
    ws->reduced.resize(r + n, std::max<Eigen::Index>(B, ws->reduced.cols()));
  }
  ws->reduced.topLeftCorner(r, B) = stages_[0].net.Infer(input.topRows(dw), &ws->stages[0]);
  ws->reduced.bottomLeftCorner(n, B) = input.bottomRows(n);
  return RunStages(ws->reduced.leftCols(B), ws, 1);
}

std::vector<const Mlp*> LowLevelPolicy::StepNetworks() const {
  std::vector<const Mlp*> nets;
  if (stages_.empty()) {
    if (serving_.net().num_layers() > 0) nets.push_back(&serving_.net());
  } else {
    for (const Stage& st : stages_) nets.push_back(&st.net.net());
  }
  return nets;
}

ColBlock LowLevelPolicy::RunStages(const Eigen::Ref<const Eigen::MatrixXf>& x, Workspace* ws,
                                   size_t first) const {
  const Stage& st = stages_[first];
  ColBlock y = st.net.Infer(x, &ws->stages[first], st.token_bias ? &ws->first_bias : nullptr);
  return first + 1 == stages_.size() ? y : RunStages(y, ws, first + 1);
}

void LowLevelPolicy::StepChunk(absl::Span<PolicyState* const> states, Workspace* ws,
                               Eigen::MatrixXf* out, int first_col) const {
  const int B = static_cast<int>(states.size());
  const int d = config_.dim, W = config_.window, n = config_.noise_dim;
  const int rows = d * W + n;
  if (ws->input.rows() != rows || ws->input.cols() < B) {
    ws->input.resize(rows, std::max<Eigen::Index>(B, ws->input.cols()));
  }
  if (ws->first_bias.rows() != token_bias_.rows() || ws->first_bias.cols() < B) {
    ws->first_bias.resize(token_bias_.rows(), std::max<Eigen::Index>(B, ws->first_bias.cols()));
  }
  for (int b = 0; b < B; ++b) {
    PolicyState& s = *states[b];
    if (s.frames > 0 && s.frames % config_.noise_hold == 0) {
      for (int i = 0; i < n; ++i) s.noise[i] = static_cast<float>(s.rng.Normal());
    }
    float* col = ws->input.col(b).data();
    std::copy(s.window.data(), s.window.data() + d * W, col);  // contiguous, oldest frame first
    std::copy(s.noise.data(), s.noise.data() + n, col + d * W);
    ws->first_bias.col(b) = token_bias_.col(s.token);
  }
  ColBlock delta = StepNetwork(ws->input.leftCols(B), ws);
  for (int b = 0; b < B; ++b) {
    PolicyState& s = *states[b];
    auto x = out->col(first_col + b);
    x = s.window.col(W - 1) + bound_.cwiseProduct(delta.col(b));
    if (config_.clamp_margin >= 0) {
      const float m = config_.clamp_margin;
      x = x.array().max(lo_.array() - m).min(hi_.array() + m).matrix();
    }
    // Shift the window left by one frame (contiguous, column-major) and append x.
    std::copy(s.window.data() + d, s.window.data() + d * W, s.window.data());
    s.window.col(W - 1) = x;
    ++s.frames;
  }
}

}  // namespace undriven
