// The frame-level VQ-VAE that defines the token space (paper section 4.1).
//
// A frame x (d, normalised) is encoded to z = E(x) (kappa), quantised to its
// nearest codebook entry q = argmin_k ||z - c_k|| (eq. 1), and decoded as
// x_hat = D(c_q). The codebook {c_k}, k < K, is the token space: a token is an
// index in [0, K).
//
// A VqVae is immutable once trained and safe to share between threads for
// the const methods.
#ifndef UNDRIVEN_ENGINE_VQVAE_VQVAE_H_
#define UNDRIVEN_ENGINE_VQVAE_VQVAE_H_

#include <string>
#include <vector>

#include "Eigen/Core"
#include "absl/status/statusor.h"
#include "engine/checkpoint/checkpoint.h"
#include "engine/nn/mlp.h"

namespace undriven {

struct VqVaeConfig {
  int dim = 0;             // feature dimension d
  int latent = 16;         // kappa
  int codebook_size = 64;  // K
  int hidden = 256;        // width of the encoder and decoder hidden layers
  int layers = 2;          // hidden layers in each of encoder and decoder
  float beta = 0.25f;      // commitment weight (eq. 2)

  absl::Status Validate() const;
  void SaveTo(std::map<std::string, std::string>* config) const;
  static absl::StatusOr<VqVaeConfig> FromCheckpoint(const Checkpoint& ckpt);
};

class VqVae {
 public:
  VqVae(const VqVaeConfig& config, Rng* rng);

  // Builds the model stored in a checkpoint ("vqvae.*" config and tensors).
  static absl::StatusOr<VqVae> FromCheckpoint(const Checkpoint& ckpt);
  // Adds this model's config and tensors to `ckpt`.
  void SaveTo(Checkpoint* ckpt) const;

  const VqVaeConfig& config() const { return config_; }
  int codebook_size() const { return config_.codebook_size; }

  // x: d x B normalised frames -> z: kappa x B.
  Eigen::MatrixXf Encode(const Eigen::Ref<const Eigen::MatrixXf>& x) const;
  // Nearest code of each column of z (kappa x B); optionally the squared distance.
  void Quantize(const Eigen::Ref<const Eigen::MatrixXf>& z, std::vector<int>* tokens,
                std::vector<float>* sq_dist = nullptr) const;
  // Q(E(x)) for each column of x.
  std::vector<int> Tokenize(const Eigen::Ref<const Eigen::MatrixXf>& x) const;
  // D(c_q) for each token: d x tokens.size(), normalised space.
  Eigen::MatrixXf DecodeTokens(const std::vector<int>& tokens) const;
  // D(c_k) for every code: d x K (the "token's frame", cached at construction).
  const Eigen::MatrixXf& code_frames() const { return code_frames_; }

  // Training access.
  Mlp& encoder() { return encoder_; }
  Mlp& decoder() { return decoder_; }
  Param& codebook() { return codebook_; }  // kappa x K
  const Eigen::MatrixXf& codebook_values() const { return codebook_.value; }
  std::vector<Param*> Params();
  // Recomputes code_frames() after the weights change.
  void RefreshCodeFrames();

 private:
  struct ToBeLoaded {};
  // The networks (random from `rng`, or zeros with it null), a zero codebook
  // and no decoded codes: the public constructor and FromCheckpoint finish it.
  VqVae(const VqVaeConfig& config, Rng* rng, ToBeLoaded);

  VqVaeConfig config_;
  Mlp encoder_;
  Mlp decoder_;
  Param codebook_;
  Eigen::MatrixXf code_frames_;
};

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_VQVAE_VQVAE_H_
