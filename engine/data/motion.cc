#include "engine/data/motion.h"

#include <cmath>

#include "absl/strings/str_cat.h"

namespace undriven {

const char* MotionKindName(MotionKind kind) { return kind == MotionKind::kBody ? "body" : "face"; }

absl::StatusOr<MotionKind> ParseMotionKind(const std::string& name) {
  if (name == "body") return MotionKind::kBody;
  if (name == "face") return MotionKind::kFace;
  return absl::InvalidArgumentError(
      absl::StrCat("unknown motion kind '", name, "' (want body or face)"));
}

Eigen::MatrixXd ResampleFrames(const Eigen::MatrixXd& frames, const std::vector<double>& times,
                               double target_fps) {
  const int n = static_cast<int>(times.size());
  if (n == 1) return frames;
  const double span = times.back() - times.front();
  // A frame time written with a few decimals must not lose the last frame: allow
  // a thousandth of a frame of slack.
  const int out_n = static_cast<int>(std::floor(span * target_fps + 1e-3)) + 1;
  Eigen::MatrixXd out(frames.rows(), out_n);
  int j = 0;
  for (int k = 0; k < out_n; ++k) {
    double t = times.front() + k / target_fps;
    while (j + 1 < n - 1 && times[j + 1] <= t) ++j;
    double t0 = times[j], t1 = times[j + 1];
    double a = t1 > t0 ? (t - t0) / (t1 - t0) : 0.0;
    a = std::min(1.0, std::max(0.0, a));
    out.col(k) = (1 - a) * frames.col(j) + a * frames.col(j + 1);
  }
  return out;
}

}  // namespace undriven
