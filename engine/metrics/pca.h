// Principal component analysis of feature frames, fitted on reference data.
//
// Frames are centred and, when `standardize` is set (features in mixed
// units, e.g. body: cm, cm/s and rotation terms), standardised with the reference's own mean and
// deviation (constant channels stay 0; deviations are floored at kStdFloor times the mean deviation
// so a nearly constant reference channel does not dominate), then projected on the top-k
// eigenvectors of the standardised covariance. Double precision throughout.
#ifndef UNDRIVEN_ENGINE_METRICS_PCA_H_
#define UNDRIVEN_ENGINE_METRICS_PCA_H_

#include "Eigen/Core"

namespace undriven {

class Pca {
 public:
  static constexpr double kStdFloor = 0.1;

  // `frames`: d x N reference frames (raw feature units). k <= d.
  static Pca Fit(const Eigen::MatrixXd& frames, int k, bool standardize);

  // d x n -> k x n.
  Eigen::MatrixXd Project(const Eigen::MatrixXd& frames) const;
  // d x n -> d x n: centred and (if fitted so) standardised, before the projection.
  Eigen::MatrixXd Standardize(const Eigen::MatrixXd& frames) const;
  int components() const { return static_cast<int>(basis_.cols()); }
  // Share of the standardised variance the components keep.
  double explained() const { return explained_; }

 private:
  Eigen::VectorXd mean_, inv_std_;
  Eigen::MatrixXd basis_;  // d x k, orthonormal columns
  double explained_ = 0;
};

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_METRICS_PCA_H_
