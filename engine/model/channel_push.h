// What a client sends to drive some of a stream's channels (one push of
// PushChannelsRequest, checked: server/request_validation.h). Consumed by
// DrivenSamples (engine/model/channel_drive.h).
#ifndef UNDRIVEN_ENGINE_MODEL_CHANNEL_PUSH_H_
#define UNDRIVEN_ENGINE_MODEL_CHANNEL_PUSH_H_

#include <vector>

namespace undriven {

struct ChannelPush {
  std::vector<int> channels;  // feature indices, each once; empty = as before
  std::vector<double> times;  // seconds on the stream's clock, strictly increasing; empty = now
  std::vector<float> values;  // max(1, times.size()) x channels.size(), sample-major, raw
  double hold_seconds = 0;    // 0: kDefaultHoldSeconds
  bool release = false;       // stop driving now (nothing else set)
};

inline constexpr double kDefaultHoldSeconds = 0.5;
inline constexpr double kMaxHoldSeconds = 60;

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_MODEL_CHANNEL_PUSH_H_
