// What a person watching the stream notices and FD does not: feet that
// slide (bodies), blinks that are too rare or too slow, a head that never
// moves (faces). One row per method, next to the FD table.
#ifndef UNDRIVEN_ENGINE_METRICS_VIEWER_MEASURES_H_
#define UNDRIVEN_ENGINE_METRICS_VIEWER_MEASURES_H_

#include <memory>
#include <string>
#include <vector>

#include "Eigen/Core"
#include "engine/data/body_kinematics.h"
#include "engine/data/motion.h"
#include "engine/metrics/blinks.h"
#include "engine/metrics/foot_contact.h"

namespace undriven {

struct ViewerRow {
  std::string name;
  FootContactMeasures feet;  // bodies
  BlinkMeasures blinks;      // faces
  // Faces with head motion in the reference: FD-5 of the head channels
  // (yaw, pitch, roll; no PCA) and of their frame-to-frame velocity, against
  // the reference's head channels; the head channels' mean std (radians)
  // over windows as long as the reference's clips.
  double head_fd5 = -1, head_vel_fd5 = -1, head_std = -1;
};

class ViewerMeasurer {
 public:
  // `reference`: raw test sequences (for the head FD). Bodies need a rig in
  // `spec` (BodyRigFromSpec).
  ViewerMeasurer(const FeatureSpec& spec, const std::vector<Eigen::MatrixXd>& reference,
                 uint64_t seed);

  ViewerRow Measure(const std::string& name, const std::vector<Eigen::MatrixXd>& seqs) const;
  // Whether the reference has head motion (the head measures apply).
  bool has_head() const { return !reference_head_.empty(); }
  // FD-5 of the head channels between the first and the last `span` frames
  // of long runs (as QualityEvaluator::Drift, no PCA); -1 without head motion.
  double HeadDrift(const std::vector<Eigen::MatrixXd>& long_runs, int span) const;
  // Mean over sequences and the three head channels of the largest
  // autocorrelation peak at lags 21 .. min(500, L/2); -1 without head motion.
  double HeadPeriodicity(const std::vector<Eigen::MatrixXd>& seqs) const;
  // Markdown table of `rows` (a header and one line each).
  std::string Table(const std::vector<ViewerRow>& rows) const;

 private:
  FeatureSpec spec_;
  std::shared_ptr<const BodyKinematics> kin_;
  int blink_channel_ = -1;
  int head_[3] = {-1, -1, -1};
  std::vector<Eigen::MatrixXd> reference_head_;
  // The reference clips' mean length: head std is measured over windows of
  // it, so long generated runs compare with short real clips.
  int reference_length_ = 0;
  Eigen::MatrixXd Head(const Eigen::MatrixXd& s) const;  // 3 x T
  uint64_t seed_;
};

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_METRICS_VIEWER_MEASURES_H_
