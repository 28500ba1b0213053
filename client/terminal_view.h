// What `undriven stream` and `drive` print per frame on a terminal: the
// frame's number, time and token, then the channels that are moving most,
// each named once ("JawOpen=0.412(+0.031)").
//
// A channel's motion is its mean absolute change per frame over the last
// few frames (an exponential average with weight 1/4 on the newest change),
// so that the names shown stay put while a motion lasts instead of
// flickering with every frame's noise. Before there is a change (the first
// frame) the largest values are shown.
#ifndef UNDRIVEN_CLIENT_TERMINAL_VIEW_H_
#define UNDRIVEN_CLIENT_TERMINAL_VIEW_H_

#include <string>
#include <vector>

namespace undriven {

class MovingChannels {
 public:
  // `dim` values a frame; `shown` channels picked per frame (at most dim).
  MovingChannels(int dim, int shown = 3);

  // Takes the next frame (dim values) and returns the indices of the
  // channels to show, most moving first, distinct, ties to the lower index.
  const std::vector<int>& Next(const float* frame);

  // The change of channel c from the previous frame to the last one given
  // (0 before the second frame).
  float change(int c) const { return change_[static_cast<size_t>(c)]; }

 private:
  int dim_, shown_;
  bool have_previous_ = false;
  std::vector<float> previous_, change_, motion_;
  std::vector<int> order_, picked_;
};

// One terminal line of a frame: "#12     t=  0.400s token   3 v1 | A=0.1(+0.02) B=...".
std::string FrameLine(unsigned long long sequence, double time_code, int token, long long version,
                      const std::vector<std::string>& names, const float* frame,
                      MovingChannels* channels);

}  // namespace undriven

#endif  // UNDRIVEN_CLIENT_TERMINAL_VIEW_H_
