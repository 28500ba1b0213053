// Blinks, as a viewer counts them: an eyelid channel (EyeBlinkLeft) rising
// over 0.5 starts a blink; its length is the run of frames above 0.5.
#ifndef UNDRIVEN_ENGINE_METRICS_BLINKS_H_
#define UNDRIVEN_ENGINE_METRICS_BLINKS_H_

#include <vector>

#include "Eigen/Core"

namespace undriven {

inline constexpr float kBlinkThreshold = 0.5f;

struct BlinkMeasures {
  double per_minute = 0;
  double length_median = 0;  // frames
  double length_mean = 0;    // frames
  double length_p90 = 0;     // frames
  // A 90 % bootstrap interval of length_p90 (2,000 resamples of the blinks,
  // fixed seed): blink lengths have a heavy tail (a few closures of 1-4 s),
  // so the 90th percentile of a few hundred blinks moves a lot between
  // samples of the same distribution; compare p90s against this spread.
  double length_p90_lo = 0, length_p90_hi = 0;
  double eyelid_mean = 0;  // mean value of the channel
  int64_t blinks = 0;
  int64_t frames = 0;
};

// One run above the threshold: [start, end) frames of a sequence.
struct BlinkEvent {
  int start = 0, end = 0;
};
std::vector<BlinkEvent> FindBlinks(const float* channel, int frames, int stride);

// `frames`: raw face sequences; `channel`: the eyelid row (EyeBlinkLeft).
BlinkMeasures MeasureBlinks(const std::vector<Eigen::MatrixXf>& frames, int channel, double fps);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_METRICS_BLINKS_H_
