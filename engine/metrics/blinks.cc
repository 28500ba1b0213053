#include "engine/metrics/blinks.h"

#include <algorithm>

#include "engine/util/random.h"

namespace undriven {

std::vector<BlinkEvent> FindBlinks(const float* channel, int frames, int stride) {
  std::vector<BlinkEvent> out;
  // A sequence that starts closed is not a blink seen starting.
  bool above = frames > 0 && channel[0] > kBlinkThreshold;
  int start = 0;
  for (int t = 1; t < frames; ++t) {
    const bool now = channel[static_cast<std::ptrdiff_t>(t) * stride] > kBlinkThreshold;
    if (now && !above) start = t;
    if (!now && above && start > 0) out.push_back({start, t});
    above = now;
  }
  return out;
}

namespace {

// `sorted` ascending, non-empty.
double P90(const std::vector<double>& sorted) {
  return sorted[static_cast<size_t>(0.9 * static_cast<double>(sorted.size() - 1))];
}

}  // namespace

BlinkMeasures MeasureBlinks(const std::vector<Eigen::MatrixXf>& frames, int channel, double fps) {
  BlinkMeasures m;
  std::vector<double> lengths;
  double level = 0;
  for (const Eigen::MatrixXf& x : frames) {
    const int T = static_cast<int>(x.cols());
    for (const BlinkEvent& e : FindBlinks(x.data() + channel, T, static_cast<int>(x.rows())))
      lengths.push_back(e.end - e.start);
    level += x.row(channel).cast<double>().sum();
    m.frames += T;
  }
  m.blinks = static_cast<int64_t>(lengths.size());
  if (m.frames == 0) return m;
  m.eyelid_mean = level / static_cast<double>(m.frames);
  m.per_minute = static_cast<double>(m.blinks) / (static_cast<double>(m.frames) / fps / 60.0);
  if (!lengths.empty()) {
    std::sort(lengths.begin(), lengths.end());
    const size_t n = lengths.size();
    m.length_median = lengths[(n - 1) / 2];
    m.length_p90 = P90(lengths);
    constexpr int kResamples = 2000;
    Rng rng(0xb1a4c);
    std::vector<double> p90s(kResamples), sample(n);
    for (double& p : p90s) {
      for (double& s : sample) s = lengths[rng.Below(n)];
      std::sort(sample.begin(), sample.end());
      p = P90(sample);
    }
    std::sort(p90s.begin(), p90s.end());
    m.length_p90_lo = p90s[kResamples / 20];
    m.length_p90_hi = p90s[kResamples - 1 - kResamples / 20];
    double sum = 0;
    for (double l : lengths) sum += l;
    m.length_mean = sum / static_cast<double>(n);
  }
  return m;
}

}  // namespace undriven
