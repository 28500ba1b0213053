#include "engine/metrics/frechet.h"

#include <algorithm>
#include <cmath>

#include "Eigen/Eigenvalues"

namespace undriven {

Gaussian FitGaussian(const Eigen::MatrixXd& samples) {
  Gaussian g;
  const double n = std::max<double>(1, static_cast<double>(samples.cols()));
  g.mean = samples.rowwise().mean();
  Eigen::MatrixXd c = samples.colwise() - g.mean;
  g.cov = c * c.transpose() / n;
  return g;
}

FdParts FrechetParts(const Gaussian& a, const Gaussian& b) {
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> ea(a.cov);
  Eigen::VectorXd sq = ea.eigenvalues().cwiseMax(0.0).cwiseSqrt();
  Eigen::MatrixXd a_half = ea.eigenvectors() * sq.asDiagonal() * ea.eigenvectors().transpose();
  Eigen::MatrixXd m = a_half * b.cov * a_half;
  m = 0.5 * (m + m.transpose());  // symmetric up to rounding; make it exactly so
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> em(m, Eigen::EigenvaluesOnly);
  double tr_sqrt = em.eigenvalues().cwiseMax(0.0).cwiseSqrt().sum();
  return {(a.mean - b.mean).squaredNorm(), a.cov.trace() + b.cov.trace() - 2.0 * tr_sqrt};
}

double FrechetDistance(const Gaussian& a, const Gaussian& b) {
  const FdParts p = FrechetParts(a, b);
  return std::max(0.0, p.mean + p.spread);
}

Eigen::MatrixXd SliceClips(const std::vector<Eigen::MatrixXd>& sequences, int T, int stride,
                           int max_clips, Rng* rng) {
  std::vector<std::pair<int, int>> starts;
  for (size_t s = 0; s < sequences.size(); ++s) {
    for (int t = 0; t + T <= sequences[s].cols(); t += stride)
      starts.emplace_back(static_cast<int>(s), t);
  }
  if (max_clips > 0 && static_cast<int>(starts.size()) > max_clips) {
    for (int i = 0; i < max_clips; ++i)
      std::swap(starts[i], starts[i + rng->Below(starts.size() - i)]);
    starts.resize(max_clips);
  }
  const int p = sequences.empty() ? 0 : static_cast<int>(sequences[0].rows());
  Eigen::MatrixXd out(static_cast<Eigen::Index>(T) * p, starts.size());
  for (size_t i = 0; i < starts.size(); ++i) {
    const Eigen::MatrixXd& seq = sequences[starts[i].first];
    out.col(i) = Eigen::Map<const Eigen::VectorXd>(seq.col(starts[i].second).data(),
                                                   static_cast<Eigen::Index>(T) * p);
  }
  return out;
}

std::vector<Eigen::MatrixXd> Differences(const std::vector<Eigen::MatrixXd>& sequences) {
  std::vector<Eigen::MatrixXd> out;
  for (const Eigen::MatrixXd& s : sequences) {
    if (s.cols() < 2) continue;
    out.push_back(s.rightCols(s.cols() - 1) - s.leftCols(s.cols() - 1));
  }
  return out;
}

double FdT(const std::vector<Eigen::MatrixXd>& generated,
           const std::vector<Eigen::MatrixXd>& reference, int T, int max_clips, Rng* rng,
           FdParts* parts) {
  Gaussian g = FitGaussian(SliceClips(generated, T, 1, max_clips, rng));
  Gaussian r = FitGaussian(SliceClips(reference, T, 1, max_clips, rng));
  const FdParts p = FrechetParts(g, r);
  if (parts != nullptr) *parts = p;
  return std::max(0.0, p.mean + p.spread);
}

}  // namespace undriven
