#include "engine/model/output_stage.h"

#include <algorithm>
#include <cmath>

#include "Eigen/Geometry"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "engine/metrics/blinks.h"
#include "engine/metrics/foot_contact.h"

namespace undriven {
namespace {

constexpr int kMaxBlinkShapes = 512;
constexpr int kBlinkLead = 2;  // frames kept before a blink crosses the threshold
constexpr int kBlinkTail = 3;  // and after it falls back
constexpr double kOpenEyeQuantile = 0.75;
constexpr double kRootSmoothing = 0.35;
// A token whose decoded root moves slower than this (rig units / s) stands:
// with RootMotion::kTokensWhenStill its velocity, not the feet's, moves the
// root (the takes' standing actions: 1-2 cm/s net; their walks: 70-100).
constexpr double kStillSpeed = 15.0;
// The most a pinned foot is held back from where the pose puts it (rig units,
// cm), by bending hip and knee. 20 cm, a short step: AR tokens shuffle the
// legs while both feet are down, and a 10 cm pin let 1.8x the real data's
// planted-toe speed through (20 cm: 1.37x; RESULTS §6.1).
constexpr double kMaxPin = 20.0;
// Beyond kMaxPin the foot steps to where the pose puts it: lifted on an arc
// (kStepHeight at its peak) over kStepSeconds, eased in and out, then pinned
// again where it lands. A shuffle the pose slides along the floor becomes
// short steps, as a person moves their feet; dragging the pin instead slid
// the foot at the pose's pace (AR tokens on a held-out fold: 1.87x the
// planted-toe speed of the test takes, RESULTS §6.1). One foot steps at a
// time; the other, planted, carries the root.
constexpr double kStepHeight = 8.0;
constexpr double kStepSeconds = 0.25;

int FindName(const std::vector<std::string>& names, const std::string& name) {
  auto it = std::find(names.begin(), names.end(), name);
  return it == names.end() ? -1 : static_cast<int>(it - names.begin());
}

double Quantile(std::vector<float> v, double q) {
  if (v.empty()) return 1.0;
  const size_t k = static_cast<size_t>(q * static_cast<double>(v.size() - 1));
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  return v[k];
}

void FitBlinks(const std::vector<MotionClip>& train, OutputStats* s) {
  std::vector<float> open_left, open_right;
  std::vector<Eigen::Matrix2Xf> shapes;
  int64_t total_frames = 0;
  for (const MotionClip& c : train) {
    const int T = c.num_frames();
    total_frames += T;
    const int d = static_cast<int>(c.frames.rows());
    std::vector<BlinkEvent> ev = FindBlinks(c.frames.data() + s->blink_left, T, d);
    std::vector<bool> in_blink(T, false);
    for (size_t i = 0; i < ev.size(); ++i) {
      const int a = std::max(0, ev[i].start - kBlinkLead), b = std::min(T, ev[i].end + kBlinkTail);
      for (int t = std::max(0, ev[i].start - 3); t < std::min(T, ev[i].end + 3); ++t)
        in_blink[t] = true;
      Eigen::Matrix2Xf shape(2, b - a);
      shape.row(0) = c.frames.row(s->blink_left).segment(a, b - a);
      shape.row(1) = c.frames.row(s->blink_right).segment(a, b - a);
      shapes.push_back(std::move(shape));
      if (i > 0) s->blink_intervals.push_back(static_cast<float>(ev[i].start - ev[i - 1].start));
    }
    for (int t = 0; t < T; ++t) {
      if (in_blink[t]) continue;
      open_left.push_back(c.frames(s->blink_left, t));
      open_right.push_back(c.frames(s->blink_right, t));
    }
  }
  // Evenly spaced when there are more than kept: every take stays represented.
  const size_t n = shapes.size();
  const size_t keep = std::min<size_t>(n, kMaxBlinkShapes);
  for (size_t i = 0; i < keep; ++i) s->blink_shapes.push_back(shapes[i * n / keep]);
  // Intervals inside takes miss the gaps before a take's first blink and
  // after its last: rescaled so their mean is the data's frames per blink.
  if (!s->blink_intervals.empty() && !shapes.empty()) {
    double sum = 0;
    for (float v : s->blink_intervals) sum += v;
    const double mean = sum / static_cast<double>(s->blink_intervals.size());
    const double per_blink = static_cast<double>(total_frames) / static_cast<double>(shapes.size());
    for (float& v : s->blink_intervals) v = static_cast<float>(v * per_blink / mean);
  }
  s->eyelid_cap_left = static_cast<float>(Quantile(open_left, kOpenEyeQuantile));
  s->eyelid_cap_right = static_cast<float>(Quantile(open_right, kOpenEyeQuantile));
  if (s->blink_intervals.empty() || s->blink_shapes.empty()) {
    s->blink_intervals.clear();
    s->blink_shapes.clear();
  }
}

}  // namespace

absl::StatusOr<OutputStats> FitOutputStats(const FeatureSpec& spec,
                                           const std::vector<MotionClip>& train,
                                           double hold_below) {
  const int d = spec.dim();
  if (train.empty()) return absl::InvalidArgumentError("no training clips to fit output stats");
  if (!(hold_below >= 0)) return absl::InvalidArgumentError("hold_below must be >= 0");
  OutputStats s;
  s.lo = Eigen::VectorXf::Constant(d, std::numeric_limits<float>::infinity());
  s.hi = Eigen::VectorXf::Constant(d, -std::numeric_limits<float>::infinity());
  for (const MotionClip& c : train) {
    if (c.frames.rows() != d)
      return absl::InvalidArgumentError(
          absl::StrCat(c.source, ": ", c.frames.rows(), " channels, the spec has ", d));
    s.lo = s.lo.cwiseMin(c.frames.rowwise().minCoeff());
    s.hi = s.hi.cwiseMax(c.frames.rowwise().maxCoeff());
  }
  if (spec.kind == MotionKind::kBody) {
    absl::StatusOr<BodyRig> rig = BodyRigFromSpec(spec);
    if (!rig.ok()) return rig.status();
    BodyKinematics kin(*std::move(rig));
    s.feet = kin.FootNames();
    std::vector<Eigen::MatrixXf> frames;
    for (const MotionClip& c : train) frames.push_back(c.frames);
    for (double f : FootFloorHeights(kin, frames)) s.foot_floor.push_back(static_cast<float>(f));
  } else {
    // Blendshape weights live in [0, 1] whatever resampling did to the data
    // (linear interpolation leaves values like -7e-9); the head and eye
    // angles are the only other face channels.
    for (int i = 0; i < d; ++i) {
      const std::string& n = spec.names[i];
      if (n.rfind("Head", 0) == 0 || n.rfind("LeftEye", 0) == 0 || n.rfind("RightEye", 0) == 0)
        continue;
      s.lo[i] = std::clamp(s.lo[i], 0.0f, 1.0f);
      s.hi[i] = std::clamp(s.hi[i], 0.0f, 1.0f);
    }
    s.blink_left = FindName(spec.names, "EyeBlinkLeft");
    s.blink_right = FindName(spec.names, "EyeBlinkRight");
    if (s.blink_left >= 0 && s.blink_right >= 0) {
      FitBlinks(train, &s);
    } else {
      s.blink_left = s.blink_right = -1;
    }
  }
  if (hold_below > 0) {
    // The normalisation's own mean and deviation (in doubles: a deviation of
    // 3e-5 on values near 1 is below float's resolution of a sum of squares).
    const NormStats norm = NormStats::Fit(train);
    for (int i = 0; i < d; ++i) {
      if (!norm.constant[i] && norm.std[i] >= hold_below) continue;
      // Inside the range already fitted (a face's clamp to [0, 1] included).
      s.lo[i] = s.hi[i] = std::clamp(norm.mean[i], s.lo[i], s.hi[i]);
    }
  }
  return s;
}

void SaveOutputStats(const OutputStats& s, Checkpoint* ckpt) {
  Eigen::MatrixXf range(2, s.lo.size());
  range.row(0) = s.lo.transpose();
  range.row(1) = s.hi.transpose();
  ckpt->tensors["output.range"] = range;
  if (!s.feet.empty()) {
    ckpt->config["output.feet"] = absl::StrJoin(s.feet, ",");
    ckpt->config["output.contact_height"] = absl::StrCat(s.contact_height);
    ckpt->config["output.release_height"] = absl::StrCat(s.release_height);
    ckpt->tensors["output.foot_floor"] =
        Eigen::Map<const Eigen::MatrixXf>(s.foot_floor.data(), 1, s.foot_floor.size());
  }
  if (s.has_blinks()) {
    ckpt->config["output.blink_channels"] = absl::StrCat(s.blink_left, ",", s.blink_right);
    Eigen::MatrixXf caps(1, 2);
    caps << s.eyelid_cap_left, s.eyelid_cap_right;
    ckpt->tensors["output.eyelid_caps"] = caps;
    ckpt->tensors["output.blink_intervals"] =
        Eigen::Map<const Eigen::MatrixXf>(s.blink_intervals.data(), 1, s.blink_intervals.size());
    int total = 0;
    for (const auto& b : s.blink_shapes) total += static_cast<int>(b.cols());
    Eigen::MatrixXf shapes(2, total), lengths(1, s.blink_shapes.size());
    int at = 0;
    for (size_t i = 0; i < s.blink_shapes.size(); ++i) {
      shapes.middleCols(at, s.blink_shapes[i].cols()) = s.blink_shapes[i];
      lengths(0, static_cast<Eigen::Index>(i)) = static_cast<float>(s.blink_shapes[i].cols());
      at += static_cast<int>(s.blink_shapes[i].cols());
    }
    ckpt->tensors["output.blink_shapes"] = shapes;
    ckpt->tensors["output.blink_lengths"] = lengths;
  }
}

absl::StatusOr<std::optional<OutputStats>> LoadOutputStats(const Checkpoint& ckpt) {
  auto it = ckpt.tensors.find("output.range");
  if (it == ckpt.tensors.end()) return std::optional<OutputStats>();
  const int d = ckpt.spec.dim();
  auto bad = [](absl::string_view what) {
    return absl::InvalidArgumentError(absl::StrCat("output stats: ", what));
  };
  if (it->second.rows() != 2 || it->second.cols() != d) return bad("range is not 2 x dim");
  OutputStats s;
  s.lo = it->second.row(0).transpose();
  s.hi = it->second.row(1).transpose();
  if (!s.lo.allFinite() || !s.hi.allFinite() || (s.lo.array() > s.hi.array()).any())
    return bad("range is not finite and ordered");
  if (auto f = ckpt.config.find("output.feet"); f != ckpt.config.end()) {
    s.feet = absl::StrSplit(f->second, ',');
    absl::StatusOr<double> c = ckpt.GetDouble("output.contact_height");
    absl::StatusOr<double> r = ckpt.GetDouble("output.release_height");
    absl::StatusOr<const Eigen::MatrixXf*> fl = ckpt.GetTensor("output.foot_floor");
    if (!c.ok() || !r.ok() || !fl.ok()) return bad("feet without heights");
    if ((*fl)->size() != static_cast<Eigen::Index>(s.feet.size()))
      return bad("one floor height per foot");
    if (!(*c > 0 && *r > *c)) return bad("contact height must be > 0 and below release height");
    s.contact_height = static_cast<float>(*c);
    s.release_height = static_cast<float>(*r);
    s.foot_floor.assign((*fl)->data(), (*fl)->data() + (*fl)->size());
  }
  if (auto b = ckpt.config.find("output.blink_channels"); b != ckpt.config.end()) {
    std::vector<std::string> ch = absl::StrSplit(b->second, ',');
    if (ch.size() != 2 || !absl::SimpleAtoi(ch[0], &s.blink_left) ||
        !absl::SimpleAtoi(ch[1], &s.blink_right) || s.blink_left < 0 || s.blink_left >= d ||
        s.blink_right < 0 || s.blink_right >= d)
      return bad("blink channels");
    absl::StatusOr<const Eigen::MatrixXf*> caps = ckpt.GetTensor("output.eyelid_caps");
    absl::StatusOr<const Eigen::MatrixXf*> iv = ckpt.GetTensor("output.blink_intervals");
    absl::StatusOr<const Eigen::MatrixXf*> sh = ckpt.GetTensor("output.blink_shapes");
    absl::StatusOr<const Eigen::MatrixXf*> len = ckpt.GetTensor("output.blink_lengths");
    if (!caps.ok() || !iv.ok() || !sh.ok() || !len.ok()) return bad("blinks incomplete");
    if ((*caps)->size() != 2 || (*iv)->size() == 0 || (*sh)->rows() != 2 || (*len)->size() == 0)
      return bad("blink tensors have the wrong shape");
    s.eyelid_cap_left = (**caps)(0);
    s.eyelid_cap_right = (**caps)(1);
    s.blink_intervals.assign((*iv)->data(), (*iv)->data() + (*iv)->size());
    for (float v : s.blink_intervals)
      if (!(v >= 1)) return bad("blink interval below one frame");
    Eigen::Index at = 0;
    for (Eigen::Index i = 0; i < (*len)->size(); ++i) {
      const float l = (**len)(i);
      if (!(l >= 1) || at + static_cast<Eigen::Index>(l) > (*sh)->cols())
        return bad("blink lengths do not add up");
      s.blink_shapes.push_back((*sh)->middleCols(at, static_cast<Eigen::Index>(l)));
      at += static_cast<Eigen::Index>(l);
    }
    if (at != (*sh)->cols()) return bad("blink lengths do not add up");
  }
  return std::optional<OutputStats>(std::move(s));
}

const char* RootMotionName(RootMotion m) {
  switch (m) {
    case RootMotion::kContacts:
      return "contacts";
    case RootMotion::kTokens:
      return "tokens";
    case RootMotion::kTokensWhenStill:
      return "tokens_when_still";
  }
  return "?";
}

absl::StatusOr<RootMotion> ParseRootMotion(const std::string& name) {
  for (RootMotion m : {RootMotion::kContacts, RootMotion::kTokens, RootMotion::kTokensWhenStill})
    if (name == RootMotionName(m)) return m;
  return absl::InvalidArgumentError(
      absl::StrCat("root motion '", name, "' is not one of contacts, tokens, tokens_when_still"));
}

OutputStage::OutputStage(std::shared_ptr<const OutputStats> stats,
                         std::shared_ptr<const BodyKinematics> kin, double fps, uint64_t seed,
                         std::shared_ptr<const Eigen::Matrix2Xf> token_velocity)
    : stats_(std::move(stats)),
      kin_(std::move(kin)),
      token_velocity_(std::move(token_velocity)),
      fps_(fps),
      rng_(seed) {
  if (kin_ && kin_->feet().size() != stats_->foot_floor.size()) kin_ = nullptr;
  if (kin_) {
    feet_now_.resize(kin_->feet().size());
    feet_prev_.resize(kin_->feet().size());
    locked_.assign(kin_->feet().size(), false);
    lock_.resize(kin_->feet().size());
    step_.assign(kin_->feet().size(), -1);
    step_from_.resize(kin_->feet().size());
  }
  // The first blink comes somewhere within a first interval, not at once.
  if (stats_->has_blinks()) until_blink_ = static_cast<int>(rng_.Below(NextInterval())) + 1;
}

int OutputStage::NextInterval() {
  const std::vector<float>& iv = stats_->blink_intervals;
  return std::max(1, static_cast<int>(iv[rng_.Below(iv.size())]));
}

bool OutputStage::Apply(float* frame, int token) {
  const int d = static_cast<int>(stats_->lo.size());
  for (int i = 0; i < d; ++i)
    if (!std::isfinite(frame[i])) return false;
  if (kin_) PlantFeet(frame, token);
  if (stats_->has_blinks()) Blink(frame);
  for (int i = 0; i < d; ++i) frame[i] = std::min(std::max(frame[i], stats_->lo[i]), stats_->hi[i]);
  return true;
}

void OutputStage::FeetFromPose(const float* x) {
  // Into reused buffers: no allocation per frame (this runs on every step).
  kin_->Pose(x, &pose_r_, &pose_p_);
  for (size_t f = 0; f < feet_now_.size(); ++f) feet_now_[f] = pose_p_[kin_->feet()[f]];
}

void OutputStage::PlantFeet(float* x, int token) {
  FeetFromPose(x);
  // Ground the lowest foot: a body stands on the floor (a foot is down in
  // ~96 % of real frames), so a lowest foot a little above it, or below it,
  // moves the root down or up onto it; from release_height up, no change.
  double low = std::numeric_limits<double>::infinity();
  for (size_t f = 0; f < feet_now_.size(); ++f)
    low = std::min(low, feet_now_[f].y() - stats_->foot_floor[f]);
  if (low < stats_->release_height && !given_height_) {
    const double w =
        low <= stats_->contact_height
            ? 1.0
            : (stats_->release_height - low) / (stats_->release_height - stats_->contact_height);
    const double shift = w * low;
    x[0] = static_cast<float>(x[0] - shift);
    for (Eigen::Vector3d& p : feet_now_) p.y() -= shift;
  }
  if (have_prev_) {
    // Root velocity that keeps foot f where it was: with the root's heading
    // turning by a = yaw_rate / fps this frame, v / fps = p_prev - R(a) p_now
    // (feet in the root's heading frame; see BodyFramesToBvh).
    const Eigen::Matrix3d turn =
        Eigen::AngleAxisd(x[3] / fps_, Eigen::Vector3d::UnitY()).toRotationMatrix();
    Eigen::Vector2d model(x[1], x[2]);
    const bool have_token = token_velocity_ && token >= 0 && token < token_velocity_->cols() &&
                            root_motion_ != RootMotion::kContacts;
    if (have_token) model = token_velocity_->col(token).cast<double>();
    // The token's velocity moves the root (kTokens; kTokensWhenStill while it stands).
    const bool from_token =
        have_token && (root_motion_ == RootMotion::kTokens || model.norm() < kStillSpeed);
    double best_err = std::numeric_limits<double>::infinity(), best_w = 0;
    Eigen::Vector2d best = model;
    for (size_t f = 0; f < feet_now_.size(); ++f) {
      const double above = feet_now_[f].y() - stats_->foot_floor[f];
      if (above >= stats_->release_height) continue;
      const double w = std::clamp(
          (stats_->release_height - above) / (stats_->release_height - stats_->contact_height), 0.0,
          1.0);
      if (step_[f] >= 0) continue;  // lifted by PinFeet: it carries nothing
      const Eigen::Vector3d step = feet_prev_[f] - turn * feet_now_[f];
      const Eigen::Vector2d v(step.x() * fps_, step.z() * fps_);
      const double err = above;  // the lowest foot anchors
      if (err < best_err) {
        best_err = err;
        best = v;
        best_w = w;
      }
    }
    // Smoothed (exponentially, kRootSmoothing per frame): the pose's
    // frame-to-frame jitter would otherwise shake the root; what the
    // smoothing lets slide, PinFeet holds.
    const Eigen::Vector2d anchored =
        from_token ? model : Eigen::Vector2d(model + best_w * (best - model));
    if (!have_vel_) vel_ = anchored;
    have_vel_ = true;
    vel_ += kRootSmoothing * (anchored - vel_);
    // A given velocity stays (and the smoothing goes on from it when it ends).
    if (given_planar_) vel_ = Eigen::Vector2d(x[1], x[2]);
    const Eigen::Vector2d out = vel_;
    x[1] = static_cast<float>(out.x());
    x[2] = static_cast<float>(out.y());
    // Where the root is now, as a viewer integrates it (BodyFramesToBvh).
    root_ += Eigen::AngleAxisd(heading_, Eigen::Vector3d::UnitY()) *
             Eigen::Vector3d(x[1], 0, x[2]) / fps_;
    heading_ += x[3] / fps_;
  }
  PinFeet(x);
  feet_prev_.swap(feet_now_);
  have_prev_ = true;
}

void OutputStage::PinFeet(float* x) {
  // A foot that touched down stays where it touched down until it lifts
  // (above release_height) or the pose walks kMaxPin away from it (then it
  // steps): the lowest foot is held by the root's motion above, any other
  // planted foot, and a stepping one, by turning its hip and knee (two-bone
  // IK).
  const Eigen::Matrix3d yaw =
      Eigen::AngleAxisd(heading_, Eigen::Vector3d::UnitY()).toRotationMatrix();
  const int step_frames = std::max(2, static_cast<int>(std::lround(kStepSeconds * fps_)));
  bool solved = false;
  for (size_t f = 0; f < feet_now_.size(); ++f) {
    const BodyKinematics::Leg& leg = kin_->legs()[f];
    const double above = feet_now_[f].y() - stats_->foot_floor[f];
    const Eigen::Vector3d world = root_ + yaw * feet_now_[f];
    if (above >= stats_->release_height || leg.hip < 0) {
      locked_[f] = false;
      step_[f] = -1;  // the pose lifted it: its own step
      continue;
    }
    Eigen::Vector3d delta = Eigen::Vector3d::Zero();
    if (step_[f] < 0) {
      if (!locked_[f]) {
        if (above < stats_->contact_height) {
          locked_[f] = true;
          lock_[f] = world;
        }
        continue;
      }
      Eigen::Vector3d to = yaw.transpose() * (lock_[f] - root_);
      to.y() = feet_now_[f].y();  // pinned on the floor plane, its height left to the pose
      delta = to - feet_now_[f];
      if (delta.norm() > kMaxPin) {
        bool other_stepping = false;
        for (size_t g = 0; g < feet_now_.size(); ++g) other_stepping |= g != f && step_[g] >= 0;
        if (!other_stepping) {
          // The pose has walked away from the pin farther than the leg
          // should stretch: step after it, from this frame on.
          locked_[f] = false;
          step_from_[f] = lock_[f];
          step_[f] = 0;
        } else {
          // Both feet cannot leave the floor: this one is dragged along
          // (slides at the pose's pace) until the other has landed.
          delta *= kMaxPin / delta.norm();
          lock_[f] = root_ + yaw * (feet_now_[f] + delta);
        }
      }
    }
    double w = 1;
    if (step_[f] >= 0) {
      // Stepping: from where it was pinned towards where the pose puts it
      // now, eased (smoothstep), on an arc above the pose's height.
      const double s = static_cast<double>(++step_[f]) / step_frames;
      const double ease = s * s * (3 - 2 * s);
      Eigen::Vector3d to =
          yaw.transpose() * (step_from_[f] + ease * (world - step_from_[f]) - root_);
      to.y() = feet_now_[f].y() + kStepHeight * std::sin(M_PI * s);
      delta = to - feet_now_[f];
      if (step_[f] >= step_frames) {
        step_[f] = -1;  // landed where the pose is: pinned there
        locked_[f] = true;
        lock_[f] = world;
      }
    } else {
      w = std::clamp(
          (stats_->release_height - above) / (stats_->release_height - stats_->contact_height), 0.0,
          1.0);
    }
    if (w * delta.norm() < 1e-3) continue;
    kin_->Pose(x, &pose_r_, &pose_p_);
    SolveLeg(*kin_, leg, pose_p_[leg.ankle] + w * delta, pose_r_, pose_p_, x);
    solved = true;
  }
  if (solved) FeetFromPose(x);
}

void OutputStage::Blink(float* x) {
  const OutputStats& s = *stats_;
  float& left = x[s.blink_left];
  float& right = x[s.blink_right];
  // The first frame may be caught mid-blink (a session resumed from a
  // client's last frames): go on with the closest point of a blink past its
  // peak instead of snapping the eyelids open at the cap. Every frame still
  // to play costs a little, so a closed lid goes on as the end of a blink
  // (most are 2-5 frames) rather than as the plateau of one of the data's
  // rare 1-4 s closures, which match a closed lid just as well.
  if (!primed_) {
    primed_ = true;
    if (left > s.eyelid_cap_left + 0.05f || right > s.eyelid_cap_right + 0.05f) {
      constexpr float kPerFrameLeft = 0.005f;
      float best = std::numeric_limits<float>::infinity();
      for (size_t b = 0; b < s.blink_shapes.size(); ++b) {
        const Eigen::Matrix2Xf& shape = s.blink_shapes[b];
        Eigen::Index peak;
        shape.row(0).maxCoeff(&peak);
        for (Eigen::Index f = peak; f < shape.cols(); ++f) {
          const float d = std::abs(shape(0, f) - left) + std::abs(shape(1, f) - right) +
                          kPerFrameLeft * static_cast<float>(shape.cols() - f);
          if (d < best) best = d, blink_ = static_cast<int>(b), blink_frame_ = static_cast<int>(f);
        }
      }
    }
  }
  left = std::min(left, s.eyelid_cap_left);
  right = std::min(right, s.eyelid_cap_right);
  --until_blink_;  // counted from one blink's start to the next
  if (blink_ < 0 && until_blink_ <= 0) {
    blink_ = static_cast<int>(rng_.Below(s.blink_shapes.size()));
    blink_frame_ = 0;
    until_blink_ = NextInterval();
  }
  if (blink_ >= 0) {
    const Eigen::Matrix2Xf& shape = s.blink_shapes[blink_];
    left = std::max(left, shape(0, blink_frame_));
    right = std::max(right, shape(1, blink_frame_));
    if (++blink_frame_ >= shape.cols()) blink_ = -1;
  }
}

}  // namespace undriven
