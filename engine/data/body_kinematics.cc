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
