// The discriminator D of eq. 3-4 and the noise encoder of eq. 6, sharing one
// trunk (as the paper and ASE do): an MLP over a window of W + 1 frames
// (x_{t-W..t-1}, x_t), flattened oldest first (d (W+1)), whose output row 0 is
// the realism logit (D = sigmoid(logit)) and rows 1..n the recovered noise.
#ifndef UNDRIVEN_ENGINE_POLICY_DISCRIMINATOR_H_
#define UNDRIVEN_ENGINE_POLICY_DISCRIMINATOR_H_

#include "engine/nn/mlp.h"

namespace undriven {

inline Mlp MakeDiscriminator(int dim, int window, int noise_dim, int hidden, int layers, Rng* rng) {
  std::vector<int> sizes = {dim * (window + 1)};
  for (int i = 0; i < layers; ++i) sizes.push_back(hidden);
  sizes.push_back(1 + noise_dim);
  return Mlp(sizes, Activation::kLeakyRelu, Activation::kIdentity, rng, 1.0f, "disc");
}

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_POLICY_DISCRIMINATOR_H_
