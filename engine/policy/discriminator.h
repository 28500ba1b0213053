// The discriminator D of eq. 3-4 and the noise encoder of eq. 6, sharing one
// trunk (as the paper and ASE do): an MLP over a window of W + 1 frames
// (x_{t-W..t-1}, x_t), whose output row 0 is the realism logit
// (D = sigmoid(logit)) and rows 1..n the recovered noise.
//
// Its input is the window's frames (d (W+1), oldest first) followed by their
// W frame-to-frame differences divided by the data's per-channel deviation
// of differences (d W). Velocities are ~20x smaller than positions in
// normalised units; with a gradient penalty on the input, a discriminator that
// sees only positions cannot afford the large input gradients needed to notice
// jitter. Scaled differences make velocity as visible as pose.
#ifndef UNDRIVEN_ENGINE_POLICY_DISCRIMINATOR_H_
#define UNDRIVEN_ENGINE_POLICY_DISCRIMINATOR_H_

#include <cmath>

#include "Eigen/Core"
#include "engine/nn/mlp.h"

namespace undriven {

// The discriminator's logit as a probability, and softplus(x) = log(1 + e^x)
// (the GAN losses), overflow-safe for large x.
inline float Sigmoid(float x) { return 1.0f / (1.0f + std::exp(-x)); }
inline float Softplus(float x) { return x > 20 ? x : std::log1p(std::exp(x)); }

inline int DiscriminatorInputDim(int dim, int window) { return dim * (2 * window + 1); }

// Fills column `b` of `in` from the W + 1 frames frame(0..W) (each d).
template <typename FrameFn>
void BuildDiscriminatorInput(int dim, int window, const Eigen::VectorXf& inv_diff_std,
                             FrameFn frame, Eigen::Ref<Eigen::VectorXf> in) {
  for (int i = 0; i <= window; ++i) in.segment(i * dim, dim) = frame(i);
  const int off = dim * (window + 1);
  for (int i = 1; i <= window; ++i) {
    in.segment(off + (i - 1) * dim, dim) = (frame(i) - frame(i - 1)).cwiseProduct(inv_diff_std);
  }
}

inline Mlp MakeDiscriminator(int dim, int window, int noise_dim, int hidden, int layers, Rng* rng) {
  std::vector<int> sizes = {DiscriminatorInputDim(dim, window)};
  for (int i = 0; i < layers; ++i) sizes.push_back(hidden);
  sizes.push_back(1 + noise_dim);
  return Mlp(sizes, Activation::kLeakyRelu, Activation::kIdentity, rng, 1.0f, "disc");
}

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_POLICY_DISCRIMINATOR_H_
