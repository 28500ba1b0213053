// The VMC protocol for bodies: what a body feature frame becomes, as a VMC
// Performer sends it to VSeeFace, VNyan, Warudo, EVMC4U or VRM4U.
//
// Per frame:
//   /VMC/Ext/Root/Pos (s "root", f px py pz qx qy qz qw)   the trajectory
//   /VMC/Ext/Bone/Pos (s name, f px py pz qx qy qz qw)      every mapped bone,
//        Unity HumanBodyBones names (Hips, Spine, Chest, Neck, Head,
//        LeftUpperArm, ...), local position and rotation
//   /VMC/Ext/OK (i 1), /VMC/Ext/T (f seconds)
//
// Retargeting. Receivers apply a bone's local rotation to a normalized
// humanoid (VRM, Unity Humanoid), whose every bone is identity in its T-pose.
// A mocap rig's rest pose is not a T-pose (the Bandai rig's zero pose lies
// along +X), so the mapping file names a *reference* frame of the rig in a
// natural standing pose. A bone's world rotation is then
//     W = G * G_ref^-1 * S
// with G the joint's world rotation in the frame (heading removed), G_ref in
// the reference, and S the swing that takes the bone's T-pose direction to
// its reference direction: identity for spine, neck, head, legs and feet
// (they stand the same in both), the arm bones' hanging angle for
// shoulders, arms and hands. The local rotation sent is W_parent^-1 * W
// (parent: the nearest mapped ancestor; the root for Hips).
//
// Unity's frame. The character's left (the mapping's LeftUpperLeg minus
// RightUpperLeg in the reference, made horizontal), up (+Y) and forward
// (left x up) in the rig's right-handed coordinates become Unity's -X, +Y
// and +Z (left-handed): with M the matrix whose rows are right, up and
// forward, a vector v becomes M v and a rotation R becomes M R M^T (M has
// determinant -1: the handedness flip). Quaternions are (x, y, z, w).
// Positions are metres (`scale`: metres per rig unit): Hips at the root
// height, other bones their T-pose offset from the parent, the root the
// integrated trajectory (root velocities and yaw rate, as BodyFramesToBvh
// integrates them).
//
// Mapping file (text; '#' starts a comment):
//   scale 0.01                       metres per rig unit
//   bone <HumanBodyBones name> <rig joint>     one per mapped bone
//   reference <one BVH frame line: every channel of the rig, file order>
#ifndef UNDRIVEN_CLIENT_VMC_BODY_H_
#define UNDRIVEN_CLIENT_VMC_BODY_H_

#include <array>
#include <optional>
#include <string>
#include <vector>

#include "Eigen/Core"
#include "absl/status/statusor.h"
#include "client/osc.h"
#include "engine/data/body_kinematics.h"

namespace undriven {

struct VmcBodyMapping {
  double scale = 0.01;
  std::vector<std::pair<std::string, std::string>> bones;  // Unity name, rig joint
  std::vector<double> reference;                           // a BVH frame line

  // InvalidArgument naming `source`, the line and the problem.
  static absl::StatusOr<VmcBodyMapping> Parse(absl::string_view text, absl::string_view source);
};

class VmcBodyMapper {
 public:
  // InvalidArgument when a bone names a joint the rig lacks, a Unity name is
  // unknown or repeated, the reference has the wrong number of values, or
  // the mapping has no Hips / no left and right legs (or arms) to find the
  // character's left with.
  static absl::StatusOr<VmcBodyMapper> Create(const BodyRig& rig, const VmcBodyMapping& mapping,
                                              double fps);

  // One frame in Unity's frame: the root's integrated trajectory (metres,
  // a yaw) and every mapped bone. Frames must come in order: the root's
  // trajectory integrates over them. Frame() sends this; `undriven web`
  // hands the same to the page's avatar.
  struct Bone {
    std::string name;
    std::array<float, 3> position;
    std::array<float, 4> rotation;
  };
  struct Pose {
    std::array<float, 3> root_position;
    std::array<float, 4> root_rotation;
    std::vector<Bone> bones;
  };
  Pose Step(const float* x);

  // The messages of one frame (rig.dim() raw feature values) at `seconds`:
  // Step() as VMC.
  std::vector<OscMessage> Frame(const float* x, double seconds);

  // One frame's bones: Unity name, local position (metres) and rotation
  // (x, y, z, w), in the order sent; no trajectory (Step() integrates it).
  std::vector<Bone> Bones(const float* x) const;
  int bones() const { return static_cast<int>(bones_.size()); }
  // Bone b's Unity name, its parent (an index below b's, -1 for Hips) and
  // its T-pose offset from the parent in metres (Hips: its height in the
  // mapping's reference).
  const std::string& bone_name(int b) const { return bones_[b].unity; }
  int bone_parent(int b) const { return bones_[b].parent; }
  std::array<float, 3> bone_rest(int b) const;

 private:
  struct Mapped {
    std::string unity;
    int joint = -1;
    int parent = -1;                // index into bones_, -1: the root
    Eigen::Matrix3d ref_inv_swing;  // G_ref^-1 * S
    Eigen::Vector3d t_offset;       // T-pose local offset (rig units, rig axes)
  };
  VmcBodyMapper() = default;

  std::optional<BodyKinematics> kin_;
  std::vector<Mapped> bones_;
  Eigen::Matrix3d m_ = Eigen::Matrix3d::Identity();  // rig -> Unity
  double scale_ = 0.01, fps_ = 30;
  double ref_height_ = 0;  // the root's height in the reference (rig units)
  double heading_ = 0;
  Eigen::Vector3d planar_ = Eigen::Vector3d::Zero();
  bool first_ = true;
};

}  // namespace undriven

#endif  // UNDRIVEN_CLIENT_VMC_BODY_H_
