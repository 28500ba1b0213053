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
#include "engine/metrics/frechet.h"
#include "engine/metrics/kmeans.h"
#include "engine/metrics/pca.h"
#include "engine/util/random.h"

namespace undriven {

// Channels scored together in the breakdown (a body joint's rotation, the
// root's motion, a face region).
struct FeatureGroup {
  std::string name;
  std::vector<int> channels;
};

// Groups by feature name: bodies "<Joint>_r6_<k>" by joint, the other body
// channels (root height, velocity, yaw rate) as "root"; faces by the name's
// first word ("EyeBlinkLeft" -> "Eye", "LeftEyeYaw" -> "LeftEye", "HeadYaw"
// -> "Head"). In the order the groups first appear.
std::vector<FeatureGroup> GroupFeatures(const std::vector<std::string>& names, bool body);

// One method's row. Negative = not measured; +inf = the method diverged.
struct QualityRow {
  std::string name;
  double fd5 = 0, fd10 = 0, vel5 = 0, raw5 = -1, raw10 = -1, div = 0, hit = -1;
  // PCA FD-5's two parts (FdParts: where the clips' mean is, how they spread).
  double fd5_mean = -1, fd5_spread = -1;
  // With groups set: per group, FD of single frames (and its mean part), how
  // widely the frames spread against the reference (sqrt of the ratio of
  // their covariances' traces: < 1 varies less) and the FD of frame-to-frame
  // differences, in the PCA's units (standardised with `raw`, else centred;
  // every frame, no sampling).
  std::vector<double> group_pose, group_pose_mean, group_pose_scale, group_vel;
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

  // Score adds the per-group breakdown from here on (the reference's side
  // is fitted once, here).
  void SetGroups(std::vector<FeatureGroup> groups);
  const std::vector<FeatureGroup>& groups() const { return groups_; }

  double pca_explained() const { return pca_.explained(); }
  Eigen::MatrixXd Project(const Eigen::MatrixXd& s) const { return pca_.Project(s); }

 private:
  bool raw_;
  int max_clips_;
  Rng rng_;
  Pca pca_;
  KMeans kmeans_;
  std::vector<Eigen::MatrixXd> ref_raw_, ref_pca_;
  // Per group: the Gaussians of single frames and of frame-to-frame
  // differences of `seqs`, in the PCA's units.
  struct GroupFit {
    Gaussian pose, vel;
  };
  std::vector<GroupFit> FitGroups(const std::vector<Eigen::MatrixXd>& seqs) const;

  std::vector<FeatureGroup> groups_;
  std::vector<GroupFit> ref_groups_;  // of ref_raw_
};

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_METRICS_QUALITY_H_
