#include "engine/metrics/pca.h"

#include <algorithm>

#include "Eigen/Eigenvalues"

namespace undriven {

Pca Pca::Fit(const Eigen::MatrixXd& frames, int k, bool standardize) {
  Pca p;
  const int d = static_cast<int>(frames.rows());
  const double n = std::max<double>(1, static_cast<double>(frames.cols()));
  p.mean_ = frames.rowwise().mean();
  Eigen::MatrixXd c = frames.colwise() - p.mean_;
  Eigen::VectorXd sd = (c.array().square().rowwise().sum() / n).sqrt();
  // A channel that barely moves in the reference would turn any movement of it
  // in generated data into a huge standardised value, so deviations are
  // floored at kStdFloor x the mean deviation of the moving channels.
  double sum = 0;
  int moving = 0;
  for (int i = 0; i < d; ++i) {
    if (sd[i] >= 1e-8) {
      sum += sd[i];
      ++moving;
    }
  }
  const double floor = moving > 0 ? kStdFloor * sum / moving : 1.0;
  p.inv_std_.resize(d);
  for (int i = 0; i < d; ++i) {
    p.inv_std_[i] = !standardize ? 1.0 : sd[i] < 1e-8 ? 0.0 : 1.0 / std::max(sd[i], floor);
  }
  c = c.array().colwise() * p.inv_std_.array();
  Eigen::MatrixXd cov = c * c.transpose() / n;
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(cov);
  k = std::min(k, d);
  // Eigen sorts eigenvalues ascending: take the last k, largest first.
  p.basis_.resize(d, k);
  for (int j = 0; j < k; ++j) p.basis_.col(j) = es.eigenvectors().col(d - 1 - j);
  const double total = es.eigenvalues().sum();
  p.explained_ = total > 0 ? es.eigenvalues().tail(k).sum() / total : 1.0;
  return p;
}

Eigen::MatrixXd Pca::Standardize(const Eigen::MatrixXd& frames) const {
  Eigen::MatrixXd c = frames.colwise() - mean_;
  c = c.array().colwise() * inv_std_.array();
  return c;
}

Eigen::MatrixXd Pca::Project(const Eigen::MatrixXd& frames) const {
  return basis_.transpose() * Standardize(frames);
}

}  // namespace undriven
