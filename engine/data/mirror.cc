#include "engine/data/mirror.h"

#include <algorithm>
#include <limits>
#include <utility>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"

namespace undriven {
namespace {

// The world's mirror: X = 0 is the plane of reflection, Y stays up.
Eigen::Matrix3d WorldReflection() { return Eigen::Vector3d(-1, 1, 1).asDiagonal(); }

// The four axis reflections (diagonal, entries +-1, determinant -1).
std::vector<Eigen::Matrix3d> AxisReflections() {
  std::vector<Eigen::Matrix3d> out;
  for (int bits = 0; bits < 8; ++bits) {
    Eigen::Vector3d d((bits & 1) ? -1 : 1, (bits & 2) ? -1 : 1, (bits & 4) ? -1 : 1);
    if (d.prod() < 0) out.push_back(d.asDiagonal());
  }
  return out;
}

// `c` maps `from` onto `to` within 5 % of the bone's length.
bool Maps(const Eigen::Matrix3d& c, const Eigen::Vector3d& from, const Eigen::Vector3d& to) {
  return (c * from - to).norm() <= 0.05 * to.norm() + 1e-6;
}

absl::Status FaceMirror(const FeatureSpec& spec, std::vector<int>* source,
                        std::vector<float>* sign) {
  const int d = spec.dim();
  source->resize(d);
  sign->resize(d);
  for (int i = 0; i < d; ++i) {
    const std::string& name = spec.names[i];
    const std::string other = MirroredName(name);
    int k = i;
    if (other != name) {
      k = -1;
      for (int j = 0; j < d; ++j) {
        if (spec.names[j] == other) k = j;
      }
      if (k < 0) {
        return absl::InvalidArgumentError(absl::StrCat("cannot mirror the face: channel ", name,
                                                       " has no partner ", other, " in the data"));
      }
    }
    (*source)[i] = k;
    (*sign)[i] = absl::EndsWith(name, "Yaw") || absl::EndsWith(name, "Roll") ? -1.0f : 1.0f;
  }
  return absl::OkStatus();
}

// The side markers, left spelling first: suffixes, prefixes, then words
// anywhere in the name.
struct Marker {
  const char* left;
  const char* right;
  enum { kSuffix, kPrefix, kWord } where;
};
constexpr Marker kMarkers[] = {
    {"_L", "_R", Marker::kSuffix},    {"_l", "_r", Marker::kSuffix},
    {".L", ".R", Marker::kSuffix},    {".l", ".r", Marker::kSuffix},
    {"L_", "R_", Marker::kPrefix},    {"l_", "r_", Marker::kPrefix},
    {"Left", "Right", Marker::kWord}, {"left", "right", Marker::kWord},
    {"LEFT", "RIGHT", Marker::kWord},
};

// Where `marker` sits in `name` (npos when it does not).
size_t Find(const std::string& name, const std::string& marker, int where) {
  switch (where) {
    case Marker::kSuffix:
      return absl::EndsWith(name, marker) ? name.size() - marker.size() : std::string::npos;
    case Marker::kPrefix:
      return absl::StartsWith(name, marker) ? 0 : std::string::npos;
    default:
      return name.find(marker);
  }
}

// The first marker `name` carries: its position, the spelling found and its partner's.
struct Found {
  size_t at = std::string::npos;
  Side side = Side::kCentre;
  std::string from, to;
};
Found FindMarker(const std::string& name) {
  for (const Marker& m : kMarkers) {
    for (Side side : {Side::kLeft, Side::kRight}) {
      const std::string from = side == Side::kLeft ? m.left : m.right;
      const std::string to = side == Side::kLeft ? m.right : m.left;
      if (size_t at = Find(name, from, m.where); at != std::string::npos)
        return {at, side, from, to};
    }
  }
  return {};
}

}  // namespace

std::string MirroredName(const std::string& name) {
  const Found f = FindMarker(name);
  if (f.side == Side::kCentre) return name;
  std::string out = name;
  out.replace(f.at, f.from.size(), f.to);
  return out;
}

Side SideOfName(const std::string& name) { return FindMarker(name).side; }

absl::StatusOr<MotionMirror> MotionMirror::ForClips(const FeatureSpec& spec,
                                                    const std::vector<MotionClip>& clips) {
  MotionMirror m;
  m.kind_ = spec.kind;
  m.dim_ = spec.dim();
  m.fps_ = spec.fps;
  if (spec.kind == MotionKind::kFace) {
    if (absl::Status s = FaceMirror(spec, &m.source_, &m.sign_); !s.ok()) return s;
    return m;
  }
  absl::StatusOr<BodyRig> rig = BodyRigFromSpec(spec);
  if (!rig.ok()) return rig.status();
  m.rig_ = *std::move(rig);
  const BvhSkeleton& sk = m.rig_.skeleton;
  const int n = static_cast<int>(sk.joints.size());
  m.partner_.resize(n);
  for (int j = 0; j < n; ++j) {
    const BvhJoint& joint = sk.joints[j];
    const std::string other = MirroredName(joint.name);
    const int k = other == joint.name ? j : sk.FindJoint(other);
    if (k < 0) {
      return absl::InvalidArgumentError(
          absl::StrCat("cannot mirror the rig: joint ", joint.name, " has no partner ", other));
    }
    m.partner_[j] = k;
  }
  for (int j = 0; j < n; ++j) {
    const BvhJoint& a = sk.joints[j];
    const BvhJoint& b = sk.joints[m.partner_[j]];
    const int want_parent = a.parent < 0 ? -1 : m.partner_[a.parent];
    if (b.parent != want_parent || a.channels != b.channels || a.has_end_site != b.has_end_site) {
      return absl::InvalidArgumentError(
          absl::StrCat("cannot mirror the rig: joints ", a.name, " and ", b.name,
                       " differ in their parent, channels or end site"));
    }
  }
  // Mean local rotation of every joint over the clips, as the exporter
  // writes them (the features carry nothing else).
  std::vector<Eigen::Matrix3d> mean(n, Eigen::Matrix3d::Zero());
  double frames = 0;
  for (const MotionClip& c : clips) {
    const BvhClip b = BodyFramesToBvh(m.rig_, c.frames.cast<double>(), spec.fps);
    for (int t = 0; t < b.num_frames(); ++t) {
      for (int j = 0; j < n; ++j)
        mean[j] += JointLocalRotation(sk.joints[j], b.values.col(t).data());
    }
    frames += b.num_frames();
  }
  for (Eigen::Matrix3d& r : mean) r /= std::max(1.0, frames);

  const std::vector<Eigen::Matrix3d> candidates = AxisReflections();
  const Eigen::Matrix3d world = WorldReflection();
  m.reflection_.assign(n, Eigen::Matrix3d::Identity());
  for (int j = 0; j < n; ++j) {  // parents precede children
    const int k = m.partner_[j];
    if (k < j) continue;  // chosen with its partner
    const BvhJoint& joint = sk.joints[j];
    const Eigen::Matrix3d& cp = joint.parent < 0 ? world : m.reflection_[joint.parent];
    const bool rotates = JointHasRotation(joint);
    double best_cost = std::numeric_limits<double>::infinity();
    std::string misfit;
    for (const Eigen::Matrix3d& c : candidates) {
      // A joint without rotation channels keeps the identity: C_j = C_parent.
      if (!rotates && !c.isApprox(cp)) continue;
      bool fits = true;
      for (int ch = 0; ch < n && fits; ++ch) {
        if (sk.joints[ch].parent != j || ch == m.rig_.motion_root) continue;
        const BvhJoint& child = sk.joints[ch];
        const BvhJoint& image = sk.joints[m.partner_[ch]];
        if (!Maps(c, image.offset, child.offset)) {
          fits = false;
          misfit = absl::StrCat(child.name, " / ", image.name);
        }
      }
      if (fits && joint.has_end_site && !Maps(c, sk.joints[k].end_site, joint.end_site)) {
        fits = false;
        misfit = absl::StrCat("the end sites of ", joint.name, " / ", sk.joints[k].name);
      }
      if (!fits) continue;
      double cost = (cp.transpose() * mean[j] * c - mean[k]).norm();
      if (k != j) cost += (cp.transpose() * mean[k] * c - mean[j]).norm();
      if (cost < best_cost) {
        best_cost = cost;
        m.reflection_[j] = c;
        m.reflection_[k] = c;
      }
    }
    if (best_cost == std::numeric_limits<double>::infinity()) {
      return absl::InvalidArgumentError(absl::StrCat(
          "cannot mirror the rig at joint ", joint.name, ": no reflection maps the offsets of ",
          misfit.empty() ? "its children" : misfit, " onto each other (not left/right symmetric)"));
    }
  }
  return m;
}

BvhClip MotionMirror::ApplyToBvh(const BvhClip& clip) const {
  const BvhSkeleton& sk = rig_.skeleton;
  const Eigen::Matrix3d world = WorldReflection();
  BvhClip out = clip;
  for (int t = 0; t < clip.num_frames(); ++t) {
    const double* in = clip.values.col(t).data();
    double* row = out.values.col(t).data();
    for (size_t j = 0; j < sk.joints.size(); ++j) {
      const BvhJoint& joint = sk.joints[j];
      const BvhJoint& image = sk.joints[partner_[j]];
      const Eigen::Matrix3d& cp = joint.parent < 0 ? world : reflection_[joint.parent];
      SetJointLocalTranslation(image, cp.transpose() * JointLocalTranslation(joint, in), row);
      if (JointHasRotation(joint)) {
        SetJointLocalRotation(image,
                              cp.transpose() * JointLocalRotation(joint, in) * reflection_[j], row);
      }
    }
  }
  return out;
}

Eigen::MatrixXf MotionMirror::Apply(const Eigen::MatrixXf& frames) const {
  if (kind_ == MotionKind::kFace) {
    Eigen::MatrixXf out(frames.rows(), frames.cols());
    for (int i = 0; i < dim_; ++i) out.row(i) = sign_[i] * frames.row(source_[i]);
    return out;
  }
  const BvhClip image = ApplyToBvh(BodyFramesToBvh(rig_, frames.cast<double>(), fps_));
  absl::StatusOr<Eigen::MatrixXd> f = BodyFeatures(image, rig_, "<mirror image>");
  // The image has the rig's own skeleton, so BodyFeatures cannot refuse it.
  return f.ok() ? f->cast<float>() : Eigen::MatrixXf();
}

}  // namespace undriven
