#include "engine/model/token_catalogue.h"

#include <algorithm>
#include <cmath>
#include <numeric>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"

namespace undriven {

std::vector<TokenSummary> SummarizeTokens(const MotionModel& m, int top) {
  const int K = m.codebook_size(), d = m.dim();
  std::vector<int> all(K);
  std::iota(all.begin(), all.end(), 0);
  Eigen::MatrixXf x = m.vqvae().DecodeTokens(all);
  m.norm().Denormalize(&x);
  const OutputStats& out = *m.output_stats();
  const std::vector<double>* freq =
      m.has_prior() && !m.prior()->unigram().empty() ? &m.prior()->unigram() : nullptr;
  const std::vector<std::string>& names = m.spec().names;
  std::vector<TokenSummary> result(K);
  for (int k = 0; k < K; ++k) {
    TokenSummary& t = result[k];
    t.token = k;
    t.frame.resize(d);
    for (int i = 0; i < d; ++i) t.frame[i] = std::min(out.hi[i], std::max(out.lo[i], x(i, k)));
    if (freq != nullptr && static_cast<int>(freq->size()) == K) t.frequency = (*freq)[k];
    const std::string share =
        t.frequency >= 0 ? absl::StrFormat("%4.1f%% of training frames", 100 * t.frequency) : "";
    if (m.spec().kind == MotionKind::kFace) {
      // Blendshapes only (the angles are not "how much").
      std::vector<int> shapes;
      for (int i = 0; i < d; ++i) {
        const std::string& n = names[i];
        if (n.find("Yaw") == std::string::npos && n.find("Pitch") == std::string::npos &&
            n.find("Roll") == std::string::npos)
          shapes.push_back(i);
      }
      std::sort(shapes.begin(), shapes.end(),
                [&](int a, int b) { return t.frame[a] > t.frame[b]; });
      std::string line;
      for (int j = 0; j < top && j < static_cast<int>(shapes.size()); ++j) {
        t.top.emplace_back(names[shapes[j]], t.frame[shapes[j]]);
        absl::StrAppend(&line, j ? " " : "", names[shapes[j]], "=",
                        absl::StrFormat("%.2f", t.frame[shapes[j]]));
      }
      t.summary = share.empty() ? line : absl::StrCat(line, "; ", share);
    } else {
      // Body features start with root_height, root_vel_x, root_vel_z, root_yaw_rate.
      const float height = t.frame[0];
      const float speed = std::hypot(t.frame[1], t.frame[2]);
      const float turn = t.frame[3];
      t.top = {{"root_height", height}, {"speed", speed}, {"root_yaw_rate", turn}};
      const char* what = speed < 40    ? (std::abs(turn) > 0.5f ? "turning in place" : "standing")
                         : speed < 250 ? "walking"
                                       : "running";
      t.summary =
          absl::StrFormat("%s: root height %.0f, speed %.0f units/s, turning %.2f rad/s%s%s", what,
                          height, speed, turn, share.empty() ? "" : "; ", share);
    }
  }
  return result;
}

absl::StatusOr<std::vector<int>> EncodeRawFrames(const MotionModel& m, const float* values,
                                                 int n_values, int max_frames) {
  const int d = m.dim();
  if (n_values <= 0 || n_values % d != 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("values must be frames x ", d, " (the model's dim) numbers, got ", n_values));
  }
  const int n = n_values / d;
  if (n > max_frames) {
    return absl::InvalidArgumentError(
        absl::StrCat("at most ", max_frames, " frames per call, got ", n));
  }
  Eigen::MatrixXf x = Eigen::Map<const Eigen::MatrixXf>(values, d, n);
  for (int f = 0; f < n; ++f) {
    for (int i = 0; i < d; ++i) {
      if (!std::isfinite(x(i, f))) {
        return absl::InvalidArgumentError(
            absl::StrCat("frame ", f, ", channel ", m.spec().names[i], ": not a finite number"));
      }
    }
  }
  m.norm().Normalize(&x);
  return m.vqvae().Tokenize(x);
}

}  // namespace undriven
