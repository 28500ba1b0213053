#include "server/frame_outbox.h"

#include <algorithm>

namespace undriven {

FrameOutbox::FrameOutbox(int dim, int capacity, double fps)
    : fps_(fps),
      values_(dim, capacity),
      sequence_(capacity),
      token_(capacity),
      version_(capacity) {}

void FrameOutbox::Push(const Eigen::Ref<const Eigen::VectorXf>& values, uint64_t sequence,
                       int token, int64_t version) {
  const int i = (head_ + count_) % capacity();
  values_.col(i) = values;
  sequence_[i] = sequence;
  token_[i] = token;
  version_[i] = version;
  ++count_;
}

int FrameOutbox::TakeInto(int max, undriven::v1::FrameChunk* chunk) {
  const int n = std::min(max, count_);
  if (n == 0) return 0;
  const int d = static_cast<int>(values_.rows());
  const int cap = capacity();
  chunk->set_first_sequence(sequence_[head_]);
  chunk->set_model_version(version_[head_]);
  chunk->mutable_values()->Reserve(n * d);
  int taken = 0;
  for (; taken < n; ++taken) {
    const int i = (head_ + taken) % cap;
    if (version_[i] != chunk->model_version()) break;
    chunk->add_time_codes(static_cast<double>(sequence_[i]) / fps_);
    chunk->add_tokens(token_[i]);
    const float* v = values_.col(i).data();
    chunk->mutable_values()->Add(v, v + d);
  }
  head_ = (head_ + taken) % cap;
  count_ -= taken;
  return taken;
}

}  // namespace undriven
