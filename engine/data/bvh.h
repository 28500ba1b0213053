// BVH (Biovision Hierarchy) motion files: parse and write.
//
// Handles any rig: an arbitrary joint tree, 3 or 6 channels per joint (any
// subset of X/Y/Z position and rotation, in any order), any frame time.
// Rotation channels compose in the order they are listed, as BVH defines it:
// for "Zrotation Xrotation Yrotation" a joint's local rotation is
// Rz * Rx * Ry (angles in degrees).
//
//   absl::StatusOr<BvhClip> clip = ParseBvh(text, "walk.bvh");
//   if (!clip.ok()) return clip.status();  // "walk.bvh:12: expected '{' ..."
//
// Parsing takes bytes, not a path, so it can be fuzzed and tested without files.
#ifndef UNDRIVEN_ENGINE_DATA_BVH_H_
#define UNDRIVEN_ENGINE_DATA_BVH_H_

#include <string>
#include <vector>

#include "Eigen/Core"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace undriven {

enum class BvhChannel { kXposition, kYposition, kZposition, kXrotation, kYrotation, kZrotation };

struct BvhJoint {
  std::string name;
  int parent = -1;  // index into BvhSkeleton::joints; -1 for a root
  Eigen::Vector3d offset = Eigen::Vector3d::Zero();
  std::vector<BvhChannel> channels;
  int first_channel = 0;  // column of the first channel in a frame row
  bool has_end_site = false;
  Eigen::Vector3d end_site = Eigen::Vector3d::Zero();
};

// Joints in file (depth-first) order: a parent always precedes its children.
struct BvhSkeleton {
  std::vector<BvhJoint> joints;
  int num_channels = 0;

  int FindJoint(absl::string_view name) const;
};

struct BvhClip {
  BvhSkeleton skeleton;
  double frame_time = 0;  // seconds per frame
  // num_channels x num_frames, one column per frame, in file channel order.
  Eigen::MatrixXd values;

  int num_frames() const { return static_cast<int>(values.cols()); }
};

// Parses a whole BVH file. `source` names it in error messages. Fails with
// InvalidArgument "<source>:<line>: <problem>" on any malformed input; never
// returns a partial clip.
absl::StatusOr<BvhClip> ParseBvh(absl::string_view text, absl::string_view source);

// Writes a clip as BVH text (angles and positions with 6 decimals).
std::string WriteBvh(const BvhClip& clip);

// The hierarchy section alone ("HIERARCHY ... "), e.g. to store a rig.
std::string WriteBvhHierarchy(const BvhSkeleton& skeleton);

// Whether `joint` has any rotation channel.
bool JointHasRotation(const BvhJoint& joint);

// Local translation of `joint` in one frame: its position channels where it
// has them, its offset elsewhere.
Eigen::Vector3d JointLocalTranslation(const BvhJoint& joint, const double* frame_row);

// Sets the position channels of `joint` in `frame_row` to `t` (the others stay).
void SetJointLocalTranslation(const BvhJoint& joint, const Eigen::Vector3d& t, double* frame_row);

// Local rotation of `joint` in one frame, composed from its rotation channels.
Eigen::Matrix3d JointLocalRotation(const BvhJoint& joint, const double* frame_row);

// Sets the rotation channels of `joint` in `frame_row` so that they compose to `r`.
// REQUIRES: `joint` has exactly three distinct rotation channels.
void SetJointLocalRotation(const BvhJoint& joint, const Eigen::Matrix3d& r, double* frame_row);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_DATA_BVH_H_
