#include "engine/data/head_pose.h"

#include <algorithm>
#include <cmath>

#include "Eigen/Geometry"
#include "absl/strings/str_cat.h"
#include "engine/data/body_features.h"
#include "engine/data/dataset.h"
#include "engine/data/mirror.h"
#include "engine/util/random.h"

namespace undriven {
namespace {

int FindName(const std::vector<std::string>& names, const std::string& name) {
  auto it = std::find(names.begin(), names.end(), name);
  return it == names.end() ? -1 : static_cast<int>(it - names.begin());
}

Eigen::Matrix3d From6d(const float* x) {
  double r6[6];
  for (int i = 0; i < 6; ++i) r6[i] = x[i];
  return RotationFrom6d(r6);
}

}  // namespace

// The chest's anatomical axes in its own frame, as columns (left, up,
// forward): up along the neck's offset, left from the right shoulder to the
// left one (the chest's children named as a left/right pair), forward = left x
// up. Rigs bake joint orients into their frames (the Bandai chest has X up the
// spine, Z to the left, Y forward), so Euler angles taken in the chest's raw
// axes would turn a nod into a roll. Without a rig in the spec, or without a
// neck offset or a pair under the chest, the raw axes are taken as they are
// (X left, Y up, Z forward).
Eigen::Matrix3d ChestAxes(const FeatureSpec& spec) {
  const Eigen::Matrix3d raw = Eigen::Matrix3d::Identity();
  if (spec.bvh_hierarchy.empty()) return raw;
  absl::StatusOr<BodyRig> rig = BodyRigFromSpec(spec);
  if (!rig.ok()) return raw;
  const BvhSkeleton& sk = rig->skeleton;
  const int neck = sk.FindJoint("Neck");
  if (neck < 0 || sk.joints[neck].parent < 0) return raw;
  const int chest = sk.joints[neck].parent;
  Eigen::Vector3d up = sk.joints[neck].offset;
  if (up.norm() < 1e-9) return raw;
  up.normalize();
  for (size_t j = 0; j < sk.joints.size(); ++j) {
    if (sk.joints[j].parent != chest || SideOfName(sk.joints[j].name) != Side::kLeft) continue;
    const int right = sk.FindJoint(MirroredName(sk.joints[j].name));
    if (right < 0) continue;
    Eigen::Vector3d left = sk.joints[j].offset - sk.joints[right].offset;
    left -= left.dot(up) * up;
    if (left.norm() < 1e-9) continue;
    left.normalize();
    Eigen::Matrix3d axes;
    axes << left, up, left.cross(up);
    return axes;
  }
  return raw;
}

absl::StatusOr<Eigen::MatrixXf> HeadAnglesFromBody(const FeatureSpec& spec,
                                                   const MotionClip& body) {
  return HeadAnglesFromBody(spec, body, ChestAxes(spec));
}

absl::StatusOr<Eigen::MatrixXf> HeadAnglesFromBody(const FeatureSpec& spec, const MotionClip& body,
                                                   const Eigen::Matrix3d& axes) {
  const int neck = FindName(spec.names, "Neck_r6_0"), head = FindName(spec.names, "Head_r6_0");
  if (neck < 0 || head < 0)
    return absl::NotFoundError("the body rig has no Neck and Head rotations for head motion");
  const int T = body.num_frames();
  Eigen::MatrixXf out(3, T);
  for (int t = 0; t < T; ++t) {
    const float* x = body.frames.col(t).data();
    const Eigen::Matrix3d r = axes.transpose() * From6d(x + neck) * From6d(x + head) * axes;
    out(0, t) = static_cast<float>(std::atan2(r(0, 2), r(2, 2)));
    out(1, t) = static_cast<float>(std::asin(std::clamp(-r(1, 2), -1.0, 1.0)));
    out(2, t) = static_cast<float>(std::atan2(r(1, 0), r(1, 1)));
  }
  return out;
}

absl::StatusOr<std::vector<MotionClip>> PairHeadWithFace(const FeatureSpec& face_spec,
                                                         const std::vector<MotionClip>& face,
                                                         const std::vector<MotionClip>& heads,
                                                         const Eigen::Vector3f& mean,
                                                         uint64_t seed) {
  int ch[3];
  for (int i = 0; i < 3; ++i) {
    ch[i] = FindName(face_spec.names, kHeadChannels[i]);
    if (ch[i] < 0)
      return absl::NotFoundError(
          absl::StrCat("the face data has no ", kHeadChannels[i], " channel"));
  }
  if (face.empty()) return absl::InvalidArgumentError("no face clips to give head motion to");
  Rng rng(seed);
  // Face clips are drawn by length (a uniformly random frame's clip), so the
  // paired data keeps the face takes' own mix of expressions.
  std::vector<uint64_t> ends;
  uint64_t total = 0;
  for (const MotionClip& f : face) ends.push_back(total += static_cast<uint64_t>(f.num_frames()));
  if (total == 0) return absl::InvalidArgumentError("the face clips have no frames");
  std::vector<MotionClip> out;
  out.reserve(heads.size());
  for (const MotionClip& h : heads) {
    if (h.frames.rows() != 3) return absl::InvalidArgumentError("a head track is not 3 x T");
    const uint64_t at = rng.Below(total);
    const MotionClip& f = face[std::upper_bound(ends.begin(), ends.end(), at) - ends.begin()];
    const int T = std::min(h.num_frames(), f.num_frames());
    if (T < 2) continue;
    const int start = static_cast<int>(rng.Below(static_cast<uint64_t>(f.num_frames() - T + 1)));
    MotionClip c;
    c.source = absl::StrCat(f.source, kPairedTakeSeparator, h.source);
    c.frames = f.frames.middleCols(start, T);
    c.action = f.action;  // the face take's labels: its head is only borrowed
    c.style = f.style;
    for (int i = 0; i < 3; ++i) c.frames.row(ch[i]) = h.frames.row(i).head(T).array() - mean[i];
    out.push_back(std::move(c));
  }
  return out;
}

absl::StatusOr<FeatureSpec> KeepHeadChannels(const FeatureSpec& spec,
                                             std::vector<MotionClip>* clips) {
  int ch[3];
  for (int i = 0; i < 3; ++i) {
    ch[i] = FindName(spec.names, kHeadChannels[i]);
    if (ch[i] < 0)
      return absl::NotFoundError(absl::StrCat("the data has no ", kHeadChannels[i], " channel"));
  }
  for (const MotionClip& c : *clips) {  // all checked before any is changed
    if (c.frames.rows() != spec.dim()) {
      return absl::InvalidArgumentError(absl::StrCat("clip ", c.source, " has ", c.frames.rows(),
                                                     " rows, the spec ", spec.dim()));
    }
  }
  for (MotionClip& c : *clips) {
    Eigen::MatrixXf h(3, c.frames.cols());
    for (int i = 0; i < 3; ++i) h.row(i) = c.frames.row(ch[i]);
    c.frames = std::move(h);
  }
  FeatureSpec head = spec;
  head.names.assign(std::begin(kHeadChannels), std::end(kHeadChannels));
  return head;
}

}  // namespace undriven
