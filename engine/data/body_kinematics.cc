#include "engine/data/body_kinematics.h"

#include <algorithm>
#include <cctype>

#include "Eigen/Geometry"

namespace undriven {
namespace {

bool NameHas(const std::string& name, const char* part) {
  std::string lower(name);
  std::transform(lower.begin(), lower.end(), lower.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return lower.find(part) != std::string::npos;
}

Eigen::Matrix3d Rotation6d(const float* x) {
  double r6[6];
  for (int i = 0; i < 6; ++i) r6[i] = x[i];
  return RotationFrom6d(r6);
}

}  // namespace

BodyKinematics::BodyKinematics(BodyRig rig) : rig_(std::move(rig)) {
  const BvhSkeleton& sk = rig_.skeleton;
  const int J = static_cast<int>(sk.joints.size());
  feature_of_.assign(J, -1);
  int k = 4;
  for (int j : rig_.rotation_joints) {
    feature_of_[j] = k;
    k += 6;
  }
  below_root_.assign(J, false);
  for (int j = 0; j < J; ++j) {
    const int p = sk.joints[j].parent;
    below_root_[j] = j == rig_.motion_root || (p >= 0 && below_root_[p]);
  }
  for (const char* part : {"toe", "foot", "ankle"}) {
    for (int j = 0; j < J; ++j)
      if (below_root_[j] && j != rig_.motion_root && NameHas(sk.joints[j].name, part))
        feet_.push_back(j);
    if (!feet_.empty()) break;
  }
  for (int f : feet_) {
    Leg leg;
    leg.foot = f;
    leg.ankle = sk.joints[f].parent;
    leg.knee = leg.ankle >= 0 ? sk.joints[leg.ankle].parent : -1;
    leg.hip = leg.knee >= 0 ? sk.joints[leg.knee].parent : -1;
    const bool ok = leg.hip >= 0 && below_root_[leg.hip] && leg.hip != rig_.motion_root &&
                    feature_of_[leg.hip] >= 0 && feature_of_[leg.knee] >= 0 &&
                    feature_of_[leg.ankle] >= 0;
    if (!ok) leg.hip = -1;
    legs_.push_back(leg);
  }
}

void BodyKinematics::Pose(const float* x, std::vector<Eigen::Matrix3d>* r,
                          std::vector<Eigen::Vector3d>* p) const {
  const BvhSkeleton& sk = rig_.skeleton;
  const int J = static_cast<int>(sk.joints.size());
  r->assign(J, Eigen::Matrix3d::Identity());
  p->assign(J, Eigen::Vector3d::Zero());
  for (int j = rig_.motion_root; j < J; ++j) {
    if (!below_root_[j]) continue;
    const int f = feature_of_[j];
    const Eigen::Matrix3d local = f >= 0 ? Rotation6d(x + f) : Eigen::Matrix3d::Identity();
    if (j == rig_.motion_root) {
      (*r)[j] = local;
      (*p)[j] = Eigen::Vector3d(0, x[0], 0);
    } else {
      const int par = sk.joints[j].parent;
      (*p)[j] = (*p)[par] + (*r)[par] * sk.joints[j].offset;
      (*r)[j] = (*r)[par] * local;
    }
  }
}

namespace {

double AngleBetween(const Eigen::Vector3d& a, const Eigen::Vector3d& b) {
  const double n = a.norm() * b.norm();
  if (n < 1e-12) return 0;
  return std::acos(std::clamp(a.dot(b) / n, -1.0, 1.0));
}

Eigen::Matrix3d AxisAngle(double angle, const Eigen::Vector3d& axis) {
  const double n = axis.norm();
  if (n < 1e-12 || angle == 0) return Eigen::Matrix3d::Identity();
  return Eigen::AngleAxisd(angle, axis / n).toRotationMatrix();
}

void Write6d(const Eigen::Matrix3d& r, float* out) {
  double r6[6];
  RotationTo6d(r, r6);
  for (int i = 0; i < 6; ++i) out[i] = static_cast<float>(r6[i]);
}

}  // namespace

void SolveLeg(const BodyKinematics& kin, const BodyKinematics::Leg& leg,
              const Eigen::Vector3d& target, const std::vector<Eigen::Matrix3d>& r,
              const std::vector<Eigen::Vector3d>& p, float* x) {
  if (leg.hip < 0) return;
  const BvhSkeleton& sk = kin.rig().skeleton;
  const Eigen::Vector3d a = p[leg.hip], b = p[leg.knee], c = p[leg.ankle];
  const double lab = (b - a).norm(), lcb = (b - c).norm();
  if (lab < 1e-9 || lcb < 1e-9) return;
  const double eps = 1e-4 * (lab + lcb);
  const double lat = std::clamp((target - a).norm(), std::abs(lab - lcb) + eps, lab + lcb - eps);
  // Holden's two-joint IK: open or close the knee to the target distance,
  // then swing the hip toward the target.
  const double ac_ab_0 = AngleBetween(c - a, b - a);
  const double ba_bc_0 = AngleBetween(a - b, c - b);
  const double ac_at_0 = AngleBetween(c - a, target - a);
  const double ac_ab_1 =
      std::acos(std::clamp((lcb * lcb - lab * lab - lat * lat) / (-2 * lab * lat), -1.0, 1.0));
  const double ba_bc_1 =
      std::acos(std::clamp((lat * lat - lab * lab - lcb * lcb) / (-2 * lab * lcb), -1.0, 1.0));
  Eigen::Vector3d axis0 = (c - a).cross(b - a);
  if (axis0.norm() < 1e-9) axis0 = r[leg.hip] * Eigen::Vector3d::UnitX();  // a straight leg
  const Eigen::Vector3d axis1 = (c - a).cross(target - a);
  const Eigen::Matrix3d hip_turn = AxisAngle(ac_at_0, axis1) * AxisAngle(ac_ab_1 - ac_ab_0, axis0);
  const Eigen::Matrix3d hip = hip_turn * r[leg.hip];
  const Eigen::Matrix3d knee = hip_turn * AxisAngle(ba_bc_1 - ba_bc_0, axis0) * r[leg.knee];
  const Eigen::Matrix3d& ankle = r[leg.ankle];  // the foot keeps its world rotation
  const int parent = sk.joints[leg.hip].parent;
  Write6d(r[parent].transpose() * hip, x + kin.FeatureOf(leg.hip));
  Write6d(hip.transpose() * knee, x + kin.FeatureOf(leg.knee));
  Write6d(knee.transpose() * ankle, x + kin.FeatureOf(leg.ankle));
}

std::vector<std::string> BodyKinematics::FootNames() const {
  std::vector<std::string> names;
  for (int j : feet_) names.push_back(rig_.skeleton.joints[j].name);
  return names;
}

void BodyKinematics::Positions(const float* x, const std::vector<int>& joints,
                               Eigen::Vector3d* out) const {
  const BvhSkeleton& sk = rig_.skeleton;
  const int J = static_cast<int>(sk.joints.size());
  // Parents precede children (file order): one pass from the root down, up
  // to the last joint asked for.
  const int last = joints.empty() ? -1 : *std::max_element(joints.begin(), joints.end());
  std::vector<Eigen::Matrix3d> r(J);
  std::vector<Eigen::Vector3d> p(J);
  for (int j = rig_.motion_root; j <= last && j < J; ++j) {
    if (!below_root_[j]) continue;
    const int f = feature_of_[j];
    const Eigen::Matrix3d local = f >= 0 ? Rotation6d(x + f) : Eigen::Matrix3d::Identity();
    if (j == rig_.motion_root) {
      r[j] = local;  // heading already removed
      p[j] = Eigen::Vector3d(0, x[0], 0);
    } else {
      const int par = sk.joints[j].parent;
      p[j] = p[par] + r[par] * sk.joints[j].offset;
      r[j] = r[par] * local;
    }
  }
  for (size_t i = 0; i < joints.size(); ++i) out[i] = p[joints[i]];
}

std::vector<Eigen::Matrix3Xd> WorldFootTracks(const BodyKinematics& kin, const Eigen::MatrixXf& x,
                                              double fps) {
  const std::vector<int>& feet = kin.feet();
  const int T = static_cast<int>(x.cols());
  std::vector<Eigen::Matrix3Xd> out(feet.size(), Eigen::Matrix3Xd(3, T));
  std::vector<Eigen::Vector3d> local(feet.size());
  double heading = 0;
  Eigen::Vector3d planar = Eigen::Vector3d::Zero();
  for (int t = 0; t < T; ++t) {
    const float* f = x.col(t).data();
    if (t > 0) {
      planar += Eigen::AngleAxisd(heading, Eigen::Vector3d::UnitY()) *
                Eigen::Vector3d(f[1], 0, f[2]) / fps;
      heading += f[3] / fps;
    }
    kin.Positions(f, feet, local.data());
    const Eigen::Matrix3d yaw =
        Eigen::AngleAxisd(heading, Eigen::Vector3d::UnitY()).toRotationMatrix();
    for (size_t i = 0; i < feet.size(); ++i) out[i].col(t) = planar + yaw * local[i];
  }
  return out;
}

}  // namespace undriven
