#include "engine/metrics/kmeans.h"

#include <cmath>
#include <limits>

namespace undriven {
namespace {

// Squared distances (k x n) between centres and points.
Eigen::MatrixXd SqDist(const Eigen::MatrixXd& c, const Eigen::MatrixXd& x) {
  Eigen::MatrixXd d = -2.0 * c.transpose() * x;
  d.colwise() += c.colwise().squaredNorm().transpose();
  d.rowwise() += x.colwise().squaredNorm();
  return d.cwiseMax(0.0);
}

}  // namespace

std::vector<int> KMeans::Assign(const Eigen::MatrixXd& x) const {
  std::vector<int> ids(x.cols());
  Eigen::MatrixXd d = SqDist(centres, x);
  for (int i = 0; i < x.cols(); ++i) {
    Eigen::Index best;
    d.col(i).minCoeff(&best);
    ids[i] = static_cast<int>(best);
  }
  return ids;
}

KMeans FitKMeans(const Eigen::MatrixXd& x, int k, Rng* rng, int max_iter, double tol) {
  const int n = static_cast<int>(x.cols());
  KMeans km;
  km.centres.resize(x.rows(), k);
  km.centres.col(0) = x.col(rng->Below(n));
  Eigen::VectorXd nearest = (x.colwise() - km.centres.col(0)).colwise().squaredNorm().transpose();
  for (int c = 1; c < k; ++c) {
    double total = nearest.sum();
    int pick = static_cast<int>(rng->Below(n));
    if (total > 0) {
      double r = rng->Uniform() * total, acc = 0;
      for (int i = 0; i < n; ++i) {
        acc += nearest[i];
        if (acc >= r) {
          pick = i;
          break;
        }
      }
    }
    km.centres.col(c) = x.col(pick);
    nearest =
        nearest.cwiseMin((x.colwise() - km.centres.col(c)).colwise().squaredNorm().transpose());
  }
  double prev = std::numeric_limits<double>::infinity();
  for (int it = 0; it < max_iter; ++it) {
    Eigen::MatrixXd d = SqDist(km.centres, x);
    Eigen::MatrixXd sums = Eigen::MatrixXd::Zero(x.rows(), k);
    Eigen::VectorXd counts = Eigen::VectorXd::Zero(k);
    double inertia = 0;
    for (int i = 0; i < n; ++i) {
      Eigen::Index best;
      inertia += d.col(i).minCoeff(&best);
      sums.col(best) += x.col(i);
      counts[best] += 1;
    }
    for (int c = 0; c < k; ++c) {
      if (counts[c] > 0) km.centres.col(c) = sums.col(c) / counts[c];
    }
    km.inertia = inertia;
    km.iterations = it + 1;
    if (std::isfinite(prev) && std::abs(prev - inertia) <= tol * std::max(1.0, prev)) break;
    prev = inertia;
  }
  return km;
}

double ClusterEntropyBits(const KMeans& km, const Eigen::MatrixXd& x) {
  std::vector<int> ids = km.Assign(x);
  std::vector<double> counts(km.centres.cols(), 0.0);
  for (int id : ids) counts[id] += 1;
  double h = 0;
  for (double c : counts) {
    if (c == 0) continue;
    double p = c / static_cast<double>(ids.size());
    h -= p * std::log2(p);
  }
  return h;
}

}  // namespace undriven
