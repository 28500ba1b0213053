#include "engine/metrics/viewer_measures.h"

#include <algorithm>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "engine/data/body_features.h"
#include "engine/data/head_pose.h"
#include "engine/metrics/frechet.h"
#include "engine/metrics/quality.h"
#include "engine/util/random.h"

namespace undriven {
namespace {

constexpr int kMaxClips = 20000;

int FindName(const std::vector<std::string>& names, const std::string& name) {
  auto it = std::find(names.begin(), names.end(), name);
  return it == names.end() ? -1 : static_cast<int>(it - names.begin());
}

// `digits` after the point; "—" for a measure that does not apply (< 0).
std::string Num(double v, int digits) { return v < 0 ? "—" : absl::StrFormat("%.*f", digits, v); }

}  // namespace

ViewerMeasurer::ViewerMeasurer(const FeatureSpec& spec,
                               const std::vector<Eigen::MatrixXd>& reference, uint64_t seed)
    : spec_(spec), seed_(seed) {
  if (spec.kind == MotionKind::kBody) {
    absl::StatusOr<BodyRig> rig = BodyRigFromSpec(spec);
    if (rig.ok()) kin_ = std::make_shared<const BodyKinematics>(*std::move(rig));
    return;
  }
  blink_channel_ = FindName(spec.names, "EyeBlinkLeft");
  bool found = true;
  for (int i = 0; i < 3; ++i) found &= (head_[i] = FindName(spec.names, kHeadChannels[i])) >= 0;
  if (!found) return;
  double var = 0, frames = 0;
  for (const Eigen::MatrixXd& r : reference) {
    frames += static_cast<double>(r.cols());
    Eigen::MatrixXd h(3, r.cols());
    for (int i = 0; i < 3; ++i) h.row(i) = r.row(head_[i]);
    var += (h.colwise() - h.rowwise().mean()).squaredNorm();
    reference_head_.push_back(std::move(h));
  }
  if (var == 0) reference_head_.clear();  // head rotation off in every take: nothing to compare
  reference_length_ = reference.empty() ? 0 : static_cast<int>(frames / reference.size() + 0.5);
}

ViewerRow ViewerMeasurer::Measure(const std::string& name,
                                  const std::vector<Eigen::MatrixXd>& seqs) const {
  ViewerRow row;
  row.name = name;
  std::vector<Eigen::MatrixXf> f;
  for (const Eigen::MatrixXd& s : seqs) f.push_back(s.cast<float>());
  if (kin_) row.feet = MeasureFootContact(*kin_, f, spec_.fps);
  if (blink_channel_ >= 0) row.blinks = MeasureBlinks(f, blink_channel_, spec_.fps);
  if (!reference_head_.empty()) {
    std::vector<Eigen::MatrixXd> head;
    double sd = 0, windows = 0;
    for (const Eigen::MatrixXd& s : seqs) {
      Eigen::MatrixXd h(3, s.cols());
      for (int i = 0; i < 3; ++i) h.row(i) = s.row(head_[i]);
      // Over windows as long as a reference clip (the whole sequence if it
      // is shorter than two): how far the head moves in that time.
      const Eigen::Index L =
          h.cols() >= 2 * reference_length_ && reference_length_ > 1 ? reference_length_ : h.cols();
      for (Eigen::Index a = 0; L > 0 && a + L <= h.cols(); a += L) {
        const Eigen::MatrixXd w = h.middleCols(a, L);
        const Eigen::MatrixXd c = w.colwise() - w.rowwise().mean();
        sd += std::sqrt(c.squaredNorm() / std::max<double>(1, 3.0 * static_cast<double>(L)));
        ++windows;
      }
      head.push_back(std::move(h));
    }
    Rng rng(seed_);
    row.head_fd5 = FdT(head, reference_head_, 5, kMaxClips, &rng);
    row.head_vel_fd5 = FdT(Differences(head), Differences(reference_head_), 5, kMaxClips, &rng);
    row.head_std = windows == 0 ? 0 : sd / windows;
  }
  return row;
}

Eigen::MatrixXd ViewerMeasurer::Head(const Eigen::MatrixXd& s) const {
  Eigen::MatrixXd h(3, s.cols());
  for (int i = 0; i < 3; ++i) h.row(i) = s.row(head_[i]);
  return h;
}

double ViewerMeasurer::HeadDrift(const std::vector<Eigen::MatrixXd>& long_runs, int span) const {
  if (!has_head()) return -1;
  std::vector<Eigen::MatrixXd> first, last;
  for (const Eigen::MatrixXd& s : long_runs) {
    if (s.cols() < 2 * span) continue;
    first.push_back(Head(s.leftCols(span)));
    last.push_back(Head(s.rightCols(span)));
  }
  if (first.empty()) return -1;
  Rng rng(seed_ + 1);
  return FdT(first, last, 5, kMaxClips, &rng);
}

double ViewerMeasurer::HeadPeriodicity(const std::vector<Eigen::MatrixXd>& seqs) const {
  if (!has_head()) return -1;
  double sum = 0;
  int n = 0;
  for (const Eigen::MatrixXd& s : seqs) {
    const int max_lag = std::min(500, static_cast<int>(s.cols()) / 2);
    if (max_lag <= 21) continue;
    const Eigen::MatrixXd h = Head(s);
    for (int i = 0; i < 3; ++i) {
      sum += AutocorrelationPeak(h.row(i).transpose(), max_lag);
      ++n;
    }
  }
  return n ? sum / n : -1;
}

std::string ViewerMeasurer::Table(const std::vector<ViewerRow>& rows) const {
  std::string out;
  if (kin_) {
    absl::StrAppend(&out,
                    "| Method | planted-toe speed, mean (cm/s) | median (cm/s) | frames with a "
                    "planted foot |\n|---|---|---|---|\n");
    for (const ViewerRow& r : rows) {
      absl::StrAppend(&out, "| ", r.name, " | ", Num(r.feet.planted_speed_mean, 1), " | ",
                      Num(r.feet.planted_speed_median, 1), " | ",
                      Num(100 * r.feet.planted_share, 1) + "%", " |\n");
    }
    return out;
  }
  const bool head = !reference_head_.empty();
  absl::StrAppend(
      &out,
      "| Method | blinks / min | blink length, median (frames) | mean | p90 (90 % bootstrap) | "
      "mean EyeBlinkLeft |",
      head ? absl::StrCat(" head FD-5 | head vel FD-5 | head std over ", reference_length_,
                          " frames (rad) |")
           : std::string(),
      "\n|---|---|---|---|---|---|", head ? "---|---|---|" : "", "\n");
  for (const ViewerRow& r : rows) {
    absl::StrAppend(&out, "| ", r.name, " | ", Num(r.blinks.per_minute, 1), " | ",
                    Num(r.blinks.blinks ? r.blinks.length_median : -1, 0), " | ",
                    Num(r.blinks.blinks ? r.blinks.length_mean : -1, 1), " | ",
                    r.blinks.blinks
                        ? absl::StrFormat("%.0f (%.0f–%.0f)", r.blinks.length_p90,
                                          r.blinks.length_p90_lo, r.blinks.length_p90_hi)
                        : std::string("—"),
                    " | ", Num(r.blinks.eyelid_mean, 3), " |");
    if (head)
      absl::StrAppend(&out, " ", Num(r.head_fd5, 4), " | ", Num(r.head_vel_fd5, 5), " | ",
                      Num(r.head_std, 3), " |");
    absl::StrAppend(&out, "\n");
  }
  return out;
}

}  // namespace undriven
