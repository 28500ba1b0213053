#include "engine/data/body_features.h"

#include <cmath>

#include "Eigen/Geometry"
#include "absl/strings/str_cat.h"

namespace undriven {
namespace {

constexpr double kFrameTimeForRigText = 1.0 / 30;

bool HasPosition(const BvhJoint& j) {
  for (BvhChannel c : j.channels) {
    if (c == BvhChannel::kXposition || c == BvhChannel::kYposition || c == BvhChannel::kZposition) {
      return true;
    }
  }
  return false;
}

// World rotation and position of the parent of `joint` (identity for a root).
void ParentWorld(const BvhSkeleton& sk, int joint, const double* row, Eigen::Matrix3d* r,
                 Eigen::Vector3d* p) {
  std::vector<int> chain;
  for (int j = sk.joints[joint].parent; j >= 0; j = sk.joints[j].parent) chain.push_back(j);
  *r = Eigen::Matrix3d::Identity();
  *p = Eigen::Vector3d::Zero();
  for (auto it = chain.rbegin(); it != chain.rend(); ++it) {
    const BvhJoint& j = sk.joints[*it];
    *p += *r * JointLocalTranslation(j, row);
    *r = *r * JointLocalRotation(j, row);
  }
}

// Heading: angle of the twist of `r` about world Y.
double Heading(const Eigen::Matrix3d& r) {
  Eigen::Quaterniond q(r);
  if (std::abs(q.w()) < 1e-12 && std::abs(q.y()) < 1e-12) return 0.0;
  return 2.0 * std::atan2(q.y(), q.w());
}

double WrapAngle(double a) { return std::remainder(a, 2.0 * M_PI); }

Eigen::Matrix3d Yaw(double a) {
  return Eigen::AngleAxisd(a, Eigen::Vector3d::UnitY()).toRotationMatrix();
}

bool SameHierarchy(const BvhSkeleton& a, const BvhSkeleton& b) {
  if (a.joints.size() != b.joints.size() || a.num_channels != b.num_channels) return false;
  for (size_t i = 0; i < a.joints.size(); ++i) {
    if (a.joints[i].name != b.joints[i].name || a.joints[i].parent != b.joints[i].parent ||
        a.joints[i].channels != b.joints[i].channels) {
      return false;
    }
  }
  return true;
}

}  // namespace

void RotationTo6d(const Eigen::Matrix3d& r, double* out6) {
  for (int i = 0; i < 3; ++i) {
    out6[i] = r(i, 0);
    out6[3 + i] = r(i, 1);
  }
}

Eigen::Matrix3d RotationFrom6d(const double* in6) {
  Eigen::Vector3d a(in6[0], in6[1], in6[2]);
  Eigen::Vector3d b(in6[3], in6[4], in6[5]);
  if (a.norm() < 1e-12) a = Eigen::Vector3d::UnitX();
  a.normalize();
  b -= a.dot(b) * a;
  if (b.norm() < 1e-12) b = a.unitOrthogonal();
  b.normalize();
  Eigen::Matrix3d r;
  r.col(0) = a;
  r.col(1) = b;
  r.col(2) = a.cross(b);
  return r;
}

std::vector<std::string> BodyRig::FeatureNames() const {
  std::vector<std::string> names = {"root_height", "root_vel_x", "root_vel_z", "root_yaw_rate"};
  for (int j : rotation_joints) {
    for (int k = 0; k < 6; ++k) names.push_back(absl::StrCat(skeleton.joints[j].name, "_r6_", k));
  }
  return names;
}

int ChooseMotionRoot(const BvhClip& clip) {
  const BvhSkeleton& sk = clip.skeleton;
  for (size_t j = 0; j < sk.joints.size(); ++j) {
    const BvhJoint& joint = sk.joints[j];
    if (!HasPosition(joint) || clip.num_frames() == 0) continue;
    for (size_t i = 0; i < joint.channels.size(); ++i) {
      if (joint.channels[i] == BvhChannel::kXposition ||
          joint.channels[i] == BvhChannel::kYposition ||
          joint.channels[i] == BvhChannel::kZposition) {
        auto row = clip.values.row(joint.first_channel + i);
        if (row.maxCoeff() - row.minCoeff() > 1e-3) return static_cast<int>(j);
      }
    }
  }
  return 0;
}

absl::StatusOr<BodyRig> MakeBodyRig(const BvhClip& sample, const std::string& motion_root) {
  BodyRig rig;
  rig.skeleton = sample.skeleton;
  if (motion_root.empty()) {
    rig.motion_root = ChooseMotionRoot(sample);
  } else {
    rig.motion_root = rig.skeleton.FindJoint(motion_root);
    if (rig.motion_root < 0) {
      return absl::InvalidArgumentError(
          absl::StrCat("motion root joint '", motion_root, "' is not in the rig"));
    }
  }
  for (size_t j = 0; j < rig.skeleton.joints.size(); ++j) {
    if (JointHasRotation(rig.skeleton.joints[j]))
      rig.rotation_joints.push_back(static_cast<int>(j));
  }
  return rig;
}

FeatureSpec BodySpecFromRig(const BodyRig& rig, double fps) {
  FeatureSpec spec;
  spec.kind = MotionKind::kBody;
  spec.fps = fps;
  spec.names = rig.FeatureNames();
  spec.bvh_hierarchy = WriteBvhHierarchy(rig.skeleton);
  spec.motion_root = rig.skeleton.joints[rig.motion_root].name;
  return spec;
}

absl::StatusOr<BodyRig> BodyRigFromSpec(const FeatureSpec& spec) {
  if (spec.kind != MotionKind::kBody)
    return absl::InvalidArgumentError("feature spec is not for bodies");
  std::string text = absl::StrCat(spec.bvh_hierarchy,
                                  "MOTION\nFrames: 0\nFrame Time: ", kFrameTimeForRigText, "\n");
  absl::StatusOr<BvhClip> clip = ParseBvh(text, "<rig in feature spec>");
  if (!clip.ok()) return clip.status();
  absl::StatusOr<BodyRig> rig = MakeBodyRig(*clip, spec.motion_root);
  if (!rig.ok()) return rig.status();
  if (rig->FeatureNames() != spec.names) {
    return absl::InvalidArgumentError("feature names do not match the rig in the feature spec");
  }
  return rig;
}

absl::StatusOr<Eigen::MatrixXd> BodyFeatures(const BvhClip& clip, const BodyRig& rig,
                                             const std::string& source) {
  if (!SameHierarchy(clip.skeleton, rig.skeleton)) {
    return absl::InvalidArgumentError(absl::StrCat(
        source, ": joint hierarchy differs from the rig (names, parents or channels)"));
  }
  const int T = clip.num_frames();
  const double fps = 1.0 / clip.frame_time;
  const BvhSkeleton& sk = rig.skeleton;
  const BvhJoint& root = sk.joints[rig.motion_root];
  Eigen::MatrixXd f(rig.dim(), T);
  std::vector<Eigen::Vector3d> pos(T);
  std::vector<double> heading(T);
  for (int t = 0; t < T; ++t) {
    const double* row = clip.values.col(t).data();
    Eigen::Matrix3d pr;
    Eigen::Vector3d pp;
    ParentWorld(sk, rig.motion_root, row, &pr, &pp);
    Eigen::Matrix3d rw = pr * JointLocalRotation(root, row);
    pos[t] = pp + pr * JointLocalTranslation(root, row);
    heading[t] = Heading(rw);
    f(0, t) = pos[t].y();
    int k = 4;
    for (int j : rig.rotation_joints) {
      Eigen::Matrix3d r =
          j == rig.motion_root ? Yaw(-heading[t]) * rw : JointLocalRotation(sk.joints[j], row);
      RotationTo6d(r, &f(k, t));
      k += 6;
    }
  }
  for (int t = 1; t < T; ++t) {
    Eigen::Vector3d d = Yaw(-heading[t - 1]) * (pos[t] - pos[t - 1]) * fps;
    f(1, t) = d.x();
    f(2, t) = d.z();
    f(3, t) = WrapAngle(heading[t] - heading[t - 1]) * fps;
  }
  if (T >= 2) {
    f.block(1, 0, 3, 1) = f.block(1, 1, 3, 1);
  } else if (T == 1) {
    f.block(1, 0, 3, 1).setZero();
  }
  return f;
}

BvhClip BodyFramesToBvh(const BodyRig& rig, const Eigen::MatrixXd& frames, double fps) {
  BvhClip clip;
  clip.skeleton = rig.skeleton;
  clip.frame_time = 1.0 / fps;
  const BvhSkeleton& sk = rig.skeleton;
  const int T = static_cast<int>(frames.cols());
  clip.values.setZero(sk.num_channels, T);
  double heading = 0;
  Eigen::Vector3d planar = Eigen::Vector3d::Zero();
  for (int t = 0; t < T; ++t) {
    double* row = clip.values.col(t).data();
    const double* x = frames.col(t).data();
    if (t > 0) {
      planar += Yaw(heading) * Eigen::Vector3d(x[1], 0, x[2]) / fps;
      heading += x[3] / fps;
    }
    // Rest translations everywhere, then rotations of every joint but the root.
    for (const BvhJoint& j : sk.joints) SetJointLocalTranslation(j, j.offset, row);
    int k = 4;
    Eigen::Matrix3d root_swing = Eigen::Matrix3d::Identity();
    for (int j : rig.rotation_joints) {
      Eigen::Matrix3d r = RotationFrom6d(x + k);
      if (j == rig.motion_root) {
        root_swing = r;
      } else {
        SetJointLocalRotation(sk.joints[j], r, row);
      }
      k += 6;
    }
    Eigen::Matrix3d pr;
    Eigen::Vector3d pp;
    ParentWorld(sk, rig.motion_root, row, &pr, &pp);
    const BvhJoint& root = sk.joints[rig.motion_root];
    Eigen::Matrix3d rw = Yaw(heading) * root_swing;
    Eigen::Vector3d pw(planar.x(), x[0], planar.z());
    SetJointLocalRotation(root, pr.transpose() * rw, row);
    SetJointLocalTranslation(root, pr.transpose() * (pw - pp), row);
  }
  return clip;
}

absl::StatusOr<MotionClip> BodyClipFromBvh(const BvhClip& clip, const BodyRig& rig,
                                           const std::string& source, double fps) {
  absl::StatusOr<Eigen::MatrixXd> f = BodyFeatures(clip, rig, source);
  if (!f.ok()) return f.status();
  std::vector<double> times(clip.num_frames());
  for (int t = 0; t < clip.num_frames(); ++t) times[t] = t * clip.frame_time;
  MotionClip out;
  out.source = source;
  if (clip.num_frames() == 0) {
    return absl::InvalidArgumentError(absl::StrCat(source, ": no frames"));
  }
  out.frames = std::abs(fps * clip.frame_time - 1.0) < 1e-6
                   ? f->cast<float>()
                   : ResampleFrames(*f, times, fps).cast<float>();
  return out;
}

}  // namespace undriven
