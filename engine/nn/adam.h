// Adam (Kingma & Ba 2015) over a set of parameters, with optional global
// gradient-norm clipping.
#ifndef UNDRIVEN_ENGINE_NN_ADAM_H_
#define UNDRIVEN_ENGINE_NN_ADAM_H_

#include <vector>

#include "Eigen/Core"
#include "engine/nn/mlp.h"

namespace undriven {

struct AdamOptions {
  float lr = 1e-3f;
  float beta1 = 0.9f;
  float beta2 = 0.999f;
  float eps = 1e-8f;
  float max_grad_norm = 0;  // 0 = no clipping
};

class Adam {
 public:
  // The parameters must outlive the optimiser.
  Adam(std::vector<Param*> params, const AdamOptions& options);

  // One update from the parameters' current gradients. Returns the gradient
  // norm before clipping.
  float Step();
  void set_lr(float lr) { options_.lr = lr; }
  int64_t steps() const { return t_; }

  // Moment estimates, for checkpoints that resume training.
  void SaveTo(const std::string& prefix, TensorMap* tensors) const;
  absl::Status LoadFrom(const std::string& prefix, const TensorMap& tensors);

 private:
  std::vector<Param*> params_;
  AdamOptions options_;
  std::vector<Eigen::MatrixXf> m_, v_;
  int64_t t_ = 0;
};

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_NN_ADAM_H_
