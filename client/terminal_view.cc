#include "client/terminal_view.h"

#include <algorithm>
#include <cmath>
#include <numeric>

#include "absl/strings/str_format.h"

namespace undriven {

MovingChannels::MovingChannels(int dim, int shown)
    : dim_(std::max(dim, 0)),
      shown_(std::min(std::max(shown, 0), std::max(dim, 0))),
      previous_(static_cast<size_t>(dim_), 0.0f),
      change_(static_cast<size_t>(dim_), 0.0f),
      motion_(static_cast<size_t>(dim_), 0.0f),
      order_(static_cast<size_t>(dim_)) {
  picked_.reserve(static_cast<size_t>(shown_));
}

const std::vector<int>& MovingChannels::Next(const float* frame) {
  constexpr float kNewest = 0.25f;
  for (int c = 0; c < dim_; ++c) {
    const size_t i = static_cast<size_t>(c);
    const float v = std::isfinite(frame[c]) ? frame[c] : 0.0f;
    if (have_previous_) {
      change_[i] = v - previous_[i];
      motion_[i] += kNewest * (std::fabs(change_[i]) - motion_[i]);
    }
    previous_[i] = v;
  }
  // The first frame has no change yet: its largest values instead.
  const std::vector<float>& score = have_previous_ ? motion_ : previous_;
  have_previous_ = true;
  std::iota(order_.begin(), order_.end(), 0);
  std::partial_sort(order_.begin(), order_.begin() + shown_, order_.end(), [&](int a, int b) {
    const float sa = score[static_cast<size_t>(a)], sb = score[static_cast<size_t>(b)];
    return sa != sb ? sa > sb : a < b;
  });
  picked_.assign(order_.begin(), order_.begin() + shown_);
  return picked_;
}

std::string FrameLine(unsigned long long sequence, double time_code, int token, long long version,
                      const std::vector<std::string>& names, const float* frame,
                      MovingChannels* channels) {
  std::string line =
      absl::StrFormat("#%-6u t=%7.3fs token %3d v%d |", sequence, time_code, token, version);
  for (int c : channels->Next(frame)) {
    const std::string& name = static_cast<size_t>(c) < names.size() ? names[c] : "?";
    absl::StrAppendFormat(&line, " %s=%.3f(%+.3f)", name, frame[c], channels->change(c));
  }
  return line;
}

}  // namespace undriven
