// The common representation of motion: a clip of feature frames plus the
// spec that says what each feature is.
//
// Frames are d x T, one column per frame (column-major, so a frame is
// contiguous). Every feature is continuous and free of wrap-around, so a model
// can interpolate and difference them (see body_features.h, face_features.h).
#ifndef UNDRIVEN_ENGINE_DATA_MOTION_H_
#define UNDRIVEN_ENGINE_DATA_MOTION_H_

#include <string>
#include <vector>

#include "Eigen/Core"
#include "absl/status/statusor.h"

namespace undriven {

enum class MotionKind { kBody = 1, kFace = 2 };

const char* MotionKindName(MotionKind kind);
absl::StatusOr<MotionKind> ParseMotionKind(const std::string& name);

// What a feature vector means. Everything an exporter needs travels here, so a
// checkpoint that stores a FeatureSpec can turn generated frames back into files.
struct FeatureSpec {
  MotionKind kind = MotionKind::kFace;
  double fps = 30;
  std::vector<std::string> names;  // one per feature dimension
  // Body only: the rig as a BVH HIERARCHY section, and the joint whose world
  // transform carries the root trajectory.
  std::string bvh_hierarchy;
  std::string motion_root;

  int dim() const { return static_cast<int>(names.size()); }
};

struct MotionClip {
  std::string source;      // file it came from
  Eigen::MatrixXf frames;  // d x T
  // What the take shows (labels.h): its action ("bow", "wave-right-hand")
  // and style ("tired"; a face take's emotion). Empty: unlabelled.
  std::string action;
  std::string style;

  int num_frames() const { return static_cast<int>(frames.cols()); }
};

// Linearly resamples frames taken at `times` (seconds, increasing) onto a grid
// times[0] + k / target_fps covering [times.front(), times.back()].
// REQUIRES: times.size() == frames.cols() >= 1, target_fps > 0.
Eigen::MatrixXd ResampleFrames(const Eigen::MatrixXd& frames, const std::vector<double>& times,
                               double target_fps);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_DATA_MOTION_H_
