// The low-level policy (paper sec. 4.2): next frame from the current token,
// the past frames and a noise sample,
//
//   input_t = [ z_q(q_t)            kappa    the token's code
//             , D(c_q_t) - x_{t-1}  d        where the token's frame is, from here
//             , x_{t-W..t-1}        d x W    the past window, oldest first
//             , eps_t ]             n        noise, resampled every `noise_hold` frames
//   delta_t = bound (.) tanh(P(input_t))     bounded per-channel step
//   x_t     = x_{t-1} + delta_t
//
// all in normalised feature units. The offset term is ours, not the paper's:
// it hands the network the direction to its token's frame directly.
//
// Serving form. The code and the token's frame depend on the token alone, so
// Step does not feed them through the first layer for every frame: their
// part of it, W_code z_q + W_offset D(c_q) + b, is a per-token table
// (hidden x K, made at construction), and -W_offset x_{t-1} folds into the
// weights of the window's last frame. The first layer then reads
// [window, noise] (8.6 % fewer multiply-adds for face, 9.2 % for body, and
// as many fewer weights to stream at batch 1); the result equals the trained
// network's up to float summation order (tested).
//
// Low rank (opt-in, LowRank). Window: the window's part of the first
// layer, W_win x_window (hidden x d*W: 61 % of a face frame's
// multiply-adds), is replaced by U (V x_window) with U hidden x r and
// V r x d*W: the past frames are consecutive and move slowly, so the
// hidden-sized vector W_win x_window lives close to a subspace of few
// dimensions. U holds the top r principal directions of W_win x_window over
// the policy's own streamed windows (a fixed-seed rollout of the exact
// policy with uniform tokens held 20 frames, made at load), V = U^T W_win,
// and the part of the windows' mean the projection drops goes into the token
// table, so the error is the variance outside those directions
// (window_residual(): the fraction of the window term's variance left out).
// Hidden: the same for the second layer's product W_1 h_1 (h_1 the first
// hidden layer's output), over the same rollout; the dropped mean goes into
// its bias. The noise and token parts stay exact. An approximation: its cost
// in FD is measured (RESULTS), and it is off unless asked for.
//
// A LowLevelPolicy is immutable after construction and shared by every session
// (`std::shared_ptr<const LowLevelPolicy>`); each session owns a small
// PolicyState. Step() advances many sessions with one batched network pass.
// Thread safety: const methods are safe concurrently with distinct
// Workspaces and states.
#ifndef UNDRIVEN_ENGINE_POLICY_POLICY_H_
#define UNDRIVEN_ENGINE_POLICY_POLICY_H_

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "Eigen/Core"
#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "engine/checkpoint/checkpoint.h"
#include "engine/nn/mlp.h"
#include "engine/nn/packed_mlp.h"
#include "engine/vqvae/vqvae.h"

namespace undriven {

struct PolicyConfig {
  int dim = 0;          // d
  int latent = 0;       // kappa (from the VQ-VAE)
  int window = 8;       // W = Delta T past frames
  int noise_dim = 16;   // n; 0 disables the noise input (AMP)
  int noise_hold = 10;  // frames a noise sample is held
  int hidden = 256;
  int layers = 2;
  // Range guard at inference: frames are clamped to the training data's range
  // widened by `clamp_margin` (normalised units) per channel; < 0 disables.
  float clamp_margin = 0.1f;

  int input_dim() const { return latent + dim + dim * window + noise_dim; }
  absl::Status Validate() const;
  void SaveTo(std::map<std::string, std::string>* config) const;
  static absl::StatusOr<PolicyConfig> FromCheckpoint(const Checkpoint& ckpt);
};

// Per-session state: a few KB. Rebuildable from frames and a seed.
struct PolicyState {
  Eigen::MatrixXf window;  // d x W normalised frames, oldest first; col W-1 is x_{t-1}
  Eigen::VectorXf noise;   // n, the current noise sample
  Rng rng;
  int token = 0;       // q_t for the next step
  int64_t frames = 0;  // frames generated so far
};

// Ranks of a policy's low-rank serving form (0: that part exact; see the
// top of this file).
struct PolicyLowRank {
  int window = 0;  // the window's first-layer part (MaxUsefulWindowRank)
  int hidden = 0;  // the first hidden layer's output into the second (MaxUsefulHiddenRank)
};

class LowLevelPolicy {
 public:
  struct Workspace {
    Eigen::MatrixXf input;       // serving input (window, noise) x capacity
    Eigen::MatrixXf first_bias;  // hidden x capacity: each column's token row
    Mlp::Workspace mlp;
    // Low rank: one per stage, and [V x_window, noise] x capacity.
    std::vector<Mlp::Workspace> stages;
    Eigen::MatrixXf reduced;
  };
  using LowRank = PolicyLowRank;

  // Takes ownership of the networks. `bound` (d) is the per-channel step
  // bound; `lo`/`hi` (d) the training data's range, normalised. `kernel`
  // picks the inference kernel of Step (kAuto: AVX-512 where the CPU has it),
  // `precision` the precision of its weights (kBf16: opt-in, AVX-512 only),
  // `low_rank` the ranks of the low-rank serving form (a rank that saves no
  // multiply-adds, or a hidden rank without two hidden layers, is exact).
  LowLevelPolicy(const PolicyConfig& config, std::shared_ptr<const VqVae> vqvae, Mlp net,
                 Eigen::VectorXf bound, Eigen::VectorXf lo, Eigen::VectorXf hi,
                 PackedMlp::Kernel kernel = PackedMlp::Kernel::kAuto,
                 PackedMlp::Precision precision = PackedMlp::Precision::kFp32,
                 LowRank low_rank = {});

  // Reads "policy.*" (and the VQ-VAE) from a checkpoint. A rank below 0 or
  // at or above its MaxUseful*Rank is InvalidArgument, naming the range.
  static absl::StatusOr<std::shared_ptr<const LowLevelPolicy>> FromCheckpoint(
      const Checkpoint& ckpt, PackedMlp::Kernel kernel = PackedMlp::Kernel::kAuto,
      PackedMlp::Precision precision = PackedMlp::Precision::kFp32, LowRank low_rank = {});
  // Window ranks below this save multiply-adds: r (d*W + hidden) < hidden * d*W.
  static int MaxUsefulWindowRank(const PolicyConfig& config);
  // Hidden ranks below this do: r (hidden + hidden) < hidden^2; 0 with fewer
  // than two hidden layers (no hidden-to-hidden product).
  static int MaxUsefulHiddenRank(const PolicyConfig& config);
  void SaveTo(Checkpoint* ckpt) const;

  const PolicyConfig& config() const { return config_; }
  const VqVae& vqvae() const { return *vqvae_; }
  const std::shared_ptr<const VqVae>& vqvae_ptr() const { return vqvae_; }
  // The network as trained (input_dim inputs; training and checkpoints).
  const Mlp& net() const { return net_; }
  // The network the exact Step runs: net() with the first layer over
  // [window, noise] (its token part in a per-token table); empty without a
  // net. With low rank Step runs StepNetworks() instead.
  const Mlp& serving_net() const { return serving_.net(); }
  // The kernel Step runs: kEigen, kAvx512 or kAvx2 (kAuto resolved).
  PackedMlp::Kernel kernel() const { return serving_.kernel(); }
  // The precision of Step's weights: kFp32, or kBf16 where asked for and run.
  PackedMlp::Precision precision() const { return serving_.precision(); }
  // The low-rank ranks (0: that part exact).
  int window_rank() const { return low_rank_.window; }
  int hidden_rank() const { return low_rank_.hidden; }
  // The fraction of the window term's (the second layer's product's)
  // variance over the calibration rollout that its directions leave out; 0
  // when exact.
  double window_residual() const { return window_residual_; }
  double hidden_residual() const { return hidden_residual_; }
  // Multiply-adds per streamed frame of Step's networks.
  int64_t StepMacsPerFrame() const;

  // The network part of Step, for tools and benchmarks: delta (before the
  // bound) for `input` ([window, noise] x B, columns as Step assembles
  // them), with ws->first_bias's first B columns holding each column's
  // token_table() column. The result lives in `ws`.
  ColBlock StepNetwork(const Eigen::Ref<const Eigen::MatrixXf>& input, Workspace* ws) const;
  // The token table (hidden x K: the first layer's code and offset parts and
  // its bias, plus the low-rank folds) StepNetwork adds in the first layer.
  const Eigen::MatrixXf& token_table() const { return token_bias_; }
  // The networks StepNetwork runs, in order: serving_net() alone when exact;
  // with low rank, V (window rank only; it reads the window rows, the next
  // network reads [V x_window, noise]), the first layer (the token table's),
  // V_1 (hidden rank only), the rest.
  std::vector<const Mlp*> StepNetworks() const;
  const Eigen::VectorXf& bound() const { return bound_; }
  const Eigen::VectorXf& lo() const { return lo_; }
  const Eigen::VectorXf& hi() const { return hi_; }

  // A state whose window is `frames` (d x k normalised, k >= 1; the first
  // column is repeated to fill a short window) or, if empty, the token's
  // frame D(c_token) held still.
  PolicyState NewState(uint64_t seed, int token, const Eigen::MatrixXf& frames) const;

  // Advances every state by one frame and writes the new frame (normalised)
  // into out->col(i). REQUIRES: each state's token in [0, K).
  // Allocates nothing once `ws` has seen the batch size.
  void Step(absl::Span<PolicyState* const> states, Workspace* ws, Eigen::MatrixXf* out) const;
  // Step walks a batch in chunks of at most this many sessions: a chunk's
  // input, per-column bias and activations stay in the core's cache (a
  // 1024-session step at once: 1.6x the per-frame time of 128-session
  // chunks on a 512 KiB-L2 core; 5,000 at once: 3x on a 1 MiB-L2 one).
  static constexpr size_t kStepChunk = 128;

  // Builds the network input for column b from its parts (shared with training).
  void AssembleInput(int token, const Eigen::Ref<const Eigen::MatrixXf>& window,
                     const Eigen::Ref<const Eigen::VectorXf>& noise,
                     Eigen::Ref<Eigen::VectorXf> col) const;

 private:
  // Builds the low-rank stages, calibrated on a rollout of the exact serving
  // form (see the top of this file).
  void MakeLowRank(LowRank ranks, PackedMlp::Kernel kernel, PackedMlp::Precision precision);
  // Low rank: stages_[first..] on x (the serving input, or the stage
  // before's output; ws->stages sized by StepNetwork); the last stage's
  // output lives in `ws`.
  ColBlock RunStages(const Eigen::Ref<const Eigen::MatrixXf>& x, Workspace* ws,
                     size_t first = 0) const;
  // Step for one chunk of states, writing out->col(first_col + i).
  void StepChunk(absl::Span<PolicyState* const> states, Workspace* ws, Eigen::MatrixXf* out,
                 int first_col) const;

  PolicyConfig config_;
  std::shared_ptr<const VqVae> vqvae_;
  Mlp net_;
  // The serving form (see the top of this file): the first layer reads the
  // window and noise; its token part and bias are token_bias_'s columns.
  PackedMlp serving_;
  Eigen::MatrixXf token_bias_;  // hidden x K
  // Low rank: Step runs these in turn instead of serving_ — V x_window
  // (identity; only with a window rank; the next stage reads its output and
  // the noise), the first layer (ReLU; the stage with the token table),
  // V_1 h_1 (identity; only with a hidden rank), the rest of the network.
  struct Stage {
    PackedMlp net;
    bool token_bias = false;
  };
  std::vector<Stage> stages_;
  LowRank low_rank_;
  double window_residual_ = 0, hidden_residual_ = 0;
  Eigen::VectorXf bound_, lo_, hi_;
};

// "window rank 64 (0.95 % of its term's variance left out), hidden rank ..."
// for the low-rank parts of `p`'s step; "exact" without any.
std::string DescribeLowRank(const LowLevelPolicy& p);

// Shapes the net of a policy: input_dim -> hidden x layers -> dim, tanh output.
// rng null: zero weights, for a network about to be loaded.
Mlp MakePolicyNet(const PolicyConfig& config, Rng* rng);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_POLICY_POLICY_H_
