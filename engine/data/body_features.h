// Body features: a per-frame representation of a BVH pose that is continuous,
// free of wrap-around and independent of where the character stands or faces.
//
// For a rig with motion root r (the joint whose world transform carries the
// trajectory, e.g. Hips) and J joints with rotation channels, frame t is
//
//   [0]      root_height         world Y of r (rig units, e.g. cm)
//   [1..2]   root_vel_x/_z       planar velocity of r, units/s, in the heading
//                                frame of the previous frame
//   [3]      root_yaw_rate       heading change, rad/s (wrapped difference)
//   [4..]    <joint>_r6_0..5     6-D rotation (first two matrix columns,
//                                Zhou et al. 2019) of every rotation joint:
//                                for r, its world rotation with the heading
//                                (twist about world Y) removed; for every
//                                other joint, its local rotation.
//
// Heading is the twist of r's world rotation about the up axis (Y), so no
// forward axis has to be guessed. Frame 0 repeats frame 1's velocities.
// Translation channels of joints other than r are taken as their rest offset
// when exporting.
//
// Export (BodyFramesToBvh) integrates velocities from the origin facing +0
// yaw; re-importing the result gives the same features (round trip).
#ifndef UNDRIVEN_ENGINE_DATA_BODY_FEATURES_H_
#define UNDRIVEN_ENGINE_DATA_BODY_FEATURES_H_

#include <string>
#include <vector>

#include "Eigen/Core"
#include "absl/status/statusor.h"
#include "engine/data/bvh.h"
#include "engine/data/motion.h"

namespace undriven {

// A rig plus the choices that turn its poses into features.
struct BodyRig {
  BvhSkeleton skeleton;
  int motion_root = 0;
  std::vector<int> rotation_joints;  // joints with rotation channels, file order

  int dim() const { return 4 + 6 * static_cast<int>(rotation_joints.size()); }
  std::vector<std::string> FeatureNames() const;
};

// The first joint (file order) with position channels whose values move
// during the clip; joint 0 if none moves.
int ChooseMotionRoot(const BvhClip& clip);

// Builds a rig. `motion_root` names the root joint; empty picks ChooseMotionRoot(sample).
absl::StatusOr<BodyRig> MakeBodyRig(const BvhClip& sample, const std::string& motion_root);

// The rig stored in a FeatureSpec (hierarchy text and motion root name).
absl::StatusOr<BodyRig> BodyRigFromSpec(const FeatureSpec& spec);
FeatureSpec BodySpecFromRig(const BodyRig& rig, double fps);

// Features of every frame of `clip`, at the clip's own frame rate (d x T).
// Fails if the clip's hierarchy differs from the rig's.
absl::StatusOr<Eigen::MatrixXd> BodyFeatures(const BvhClip& clip, const BodyRig& rig,
                                             const std::string& source);

// Features to a clip on the rig at `fps`.
BvhClip BodyFramesToBvh(const BodyRig& rig, const Eigen::MatrixXd& frames, double fps);

// Loads a clip's features resampled to spec.fps.
absl::StatusOr<MotionClip> BodyClipFromBvh(const BvhClip& clip, const BodyRig& rig,
                                           const std::string& source, double fps);

// 6-D rotation encoding and its inverse (Gram-Schmidt).
void RotationTo6d(const Eigen::Matrix3d& r, double* out6);
Eigen::Matrix3d RotationFrom6d(const double* in6);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_DATA_BODY_FEATURES_H_
