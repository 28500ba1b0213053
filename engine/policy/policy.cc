#include "engine/policy/policy.h"

#include <algorithm>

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
                               PackedMlp::Precision precision)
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
}

absl::StatusOr<std::shared_ptr<const LowLevelPolicy>> LowLevelPolicy::FromCheckpoint(
    const Checkpoint& ckpt, PackedMlp::Kernel kernel, PackedMlp::Precision precision) {
  absl::StatusOr<VqVae> vq = VqVae::FromCheckpoint(ckpt);
  if (!vq.ok()) return vq.status();
  absl::StatusOr<PolicyConfig> config = PolicyConfig::FromCheckpoint(ckpt);
  if (!config.ok()) return config.status();
  if (config->latent != vq->config().latent) {
    return absl::InvalidArgumentError("policy latent size differs from the VQ-VAE's");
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
      parts[2], kernel, precision);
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
  auto delta = serving_.Infer(ws->input.leftCols(B), &ws->mlp, &ws->first_bias);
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
