// Head motion for faces, taken from body mocap: the shared Live Link Face
// takes were all recorded with head rotation off (HeadYaw/Pitch/Roll are 0),
// so a face model trained on them alone never moves its head. The body takes
// have it: the Neck and Head rotations relative to the Chest.
//
// Units are Live Link Face's: radians. (The app writes the ARKit head
// transform's Euler angles; receivers such as Unreal's Live Link and VRM
// viewers apply the three values as radians to the head or neck bone, and
// public senders clamp them to [-1, 1], about +-57 degrees.) Angles are the
// Euler decomposition R = Ry(yaw) Rx(pitch) Rz(roll) of Neck * Head in the
// chest's anatomical axes (X left, Y up, Z forward; found from the rig's
// offsets, since rigs bake joint orients into their frames — the Bandai
// chest's own X runs up the spine): yaw about the up axis, pitch about the
// side axis (positive tilts the face down), roll about the forward axis. Each is taken relative to
// the body data's mean head pose, so 0 is the performers' usual posture.
#ifndef UNDRIVEN_ENGINE_DATA_HEAD_POSE_H_
#define UNDRIVEN_ENGINE_DATA_HEAD_POSE_H_

#include <string>
#include <vector>

#include "Eigen/Core"
#include "absl/status/statusor.h"
#include "engine/data/motion.h"

namespace undriven {

inline constexpr const char* kHeadChannels[3] = {"HeadYaw", "HeadPitch", "HeadRoll"};

// Yaw, pitch, roll (3 x T, radians) of Neck * Head for a body clip's
// features. NotFound when the rig has no Neck or Head rotation.
absl::StatusOr<Eigen::MatrixXf> HeadAnglesFromBody(const FeatureSpec& body_spec,
                                                   const MotionClip& body);

// The chest's anatomical axes (columns left, up, forward) in its own frame,
// as HeadAnglesFromBody takes them: computed once, they serve every clip of
// the rig through the overload below.
Eigen::Matrix3d ChestAxes(const FeatureSpec& body_spec);
absl::StatusOr<Eigen::MatrixXf> HeadAnglesFromBody(const FeatureSpec& body_spec,
                                                   const MotionClip& body,
                                                   const Eigen::Matrix3d& chest_axes);

// Gives face clips head motion: for every head track, a window of the same
// length (or the face clip's length, if shorter) from a face clip drawn at
// random by length, with the head channels replaced by the track minus
// `mean` (3).
// The face clips' other channels are kept as they are.
absl::StatusOr<std::vector<MotionClip>> PairHeadWithFace(const FeatureSpec& face_spec,
                                                         const std::vector<MotionClip>& face,
                                                         const std::vector<MotionClip>& heads,
                                                         const Eigen::Vector3f& mean,
                                                         uint64_t seed);

// A head-pose-only data set: keeps just the head channels (kHeadChannels, in
// that order) of `spec` and of every clip, so a model of head motion alone can
// be trained on the same paired clips as a face-with-head model (and scored on
// the same held-out head tracks). Returns the head spec; NotFound when a head
// channel is missing, InvalidArgument when a clip does not match `spec`.
absl::StatusOr<FeatureSpec> KeepHeadChannels(const FeatureSpec& spec,
                                             std::vector<MotionClip>* clips);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_DATA_HEAD_POSE_H_
