// The last step before a frame leaves the engine: what makes a generated
// frame one an avatar can show. Applied to the raw (denormalised) copy that
// is streamed; the policy's own state is left as the policy made it.
//
//   valid values   every channel is clamped to the training data's range
//                  (blendshapes stay in [0, 1]); channels constant in the
//                  training data are emitted as exactly that constant;
//                  a frame that is not finite is refused (Apply returns
//                  false) so the caller can repeat its last good frame.
//   planted feet   (bodies) the lowest foot is grounded: within 3 cm of
//                  the training data's floor (or below it) the root height
//                  moves so that it touches it (fading out up to 6 cm). The
//                  root's planar velocity comes from the lowest planted
//                  foot: the velocity that keeps it where it was (root
//                  motion from contacts), smoothed over a few frames so the
//                  root does not jerk - except while the token the frame was
//                  made for stands (its decoded root slower than 15 cm/s;
//                  RootMotion::kTokensWhenStill, the default): then the
//                  token's own velocity, so a standing wave or bow stands
//                  (from contacts the policy's leg jitter walked it at 6-10
//                  cm/s net and shook it at ~40, RESULTS §11.6). Without a
//                  token, or with kContacts, contacts throughout; kTokens
//                  always takes the token's (walks at the takes' pace, feet
//                  slide more), what a stream of the takes' own tokens gets
//                  (DefaultRootMotion). The contacts' anchor weight fades out
//                  between 3 and 6 cm. Any other foot that touched down is
//                  pinned where it did, by two-bone IK on its hip and knee, until it lifts above 6
//                  cm; when the pose walks more than 20 cm away from the pin the foot steps after
//                  it (lifted 8 cm on an arc over 0.25 s, one foot at a time) and is pinned where
//                  it lands.
//   blinks         (faces) the policy's eyelids are capped at the open-eye
//                  level of the training data (its 75th percentile outside
//                  blinks), and blinks are laid over them: real blink
//                  trajectories cut from the training takes, at intervals
//                  drawn from the intervals between the takes' blinks. A
//                  frame-level token held for 20 frames closes the eyes for
//                  20 frames; a person's blink lasts about 3.
//
// OutputStats are fitted from the training clips by FitOutputStats and
// stored in the checkpoint ("output.*"); a checkpoint without them gets the
// policy's range and the normalisation's constant channels only.
#ifndef UNDRIVEN_ENGINE_MODEL_OUTPUT_STAGE_H_
#define UNDRIVEN_ENGINE_MODEL_OUTPUT_STAGE_H_

#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "Eigen/Core"
#include "absl/status/statusor.h"
#include "engine/checkpoint/checkpoint.h"
#include "engine/data/body_kinematics.h"
#include "engine/data/dataset.h"
#include "engine/util/random.h"

namespace undriven {

struct OutputStats {
  Eigen::VectorXf lo, hi;  // raw range of every channel; lo == hi for a constant one

  // Bodies: feet (joint names) and the height of the floor under each.
  std::vector<std::string> feet;
  std::vector<float> foot_floor;
  float contact_height = 3.0f;  // rig units above the floor: planted
  float release_height = 6.0f;  // no correction from here up

  // Faces: the eyelid channels (-1: none) and what a blink looks like.
  int blink_left = -1, blink_right = -1;
  float eyelid_cap_left = 1.0f, eyelid_cap_right = 1.0f;
  std::vector<float> blink_intervals;          // frames from one blink's start to the next
  std::vector<Eigen::Matrix2Xf> blink_shapes;  // (left, right) over each blink's frames

  bool has_blinks() const { return blink_left >= 0 && !blink_shapes.empty(); }
};

// Fits the stats from the training clips (raw frames). `spec` tells the kind:
// bodies get feet (if the rig has any), faces get blinks (if they have an
// EyeBlinkLeft channel with blinks in it). A channel whose deviation over
// the clips is below `hold_below` (raw units; 0: none) is held at its mean
// (lo = hi = mean): what a model normalised with a floor far above that
// deviation (NormStats::Fit's min_std) does not resolve — a knee's or
// elbow's off-axis 6-D components, a hinge in the data — and would
// otherwise vary several times as much as the data does (RESULTS 11.11).
absl::StatusOr<OutputStats> FitOutputStats(const FeatureSpec& spec,
                                           const std::vector<MotionClip>& train,
                                           double hold_below = 0);

void SaveOutputStats(const OutputStats& stats, Checkpoint* ckpt);
// std::nullopt when the checkpoint has none; InvalidArgument when they do not
// fit its features.
absl::StatusOr<std::optional<OutputStats>> LoadOutputStats(const Checkpoint& ckpt);

// Where a body's planar root velocity comes from.
enum class RootMotion {
  kContacts,        // the lowest planted foot anchors it (the pose's feet)
  kTokens,          // the token asked for, as the token space decodes it
  kTokensWhenStill  // the token's when it stands (under kStillSpeed), else contacts
};
const char* RootMotionName(RootMotion m);
// What a stream of the training takes' own tokens gets (`clips_tokens`:
// frame-level tokens whose decoded velocities follow the take, so the root
// goes at the take's pace: kTokens) and what any other does (held, random
// or a client's tokens, whose decoded velocity need not fit the legs the
// policy makes: kTokensWhenStill). RESULTS §11.6.
inline RootMotion DefaultRootMotion(bool clips_tokens) {
  return clips_tokens ? RootMotion::kTokens : RootMotion::kTokensWhenStill;
}
absl::StatusOr<RootMotion> ParseRootMotion(const std::string& name);

// Per-stream state: blink timer, the feet's previous positions.
class OutputStage {
 public:
  // `kin`: the body's kinematics (null for faces, or to skip foot planting).
  // `token_velocity`: each token's planar root velocity (2 x K, raw units;
  // null: root motion from contacts only).
  OutputStage(std::shared_ptr<const OutputStats> stats, std::shared_ptr<const BodyKinematics> kin,
              double fps, uint64_t seed,
              std::shared_ptr<const Eigen::Matrix2Xf> token_velocity = nullptr);

  // Makes `frame` (raw, dim values) valid in place. False, frame untouched,
  // when it holds a NaN or infinity. `token`: the token the frame was made
  // for (-1: unknown; root motion then from contacts).
  bool Apply(float* frame, int token = -1);

  void set_root_motion(RootMotion m) { root_motion_ = m; }
  // Bodies: the root's height and / or planar velocity are given (driven
  // channels, engine/model/channel_drive.h) and kept as they are; the feet
  // are pinned against the root they make.
  void set_given_root(bool height, bool planar) {
    given_height_ = height;
    given_planar_ = planar;
  }
  RootMotion root_motion() const { return root_motion_; }

  const OutputStats& stats() const { return *stats_; }

 private:
  void PlantFeet(float* frame, int token);
  void PinFeet(float* frame);
  void FeetFromPose(const float* frame);
  void Blink(float* frame);
  int NextInterval();

  std::shared_ptr<const OutputStats> stats_;
  std::shared_ptr<const BodyKinematics> kin_;
  std::shared_ptr<const Eigen::Matrix2Xf> token_velocity_;
  RootMotion root_motion_ = RootMotion::kTokensWhenStill;
  bool given_height_ = false, given_planar_ = false;
  double fps_;
  Rng rng_;
  std::vector<Eigen::Vector3d> feet_now_, feet_prev_;
  bool have_prev_ = false;
  Eigen::Vector3d root_ = Eigen::Vector3d::Zero();  // planar position, as a viewer integrates it
  double heading_ = 0;
  Eigen::Vector2d vel_ = Eigen::Vector2d::Zero();
  bool have_vel_ = false;
  std::vector<bool> locked_;
  std::vector<Eigen::Vector3d> lock_;       // where each locked foot touched down (world)
  std::vector<int> step_;                   // frames into a step, -1: not stepping
  std::vector<Eigen::Vector3d> step_from_;  // where a step left the floor (world)
  std::vector<Eigen::Matrix3d> pose_r_;
  std::vector<Eigen::Vector3d> pose_p_;
  int until_blink_ = 0;  // frames to the next blink's start
  int blink_ = -1;       // the shape playing, or -1
  int blink_frame_ = 0;  // its frame
  bool primed_ = false;  // the first frame has been seen (it may be mid-blink)
};

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_MODEL_OUTPUT_STAGE_H_
