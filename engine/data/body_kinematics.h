// Forward kinematics on body features: where the joints of a feature frame
// are, relative to the character (no trajectory integration needed).
//
// Positions are in the heading frame of the frame itself: the motion root
// is at (0, root_height, 0), Y is up and the root's heading is removed, so a
// joint's Y is its world height and its X/Z its horizontal offset from the
// root. Feet are the joints a character stands on: every joint whose name
// contains "toe" (case-insensitive), or, if there is none, "foot" or
// "ankle".
#ifndef UNDRIVEN_ENGINE_DATA_BODY_KINEMATICS_H_
#define UNDRIVEN_ENGINE_DATA_BODY_KINEMATICS_H_

#include <string>
#include <vector>

#include "Eigen/Core"
#include "engine/data/body_features.h"

namespace undriven {

class BodyKinematics {
 public:
  explicit BodyKinematics(BodyRig rig);

  const BodyRig& rig() const { return rig_; }
  // Joint indices of the feet (see above), file order; may be empty.
  const std::vector<int>& feet() const { return feet_; }
  std::vector<std::string> FootNames() const;

  // Positions of `joints` for one feature frame `x` (rig.dim() values).
  void Positions(const float* x, const std::vector<int>& joints, Eigen::Vector3d* out) const;

  // Rotations and positions of every joint from the root down (heading
  // frame; joints above the root are left as they are).
  void Pose(const float* x, std::vector<Eigen::Matrix3d>* r, std::vector<Eigen::Vector3d>* p) const;
  // Offset of joint j's 6-D rotation in a frame, -1 if it has none.
  int FeatureOf(int joint) const { return feature_of_[joint]; }

  // A foot's leg: hip, knee, ankle (the foot's three ancestors), each with a
  // rotation in the features; absent when the rig has no such chain.
  struct Leg {
    int hip = -1, knee = -1, ankle = -1, foot = -1;
  };
  const std::vector<Leg>& legs() const { return legs_; }  // one per foot, hip < 0 if none

 private:
  BodyRig rig_;
  std::vector<int> feature_of_;   // joint -> offset of its 6-D rotation in a frame, -1 if none
  std::vector<bool> below_root_;  // joint is the motion root or one of its descendants
  std::vector<int> feet_;
  std::vector<Leg> legs_;
};

// Two-bone IK: turns the leg's hip and knee (world rotations r, positions p
// from Pose) so that its ankle reaches `ankle_target`, the ankle keeping its
// world rotation; writes the new local rotations of hip, knee and ankle into
// the frame `x`. A target out of reach gets the leg as close as it goes.
void SolveLeg(const BodyKinematics& kin, const BodyKinematics::Leg& leg,
              const Eigen::Vector3d& ankle_target, const std::vector<Eigen::Matrix3d>& r,
              const std::vector<Eigen::Vector3d>& p, float* x);

// World positions of the feet over a sequence of raw feature frames
// (rig.dim() x T at `fps`), integrating the root's planar velocity and yaw
// rate from the origin as BodyFramesToBvh does. out[f] is 3 x T.
std::vector<Eigen::Matrix3Xd> WorldFootTracks(const BodyKinematics& kin, const Eigen::MatrixXf& x,
                                              double fps);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_DATA_BODY_KINEMATICS_H_
