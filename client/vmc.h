// The VMC protocol (Virtual Motion Capture, OSC over UDP) as a Performer
// sends it to VSeeFace, VNyan, VMagicMirror, Warudo, EVMC4U or VRM4U: what a
// face frame becomes. Per frame, in this order:
//   /VMC/Ext/Blend/Val (s name, f value)    every blendshape
//   /VMC/Ext/Blend/Apply                     after the values
//   /VMC/Ext/Bone/Pos (s "Head", f px py pz qx qy qz qw)
//   /VMC/Ext/Bone/Pos (s "LeftEye" / "RightEye", ...)   when the model has eye angles
//   /VMC/Ext/OK (i 1)                        tracking on
//   /VMC/Ext/T (f seconds)                   the frame's time
// Blendshape names: ARKit "perfect sync" PascalCase as Live Link Face writes
// them (EyeBlinkLeft, JawOpen, ...), or VRM 0.x presets (VmcVrm0Mapping()).
// Rotations: HeadPitch / HeadYaw / HeadRoll (radians) are rotations about
// Unity's X (right), Y (up) and Z (forward) axes, composed as Unity's
// Quaternion.Euler does (Z first, then X, then Y); eye yaw/pitch/roll
// likewise. Positions are a humanoid's rest offsets (kVmcHeadRestPosition,
// ...): receivers that take bone positions from the Performer (EVMC4U does
// by default) keep the head above the neck and the eyes in the head;
// receivers that keep their avatar's own offsets ignore them.
#ifndef UNDRIVEN_CLIENT_VMC_H_
#define UNDRIVEN_CLIENT_VMC_H_

#include <array>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "client/osc.h"

namespace undriven {

enum class VmcBlendNames { kArkit, kVrm0 };

// Local bone positions (metres, Unity axes: X right, Y up, Z forward; the
// avatar faces +Z, so its left is -X) of a 1.6 m VRM humanoid at rest: the
// head relative to the neck, each eye relative to the head.
inline constexpr std::array<float, 3> kVmcHeadRestPosition = {0.0f, 0.095f, 0.0f};
inline constexpr std::array<float, 3> kVmcLeftEyeRestPosition = {-0.031f, 0.066f, 0.058f};
inline constexpr std::array<float, 3> kVmcRightEyeRestPosition = {0.031f, 0.066f, 0.058f};

// One VRM 0.x preset: its value is the mean of `sources` (ARKit names),
// clamped to [0, 1]. Blink / Blink_L / Blink_R are special: Blink =
// min(EyeBlinkLeft, EyeBlinkRight) and Blink_L / Blink_R the rest of each
// eye, so an avatar with all three clips closes each eye exactly as far as
// the ARKit values say.
struct VmcPreset {
  const char* name;
  std::vector<const char*> sources;
};
const std::vector<VmcPreset>& VmcVrm0Mapping();

// Quaternion (x, y, z, w) of Unity's Quaternion.Euler(pitch, yaw, roll) for
// angles in radians.
std::array<float, 4> UnityEulerToQuaternion(float pitch, float yaw, float roll);

class VmcFaceMapper {
 public:
  // InvalidArgument when the features hold no ARKit blendshape.
  static absl::StatusOr<VmcFaceMapper> Create(const std::vector<std::string>& feature_names,
                                              VmcBlendNames names);
  // The messages of one frame (values in feature order) at `seconds`.
  std::vector<OscMessage> Frame(const float* values, double seconds) const;
  int blendshapes_sent() const;
  // The VRM 0.x presets' values of one frame, in VmcVrm0Mapping() order:
  // what --blend_names=vrm0 sends, and what `undriven web` gives a VRM
  // without ARKit expressions.
  void Vrm0Presets(const float* values, std::vector<float>* out) const;
  // The Head bone's local rotation it sends (Unity's frame, x y z w):
  // Quaternion.Euler(HeadPitch, HeadYaw, HeadRoll).
  std::array<float, 4> HeadRotation(const float* values) const;

 private:
  VmcFaceMapper() = default;
  VmcBlendNames names_ = VmcBlendNames::kArkit;
  std::vector<std::pair<std::string, int>> arkit_;  // ARKit name, feature index
  std::vector<std::vector<int>> preset_sources_;    // vrm0: feature indices per preset
  int blink_left_ = -1, blink_right_ = -1;
  int head_[3] = {-1, -1, -1};                     // yaw, pitch, roll
  int eyes_[2][3] = {{-1, -1, -1}, {-1, -1, -1}};  // left, right: yaw, pitch, roll
};

// The inverse of UnityEulerToQuaternion: (pitch, yaw, roll) in radians of a
// unit quaternion (x, y, z, w); pitch in [-pi/2, pi/2].
std::array<float, 3> UnityQuaternionToEuler(const std::array<float, 4>& q);

// The Assistant side (`undriven vmc --listen`): VMC messages from a tracker
// (VSeeFace, iFacialMocap or Warudo as a VMC sender) become face frames in
// the model's feature order.
//   /VMC/Ext/Blend/Val (s name, f value)   ARKit names, any letter case
//   /VMC/Ext/Blend/Apply                   completes a frame
//   /VMC/Ext/Bone/Pos (s "Head", f px py pz qx qy qz qw)   HeadPitch/Yaw/Roll
// Channels a tracker does not send keep their last value (0 at first).
class VmcTrackerInput {
 public:
  // InvalidArgument when the features hold no ARKit blendshape.
  static absl::StatusOr<VmcTrackerInput> Create(const std::vector<std::string>& feature_names);
  // One received message; true when it completed a frame (frame() is new).
  bool Add(const OscReceived& m);
  const std::vector<float>& frame() const { return frame_; }
  int64_t frames() const { return frames_; }
  // Messages that were not understood: unknown names, wrong argument types.
  int64_t ignored() const { return ignored_; }

 private:
  VmcTrackerInput() = default;
  std::vector<std::pair<std::string, int>> by_lower_name_;  // sorted: lower-case name, feature
  std::vector<float> current_, frame_;
  int head_[3] = {-1, -1, -1};  // yaw, pitch, roll
  int64_t frames_ = 0, ignored_ = 0;
};

}  // namespace undriven

#endif  // UNDRIVEN_CLIENT_VMC_H_
