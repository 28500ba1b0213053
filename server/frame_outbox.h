// The frames a session has made and not yet sent: a ring of preallocated
// frames (no allocation per frame), each with its sequence number, token and
// model version. Not thread-safe: the owning session's lock guards it.
#ifndef UNDRIVEN_SERVER_FRAME_OUTBOX_H_
#define UNDRIVEN_SERVER_FRAME_OUTBOX_H_

#include <cstdint>
#include <vector>

#include "Eigen/Core"
#include "proto/undriven/v1/motion.pb.h"

namespace undriven {

class FrameOutbox {
 public:
  // Frames of `dim` values, at most `capacity` of them, time-coded at `fps`.
  FrameOutbox(int dim, int capacity, double fps);

  int size() const { return count_; }
  int capacity() const { return static_cast<int>(values_.cols()); }
  bool empty() const { return count_ == 0; }
  bool full() const { return count_ >= capacity(); }

  // Appends a frame. REQUIRES: !full().
  void Push(const Eigen::Ref<const Eigen::VectorXf>& values, uint64_t sequence, int token,
            int64_t version);
  // Moves up to `max` of the oldest frames into `chunk` (time codes, tokens,
  // values), stopping where the model version changes: one chunk carries one
  // version. Returns how many.
  int TakeInto(int max, undriven::v1::FrameChunk* chunk);

 private:
  double fps_;
  Eigen::MatrixXf values_;  // dim x capacity
  std::vector<uint64_t> sequence_;
  std::vector<int> token_;
  std::vector<int64_t> version_;
  int head_ = 0;
  int count_ = 0;
};

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_FRAME_OUTBOX_H_
