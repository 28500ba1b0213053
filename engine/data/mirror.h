// Left/right mirror images of motion, to double the training data
// (`undriven-train --mirror`): a take played by the other side of the face or
// body is as real a motion as the take itself, and a model that has seen both
// generalises better to takes it has never seen.
//
//   absl::StatusOr<MotionMirror> m = MotionMirror::ForClips(spec, train_clips);
//   if (!m.ok()) return m.status();  // names the channel or joint at fault
//   Eigen::MatrixXf image = m->Apply(clip.frames);
//
// Faces (by channel name): every "...Left..." channel trades places with its
// "...Right..." partner (EyeBlinkLeft <-> EyeBlinkRight, JawLeft <-> JawRight,
// LeftEyeYaw <-> RightEyeYaw), and the angles about the vertical and the
// forward axis change sign (channels named "...Yaw" and "...Roll"); pitch and
// the unpaired blendshapes stay.
//
// Bodies (by rig): the pose is reflected through the world's vertical X = 0
// plane, M = diag(-1, 1, 1), and every joint takes the place of its partner
// ("_L" <-> "_R", "Left" <-> "Right", ...; centre joints are their own). A
// joint's frame is not a mirror of its partner's in general (rigs bake joint
// orients into the rest offsets), so each joint j gets a reflection C_j of its
// own frame, and the image's local rotation and translation are
//
//   R'_{partner(j)} = C_parent^T R_j C_j,  t'_{partner(j)} = C_parent^T t_j
//
// (C of the world is M). Then every joint's world position is M times its
// partner's, by induction down the tree. C_j is the axis reflection (one of
// the four diagonal +-1 matrices with determinant -1) that maps the partner's
// child offsets onto j's; where several do (a bone along one axis leaves its
// twist open), the one whose mirrored mean rotation is closest to the
// partner's mean rotation over `clips`. A rig no reflection fits (offsets not
// left/right symmetric, a joint whose partner has another parent or other
// channels) is refused naming the joint.
//
// Mirroring twice gives the clip back (up to rounding). A training clip's
// image is named "<source>" kMirroredMarker (dataset.h): it belongs to the
// same take, so a split or a held-out set keeps a take and its image together.
#ifndef UNDRIVEN_ENGINE_DATA_MIRROR_H_
#define UNDRIVEN_ENGINE_DATA_MIRROR_H_

#include <string>
#include <vector>

#include "Eigen/Core"
#include "absl/status/statusor.h"
#include "engine/data/body_features.h"
#include "engine/data/bvh.h"
#include "engine/data/dataset.h"
#include "engine/data/motion.h"

namespace undriven {

class MotionMirror {
 public:
  // Faces need only the spec. Bodies choose each joint's reflection from the
  // rig's offsets and, where those leave it open, the mean rotations of
  // `clips` (feature frames in the spec's units, not normalised).
  static absl::StatusOr<MotionMirror> ForClips(const FeatureSpec& spec,
                                               const std::vector<MotionClip>& clips);

  // The mirror image of `frames` (spec.dim() x T, not normalised).
  Eigen::MatrixXf Apply(const Eigen::MatrixXf& frames) const;

  // Bodies: the image of a BVH clip on the rig (same skeleton, same channels).
  BvhClip ApplyToBvh(const BvhClip& clip) const;

  // Bodies: joint j's partner (itself for a centre joint) and its reflection.
  int partner(int joint) const { return partner_[joint]; }
  const Eigen::Matrix3d& reflection(int joint) const { return reflection_[joint]; }

 private:
  MotionKind kind_ = MotionKind::kFace;
  int dim_ = 0;
  // Faces: channel i of the image is sign_[i] * channel source_[i].
  std::vector<int> source_;
  std::vector<float> sign_;
  // Bodies.
  BodyRig rig_;
  double fps_ = 30;
  std::vector<int> partner_;
  std::vector<Eigen::Matrix3d> reflection_;
};

// The name of a joint or channel's left/right partner ("Foot_L" -> "Foot_R",
// "EyeBlinkLeft" -> "EyeBlinkRight", "LeftEyeYaw" -> "RightEyeYaw"), or the
// name itself when it has no side.
std::string MirroredName(const std::string& name);

// Which side a name's marker says ("Shoulder_L": left; "Neck": centre).
enum class Side { kCentre, kLeft, kRight };
Side SideOfName(const std::string& name);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_DATA_MIRROR_H_
