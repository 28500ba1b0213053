// Fréchet distance between Gaussians and the FD-T motion metric (paper sec. 5).
//
//   FD = ||mu1 - mu2||^2 + tr S1 + tr S2 - 2 tr sqrt(S1 S2)
//
// S1 S2 is not symmetric, so tr sqrt(S1 S2) is computed as sum_i sqrt(max(l_i, 0))
// over the eigenvalues l of the symmetric A = S1^1/2 S2 S1^1/2, with S1^1/2
// from a symmetric eigen-decomposition (eigenvalues clamped at 0). Double
// precision throughout.
//
// FD-T slices sequences into T-frame clips, flattens each to a T*p vector
// (p = dimensions per frame after an optional projection) and compares the
// Gaussians of generated and reference clips.
#ifndef UNDRIVEN_ENGINE_METRICS_FRECHET_H_
#define UNDRIVEN_ENGINE_METRICS_FRECHET_H_

#include <vector>

#include "Eigen/Core"
#include "engine/util/random.h"

namespace undriven {

struct Gaussian {
  Eigen::VectorXd mean;
  Eigen::MatrixXd cov;
};

// Mean and (biased, 1/n) covariance of the columns of `samples` (dim x n).
Gaussian FitGaussian(const Eigen::MatrixXd& samples);

double FrechetDistance(const Gaussian& a, const Gaussian& b);

// FD's two parts: where the means are (||mu1 - mu2||^2) and how the clips
// spread about them (tr S1 + tr S2 - 2 tr sqrt(S1 S2)). mean + spread is the
// distance (before FrechetDistance's clamp at 0).
struct FdParts {
  double mean = 0, spread = 0;
};
FdParts FrechetParts(const Gaussian& a, const Gaussian& b);

// T-frame clips of `sequences` (each p x L), flattened: (T*p) x n.
// Takes every clip with a start that is a multiple of `stride`; if there are
// more than `max_clips`, a seeded random subset of that size.
Eigen::MatrixXd SliceClips(const std::vector<Eigen::MatrixXd>& sequences, int T, int stride,
                           int max_clips, Rng* rng);

// Frame-to-frame differences of each sequence (p x (L-1)).
std::vector<Eigen::MatrixXd> Differences(const std::vector<Eigen::MatrixXd>& sequences);

// FD-T between two sets of sequences already in the space to compare in.
// `parts`, if given, gets the distance's two parts.
double FdT(const std::vector<Eigen::MatrixXd>& generated,
           const std::vector<Eigen::MatrixXd>& reference, int T, int max_clips, Rng* rng,
           FdParts* parts = nullptr);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_METRICS_FRECHET_H_
