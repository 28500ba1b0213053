#include "client/vmc_body.h"

#include <algorithm>
#include <cmath>

#include "Eigen/Geometry"
#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"

namespace undriven {
namespace {

// How a humanoid bone stands in Unity's T-pose, relative to a natural
// standing pose: the same (spine, head, legs, feet) or swung out sideways
// (the arm chain).
enum class TPose { kAsStanding, kLeftArm, kRightArm };

struct HumanBone {
  const char* name;
  TPose tpose;
};

constexpr HumanBone kHumanBones[] = {
    {"Hips", TPose::kAsStanding},          {"Spine", TPose::kAsStanding},
    {"Chest", TPose::kAsStanding},         {"UpperChest", TPose::kAsStanding},
    {"Neck", TPose::kAsStanding},          {"Head", TPose::kAsStanding},
    {"LeftShoulder", TPose::kLeftArm},     {"LeftUpperArm", TPose::kLeftArm},
    {"LeftLowerArm", TPose::kLeftArm},     {"LeftHand", TPose::kLeftArm},
    {"RightShoulder", TPose::kRightArm},   {"RightUpperArm", TPose::kRightArm},
    {"RightLowerArm", TPose::kRightArm},   {"RightHand", TPose::kRightArm},
    {"LeftUpperLeg", TPose::kAsStanding},  {"LeftLowerLeg", TPose::kAsStanding},
    {"LeftFoot", TPose::kAsStanding},      {"LeftToes", TPose::kAsStanding},
    {"RightUpperLeg", TPose::kAsStanding}, {"RightLowerLeg", TPose::kAsStanding},
    {"RightFoot", TPose::kAsStanding},     {"RightToes", TPose::kAsStanding},
};

const HumanBone* FindHumanBone(absl::string_view name) {
  for (const HumanBone& b : kHumanBones) {
    if (name == b.name) return &b;
  }
  return nullptr;
}

Eigen::Matrix3d Yaw(double a) { return Eigen::AngleAxisd(a, Eigen::Vector3d::UnitY()).matrix(); }

std::array<float, 4> UnityQuaternion(const Eigen::Matrix3d& m, const Eigen::Matrix3d& r) {
  Eigen::Quaterniond q(m * r * m.transpose());
  q.normalize();
  if (q.w() < 0) q.coeffs() *= -1;  // one of the two equal quaternions, w >= 0
  return {static_cast<float>(q.x()), static_cast<float>(q.y()), static_cast<float>(q.z()),
          static_cast<float>(q.w())};
}

std::array<float, 3> UnityPosition(const Eigen::Matrix3d& m, const Eigen::Vector3d& v,
                                   double scale) {
  const Eigen::Vector3d u = m * v * scale;
  return {static_cast<float>(u.x()), static_cast<float>(u.y()), static_cast<float>(u.z())};
}

OscMessage PosMessage(const char* address, const std::string& name, const std::array<float, 3>& p,
                      const std::array<float, 4>& q) {
  OscMessage m(address);
  m.String(name).Float(p[0]).Float(p[1]).Float(p[2]).Float(q[0]).Float(q[1]).Float(q[2]).Float(
      q[3]);
  return m;
}

}  // namespace

absl::StatusOr<VmcBodyMapping> VmcBodyMapping::Parse(absl::string_view text,
                                                     absl::string_view source) {
  VmcBodyMapping m;
  bool have_reference = false;
  int line_no = 0;
  for (absl::string_view line : absl::StrSplit(text, '\n')) {
    ++line_no;
    auto error = [&](absl::string_view what) {
      return absl::InvalidArgumentError(absl::StrCat(source, ":", line_no, ": ", what));
    };
    if (const size_t hash = line.find('#'); hash != absl::string_view::npos)
      line = line.substr(0, hash);
    std::vector<absl::string_view> w =
        absl::StrSplit(line, absl::ByAnyChar(" \t\r"), absl::SkipEmpty());
    if (w.empty()) continue;
    if (w[0] == "scale") {
      if (w.size() != 2 || !absl::SimpleAtod(w[1], &m.scale) || !(m.scale > 0) ||
          !std::isfinite(m.scale)) {
        return error("want 'scale METRES_PER_UNIT' (a positive number)");
      }
    } else if (w[0] == "bone") {
      if (w.size() != 3) return error("want 'bone HUMANOID_NAME RIG_JOINT'");
      m.bones.emplace_back(std::string(w[1]), std::string(w[2]));
    } else if (w[0] == "reference") {
      if (have_reference) return error("a second 'reference' line");
      have_reference = true;
      for (size_t i = 1; i < w.size(); ++i) {
        double v;
        if (!absl::SimpleAtod(w[i], &v) || !std::isfinite(v)) {
          return error(absl::StrCat("reference value ", i, " '", w[i], "' is not a number"));
        }
        m.reference.push_back(v);
      }
    } else {
      return error(absl::StrCat("unknown keyword '", w[0], "' (scale, bone, reference)"));
    }
  }
  if (m.bones.empty()) {
    return absl::InvalidArgumentError(absl::StrCat(source, ": no 'bone' lines"));
  }
  if (!have_reference) {
    return absl::InvalidArgumentError(absl::StrCat(
        source, ": no 'reference' line (a BVH frame of the rig in a natural standing pose)"));
  }
  return m;
}

absl::StatusOr<VmcBodyMapper> VmcBodyMapper::Create(const BodyRig& rig,
                                                    const VmcBodyMapping& mapping, double fps) {
  const BvhSkeleton& sk = rig.skeleton;
  if (static_cast<int>(mapping.reference.size()) != sk.num_channels) {
    return absl::InvalidArgumentError(
        absl::StrCat("the mapping's reference has ", mapping.reference.size(),
                     " values; the rig has ", sk.num_channels, " channels"));
  }
  VmcBodyMapper out;
  out.kin_.emplace(rig);
  out.scale_ = mapping.scale;
  out.fps_ = fps;
  // The reference as a feature frame, then its pose.
  BvhClip ref;
  ref.skeleton = sk;
  ref.frame_time = 1.0 / fps;
  ref.values.resize(sk.num_channels, 2);
  for (int c = 0; c < sk.num_channels; ++c)
    ref.values(c, 0) = ref.values(c, 1) = mapping.reference[c];
  absl::StatusOr<Eigen::MatrixXd> f = BodyFeatures(ref, rig, "the mapping's reference");
  if (!f.ok()) return f.status();
  const Eigen::VectorXf x = f->col(0).cast<float>();
  out.ref_height_ = x[0];
  std::vector<Eigen::Matrix3d> g;
  std::vector<Eigen::Vector3d> p;
  out.kin_->Pose(x.data(), &g, &p);

  std::vector<int> joint_of(mapping.bones.size());
  std::vector<TPose> tpose(mapping.bones.size());
  for (size_t b = 0; b < mapping.bones.size(); ++b) {
    const auto& [unity, joint] = mapping.bones[b];
    const HumanBone* hb = FindHumanBone(unity);
    if (hb == nullptr) {
      return absl::InvalidArgumentError(
          absl::StrCat("'", unity, "' is not a Unity HumanBodyBones name this bridge maps"));
    }
    for (size_t e = 0; e < b; ++e) {
      if (mapping.bones[e].first == unity)
        return absl::InvalidArgumentError(absl::StrCat("bone '", unity, "' mapped twice"));
    }
    const int j = sk.FindJoint(joint);
    if (j < 0)
      return absl::InvalidArgumentError(absl::StrCat("the rig has no joint '", joint, "'"));
    int up = j;
    while (up >= 0 && up != rig.motion_root) up = sk.joints[up].parent;
    if (up < 0) {
      return absl::InvalidArgumentError(absl::StrCat("joint '", joint,
                                                     "' is not below the motion root '",
                                                     sk.joints[rig.motion_root].name, "'"));
    }
    joint_of[b] = j;
    tpose[b] = hb->tpose;
  }
  auto find = [&](const char* unity) -> int {
    for (size_t b = 0; b < mapping.bones.size(); ++b)
      if (mapping.bones[b].first == unity) return joint_of[b];
    return -1;
  };
  if (find("Hips") < 0) return absl::InvalidArgumentError("the mapping has no 'Hips' bone");
  // The character's left, from its legs (or arms) in the reference.
  Eigen::Vector3d left = Eigen::Vector3d::Zero();
  for (auto [l, r] :
       {std::pair{"LeftUpperLeg", "RightUpperLeg"}, std::pair{"LeftUpperArm", "RightUpperArm"}}) {
    if (find(l) >= 0 && find(r) >= 0) {
      left = p[find(l)] - p[find(r)];
      left.y() = 0;
      if (left.norm() > 1e-6) break;
    }
  }
  if (left.norm() < 1e-6) {
    return absl::InvalidArgumentError(
        "cannot tell the character's left: map LeftUpperLeg and RightUpperLeg (or the arms) to "
        "joints apart in the reference");
  }
  left.normalize();
  const Eigen::Vector3d up_axis = Eigen::Vector3d::UnitY();
  const Eigen::Vector3d forward = left.cross(up_axis);
  out.m_.row(0) = -left;  // Unity +X: the character's right
  out.m_.row(1) = up_axis;
  out.m_.row(2) = forward;

  const size_t n = mapping.bones.size();
  std::vector<Eigen::Matrix3d> swing(n, Eigen::Matrix3d::Identity());
  out.bones_.resize(n);
  for (size_t b = 0; b < n; ++b) {
    Mapped& mb = out.bones_[b];
    mb.unity = mapping.bones[b].first;
    mb.joint = joint_of[b];
    // The parent: the nearest mapped ancestor.
    for (int a = sk.joints[mb.joint].parent; a >= 0 && mb.parent < 0; a = sk.joints[a].parent) {
      for (size_t e = 0; e < n; ++e)
        if (joint_of[e] == a) mb.parent = static_cast<int>(e);
    }
  }
  for (size_t b = 0; b < n; ++b) {
    Mapped& mb = out.bones_[b];
    if (tpose[b] != TPose::kAsStanding) {
      // Direction in the reference: to the first mapped child, else from the parent.
      Eigen::Vector3d d = Eigen::Vector3d::Zero();
      for (size_t e = 0; e < n; ++e) {
        if (out.bones_[e].parent == static_cast<int>(b)) {
          d = p[joint_of[e]] - p[mb.joint];
          break;
        }
      }
      if (d.norm() < 1e-9 && mb.parent >= 0) d = p[mb.joint] - p[joint_of[mb.parent]];
      const Eigen::Vector3d t_dir = tpose[b] == TPose::kLeftArm ? left : -left;
      if (d.norm() > 1e-9) {
        swing[b] = Eigen::Quaterniond::FromTwoVectors(t_dir, d.normalized()).toRotationMatrix();
      }
    }
    mb.ref_inv_swing = g[mb.joint].transpose() * swing[b];
  }
  for (size_t b = 0; b < n; ++b) {
    Mapped& mb = out.bones_[b];
    mb.t_offset = mb.parent < 0 ? Eigen::Vector3d::Zero()
                                : Eigen::Vector3d(swing[mb.parent].transpose() *
                                                  (p[mb.joint] - p[joint_of[mb.parent]]));
  }
  return out;
}

std::vector<VmcBodyMapper::Bone> VmcBodyMapper::Bones(const float* x) const {
  std::vector<Eigen::Matrix3d> g;
  std::vector<Eigen::Vector3d> p;
  kin_->Pose(x, &g, &p);
  std::vector<Eigen::Matrix3d> w(bones_.size());
  std::vector<Bone> out;
  out.reserve(bones_.size());
  for (size_t b = 0; b < bones_.size(); ++b) {
    const Mapped& mb = bones_[b];
    w[b] = g[mb.joint] * mb.ref_inv_swing;
  }
  for (size_t b = 0; b < bones_.size(); ++b) {
    const Mapped& mb = bones_[b];
    const Eigen::Matrix3d local =
        mb.parent < 0 ? w[b] : Eigen::Matrix3d(w[mb.parent].transpose() * w[b]);
    Bone bone;
    bone.name = mb.unity;
    bone.rotation = UnityQuaternion(m_, local);
    bone.position = mb.parent < 0 ? UnityPosition(m_, Eigen::Vector3d(0, x[0], 0), scale_)
                                  : UnityPosition(m_, mb.t_offset, scale_);
    out.push_back(std::move(bone));
  }
  return out;
}

std::array<float, 3> VmcBodyMapper::bone_rest(int b) const {
  const Mapped& mb = bones_[b];
  return mb.parent < 0 ? UnityPosition(m_, Eigen::Vector3d(0, ref_height_, 0), scale_)
                       : UnityPosition(m_, mb.t_offset, scale_);
}

VmcBodyMapper::Pose VmcBodyMapper::Step(const float* x) {
  if (!first_) {
    planar_ += Yaw(heading_) * Eigen::Vector3d(x[1], 0, x[2]) / fps_;
    heading_ += x[3] / fps_;
  }
  first_ = false;
  Pose pose;
  pose.root_position = UnityPosition(m_, planar_, scale_);
  pose.root_rotation = UnityQuaternion(m_, Yaw(heading_));
  pose.bones = Bones(x);
  return pose;
}

std::vector<OscMessage> VmcBodyMapper::Frame(const float* x, double seconds) {
  const Pose pose = Step(x);
  std::vector<OscMessage> out;
  out.reserve(bones_.size() + 3);
  out.push_back(PosMessage("/VMC/Ext/Root/Pos", "root", pose.root_position, pose.root_rotation));
  for (const Bone& b : pose.bones)
    out.push_back(PosMessage("/VMC/Ext/Bone/Pos", b.name, b.position, b.rotation));
  out.emplace_back("/VMC/Ext/OK");
  out.back().Int(1);
  out.emplace_back("/VMC/Ext/T");
  out.back().Float(static_cast<float>(seconds));
  return out;
}

}  // namespace undriven
