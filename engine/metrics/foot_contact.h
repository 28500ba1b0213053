// Foot skating, as a viewer of the BVH sees it: where a foot is on the floor,
// how fast it slides.
//
// Per sequence and foot, the floor is a robust low of the foot's height (its
// 5th percentile); the foot is planted in a frame when it is within
// `contact_height` (rig units; 3 cm on a centimetre rig) of that floor. The
// planted speed is its horizontal world speed in such frames (trajectory
// integrated from the features, as the BVH exporter does).
#ifndef UNDRIVEN_ENGINE_METRICS_FOOT_CONTACT_H_
#define UNDRIVEN_ENGINE_METRICS_FOOT_CONTACT_H_

#include <vector>

#include "Eigen/Core"
#include "engine/data/body_kinematics.h"

namespace undriven {

struct FootContactMeasures {
  double planted_speed_mean = 0;    // rig units / s, over planted (foot, frame) pairs
  double planted_speed_median = 0;  // rig units / s
  double planted_share = 0;         // frames with at least one planted foot / frames
  int64_t planted_samples = 0;
  int64_t frames = 0;
};

// `frames`: raw feature sequences (rig.dim() x T each) at `fps`.
FootContactMeasures MeasureFootContact(const BodyKinematics& kin,
                                       const std::vector<Eigen::MatrixXf>& frames, double fps,
                                       double contact_height = 3.0);

// The height below which a foot counts as on the floor in `frames`: per foot,
// the median over sequences of each sequence's robust low (5th percentile).
std::vector<double> FootFloorHeights(const BodyKinematics& kin,
                                     const std::vector<Eigen::MatrixXf>& frames);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_METRICS_FOOT_CONTACT_H_
