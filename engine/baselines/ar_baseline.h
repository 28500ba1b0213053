// The continuous autoregressive baseline (paper sec. 5.1): an MLP predicting
// the next frame's change from the past window, trained with L2 by teacher
// forcing, then run on its own output — deterministically (the mean), or with
// Gaussian sampling noise of the training residual's per-channel deviation.
#ifndef UNDRIVEN_ENGINE_BASELINES_AR_BASELINE_H_
#define UNDRIVEN_ENGINE_BASELINES_AR_BASELINE_H_

#include <memory>
#include <vector>

#include "Eigen/Core"
#include "absl/status/statusor.h"
#include "engine/checkpoint/checkpoint.h"
#include "engine/data/dataset.h"
#include "engine/nn/mlp.h"

namespace undriven {

class ArBaseline {
 public:
  ArBaseline(int dim, int window, int hidden, int layers, Rng* rng);
  static absl::StatusOr<ArBaseline> FromCheckpoint(const Checkpoint& ckpt);
  void SaveTo(Checkpoint* ckpt) const;

  // Teacher-forced L2 training on normalised clips; returns the final MSE.
  double Train(const std::vector<MotionClip>& clips, int steps, int batch, float lr, uint64_t seed);

  // `seqs` runs of `length` frames from random real windows (normalised).
  std::vector<Eigen::MatrixXf> Generate(const std::vector<MotionClip>& start_clips, int seqs,
                                        int length, bool sample, uint64_t seed) const;

  int window() const { return window_; }

 private:
  int dim_, window_;
  Mlp net_;
  Eigen::VectorXf residual_std_;
};

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_BASELINES_AR_BASELINE_H_
