// The quality report's measures (paper sec. 5) against a set of reference
// sequences (the test split): FD-5 / FD-10 in PCA space, velocity FD-5,
// raw-space FD for bodies, Div (entropy of k-means cluster ids), and for long
// runs drift (FD-5 between their first and last span) and periodicity
// (largest autocorrelation peak of PC 1 beyond lag 20).
//
// PCA and k-means are fitted on the reference only. Not thread-safe (the FD
// clip sampler has its own RNG).
#ifndef UNDRIVEN_ENGINE_METRICS_QUALITY_H_
#define UNDRIVEN_ENGINE_METRICS_QUALITY_H_

#include <cstdint>
#include <string>
#include <vector>

#include "Eigen/Core"
#include "engine/data/dataset.h"
#include "engine/metrics/kmeans.h"
#include "engine/metrics/pca.h"
#include "engine/util/random.h"

namespace undriven {

// One method's row. Negative = not measured; +inf = the method diverged.
struct QualityRow {
  std::string name;
  double fd5 = 0, fd10 = 0, vel5 = 0, raw5 = -1, raw10 = -1, div = 0, hit = -1;
};

// The largest autocorrelation peak of x at lags 21 .. max_lag (1 for a
// constant x: a fixed point repeats forever).
double AutocorrelationPeak(Eigen::VectorXd x, int max_lag);

// Clips as double matrices (d x T each).
std::vector<Eigen::MatrixXd> ToDouble(const std::vector<MotionClip>& clips);

class QualityEvaluator {
 public:
  // `raw`: also score raw-space FD, and standardise before PCA (bodies mix
  // units; face channels share one scale and are only centred).
  QualityEvaluator(const std::vector<Eigen::MatrixXd>& reference, int pca_k, int clusters,
                   int max_clips, bool raw, uint64_t seed);

  // Scores `generated` against the reference (or `reference_raw` if given).
  QualityRow Score(const std::string& name, const std::vector<Eigen::MatrixXd>& generated,
                   const std::vector<Eigen::MatrixXd>* reference_raw = nullptr);
  // FD-5 (PCA) between the first and the last `span` frames of long runs.
  double Drift(const std::vector<Eigen::MatrixXd>& long_runs, int span);
  // Mean over sequences of the largest autocorrelation peak of PC 1 at lags
  // 21 .. min(500, L/2): near 1 = the motion repeats itself.
  double Periodicity(const std::vector<Eigen::MatrixXd>& seqs) const;

  double pca_explained() const { return pca_.explained(); }
  Eigen::MatrixXd Project(const Eigen::MatrixXd& s) const { return pca_.Project(s); }

 private:
  bool raw_;
  int max_clips_;
  Rng rng_;
  Pca pca_;
  KMeans kmeans_;
  std::vector<Eigen::MatrixXd> ref_raw_, ref_pca_;
};

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_METRICS_QUALITY_H_
