// k-means with k-means++ seeding, and the Div metric (paper sec. 5.3).
//
// Seeding: the first centre uniform, each next one with probability
// proportional to the squared distance to the nearest chosen centre. Then
// Lloyd iterations until the relative inertia change is under `tol`.
#ifndef UNDRIVEN_ENGINE_METRICS_KMEANS_H_
#define UNDRIVEN_ENGINE_METRICS_KMEANS_H_

#include <vector>

#include "Eigen/Core"
#include "engine/util/random.h"

namespace undriven {

struct KMeans {
  Eigen::MatrixXd centres;  // dim x k
  double inertia = 0;
  int iterations = 0;

  // Index of the nearest centre of each column of `x` (dim x n).
  std::vector<int> Assign(const Eigen::MatrixXd& x) const;
};

KMeans FitKMeans(const Eigen::MatrixXd& x, int k, Rng* rng, int max_iter = 100, double tol = 1e-6);

// Entropy (bits) of the histogram of cluster ids of `x` under `km`.
double ClusterEntropyBits(const KMeans& km, const Eigen::MatrixXd& x);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_METRICS_KMEANS_H_
