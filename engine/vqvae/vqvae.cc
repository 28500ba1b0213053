#include "engine/vqvae/vqvae.h"

#include <limits>

#include "absl/strings/str_cat.h"

namespace undriven {
namespace {

std::vector<int> MlpSizes(int in, int hidden, int layers, int out) {
  std::vector<int> s = {in};
  for (int i = 0; i < layers; ++i) s.push_back(hidden);
  s.push_back(out);
  return s;
}

}  // namespace

absl::Status VqVaeConfig::Validate() const {
  if (dim <= 0 || dim > 100000)
    return absl::InvalidArgumentError(absl::StrCat("vqvae dim ", dim, " out of range"));
  if (latent <= 0 || latent > 4096)
    return absl::InvalidArgumentError(absl::StrCat("vqvae latent ", latent, " out of range"));
  if (codebook_size < 2 || codebook_size > 65536) {
    return absl::InvalidArgumentError(
        absl::StrCat("vqvae codebook size ", codebook_size, " out of range (2..65536)"));
  }
  if (hidden <= 0 || hidden > 16384 || layers < 0 || layers > 16) {
    return absl::InvalidArgumentError("vqvae hidden width or layer count out of range");
  }
  if (!(beta >= 0)) return absl::InvalidArgumentError("vqvae beta must be >= 0");
  return absl::OkStatus();
}

void VqVaeConfig::SaveTo(std::map<std::string, std::string>* c) const {
  (*c)["vqvae.dim"] = absl::StrCat(dim);
  (*c)["vqvae.latent"] = absl::StrCat(latent);
  (*c)["vqvae.codebook_size"] = absl::StrCat(codebook_size);
  (*c)["vqvae.hidden"] = absl::StrCat(hidden);
  (*c)["vqvae.layers"] = absl::StrCat(layers);
  (*c)["vqvae.beta"] = absl::StrCat(beta);
}

absl::StatusOr<VqVaeConfig> VqVaeConfig::FromCheckpoint(const Checkpoint& ckpt) {
  VqVaeConfig c;
  absl::StatusOr<int64_t> dim = ckpt.GetInt("vqvae.dim"), latent = ckpt.GetInt("vqvae.latent"),
                          k = ckpt.GetInt("vqvae.codebook_size"),
                          hidden = ckpt.GetInt("vqvae.hidden"),
                          layers = ckpt.GetInt("vqvae.layers");
  absl::StatusOr<double> beta = ckpt.GetDouble("vqvae.beta");
  for (const absl::Status& s : {dim.status(), latent.status(), k.status(), hidden.status(),
                                layers.status(), beta.status()}) {
    if (!s.ok()) return s;
  }
  c.dim = static_cast<int>(*dim);
  c.latent = static_cast<int>(*latent);
  c.codebook_size = static_cast<int>(*k);
  c.hidden = static_cast<int>(*hidden);
  c.layers = static_cast<int>(*layers);
  c.beta = static_cast<float>(*beta);
  if (absl::Status s = c.Validate(); !s.ok()) return s;
  if (c.dim != ckpt.spec.dim()) {
    return absl::InvalidArgumentError(absl::StrCat("vqvae dim ", c.dim, " does not match the ",
                                                   ckpt.spec.dim(), " features of the checkpoint"));
  }
  return c;
}

VqVae::VqVae(const VqVaeConfig& config, Rng* rng) : VqVae(config, rng, ToBeLoaded{}) {
  for (int i = 0; i < codebook_.value.size(); ++i) {
    codebook_.value.data()[i] = static_cast<float>(rng->Normal());
  }
  RefreshCodeFrames();
}

VqVae::VqVae(const VqVaeConfig& config, Rng* rng, ToBeLoaded)
    : config_(config),
      encoder_(MlpSizes(config.dim, config.hidden, config.layers, config.latent), Activation::kRelu,
               Activation::kIdentity, rng, 1.0f, "vqvae.enc"),
      decoder_(MlpSizes(config.latent, config.hidden, config.layers, config.dim), Activation::kRelu,
               Activation::kIdentity, rng, 1.0f, "vqvae.dec") {
  codebook_.name = "vqvae.codebook";
  codebook_.value = Eigen::MatrixXf::Zero(config.latent, config.codebook_size);
  codebook_.grad = Eigen::MatrixXf::Zero(config.latent, config.codebook_size);
}

absl::StatusOr<VqVae> VqVae::FromCheckpoint(const Checkpoint& ckpt) {
  absl::StatusOr<VqVaeConfig> config = VqVaeConfig::FromCheckpoint(ckpt);
  if (!config.ok()) return config.status();
  VqVae m(*config, nullptr, ToBeLoaded{});
  if (absl::Status s = m.encoder_.LoadFrom(ckpt.tensors); !s.ok()) return s;
  if (absl::Status s = m.decoder_.LoadFrom(ckpt.tensors); !s.ok()) return s;
  absl::StatusOr<const Eigen::MatrixXf*> cb = ckpt.GetTensor("vqvae.codebook");
  if (!cb.ok()) return cb.status();
  if ((*cb)->rows() != config->latent || (*cb)->cols() != config->codebook_size ||
      !(*cb)->allFinite()) {
    return absl::InvalidArgumentError(
        "tensor vqvae.codebook has the wrong shape or non-finite values");
  }
  m.codebook_.value = **cb;
  m.RefreshCodeFrames();
  return m;
}

void VqVae::SaveTo(Checkpoint* ckpt) const {
  config_.SaveTo(&ckpt->config);
  encoder_.SaveTo(&ckpt->tensors);
  decoder_.SaveTo(&ckpt->tensors);
  ckpt->tensors[codebook_.name] = codebook_.value;
}

Eigen::MatrixXf VqVae::Encode(const Eigen::Ref<const Eigen::MatrixXf>& x) const {
  Mlp::Cache cache;
  return encoder_.Forward(x, &cache);
}

void VqVae::Quantize(const Eigen::Ref<const Eigen::MatrixXf>& z, std::vector<int>* tokens,
                     std::vector<float>* sq_dist) const {
  const Eigen::MatrixXf& c = codebook_.value;
  // ||z - c||^2 = ||z||^2 - 2 c.z + ||c||^2; ||z||^2 does not change the argmin.
  Eigen::MatrixXf scores = c.transpose() * z;  // K x B
  Eigen::VectorXf cn = c.colwise().squaredNorm().transpose();
  tokens->resize(z.cols());
  if (sq_dist) sq_dist->resize(z.cols());
  for (int b = 0; b < z.cols(); ++b) {
    int best = 0;
    float best_v = std::numeric_limits<float>::infinity();
    for (int k = 0; k < c.cols(); ++k) {
      float v = cn[k] - 2.0f * scores(k, b);
      if (v < best_v) {
        best_v = v;
        best = k;
      }
    }
    (*tokens)[b] = best;
    if (sq_dist) (*sq_dist)[b] = std::max(0.0f, best_v + z.col(b).squaredNorm());
  }
}

std::vector<int> VqVae::Tokenize(const Eigen::Ref<const Eigen::MatrixXf>& x) const {
  std::vector<int> tokens;
  Quantize(Encode(x), &tokens);
  return tokens;
}

Eigen::MatrixXf VqVae::DecodeTokens(const std::vector<int>& tokens) const {
  Eigen::MatrixXf out(config_.dim, tokens.size());
  for (size_t i = 0; i < tokens.size(); ++i) out.col(i) = code_frames_.col(tokens[i]);
  return out;
}

std::vector<Param*> VqVae::Params() {
  std::vector<Param*> p = encoder_.Params();
  for (Param* q : decoder_.Params()) p.push_back(q);
  p.push_back(&codebook_);
  return p;
}

void VqVae::RefreshCodeFrames() {
  Mlp::Cache cache;
  code_frames_ = decoder_.Forward(codebook_.value, &cache);
}

}  // namespace undriven
