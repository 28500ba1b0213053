#include "engine/tokens/token_source.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_cat.h"

namespace undriven {

RandomTokens::RandomTokens(int codebook_size, int clip_frames, uint64_t seed,
                           std::vector<double> weights)
    : k_(codebook_size), clip_(std::max(1, clip_frames)), rng_(seed) {
  if (static_cast<int>(weights.size()) == k_) {
    double acc = 0;
    for (double w : weights) cumulative_.push_back(acc += std::max(0.0, w));
    if (acc <= 0) cumulative_.clear();
  }
}

int RandomTokens::Next() {
  if (left_ == 0) {
    if (cumulative_.empty()) {
      token_ = static_cast<int>(rng_.Below(k_));
    } else {
      token_ = static_cast<int>(DrawByWeight(cumulative_, &rng_));
    }
    left_ = clip_;
  }
  --left_;
  return token_;
}

void ScriptedTokens::Push(const std::vector<std::pair<int, int>>& segments, bool replace) {
  if (replace) {
    queue_.clear();
    started_segment_ = false;
  }
  for (const auto& s : segments) queue_.push_back(s);
}

int ScriptedTokens::Next() {
  if (queue_.empty()) return -1;
  int token = queue_.front().first;
  started_segment_ = true;
  if (--queue_.front().second <= 0) {
    queue_.pop_front();
    started_segment_ = false;
  }
  return token;
}

bool ScriptedTokens::AtBoundary() const { return !started_segment_; }

int64_t ScriptedTokens::queued_frames() const {
  int64_t n = 0;
  for (const auto& s : queue_) n += s.second;
  return n;
}

std::vector<std::pair<int, int>> Segments(const std::vector<int>& tokens) {
  std::vector<std::pair<int, int>> out;
  for (int t : tokens) {
    if (!out.empty() && out.back().first == t) {
      ++out.back().second;
    } else {
      out.emplace_back(t, 1);
    }
  }
  return out;
}

std::vector<std::pair<int, int>> SegmentsWithoutFlicker(const std::vector<int>& tokens,
                                                        int min_duration) {
  std::vector<std::pair<int, int>> segs;
  for (const auto& s : Segments(tokens)) {
    if (!segs.empty() && (s.second < min_duration || s.first == segs.back().first)) {
      segs.back().second += s.second;
    } else {
      segs.push_back(s);
    }
  }
  return segs;
}

AutoregressiveTokens::AutoregressiveTokens(std::shared_ptr<const TokenPrior> prior, int top_k,
                                           double temperature, int first_token, uint64_t seed,
                                           int segment_frames)
    : prior_(std::move(prior)),
      top_k_(top_k),
      temperature_(temperature),
      segment_frames_(segment_frames),
      rng_(seed),
      token_(first_token) {}

int AutoregressiveTokens::Next() {
  if (left_ == 0) {
    if (!first_) token_ = prior_->Sample(history_, top_k_, temperature_, &rng_);
    first_ = false;
    if (static_cast<int>(history_.size()) < prior_->context()) {
      history_.push_back(token_);
    } else {  // full: shift in place (a deque's push and pop allocate as they move along)
      std::move(history_.begin() + 1, history_.end(), history_.begin());
      history_.back() = token_;
    }
    left_ = segment_frames_ > 0 ? segment_frames_ : prior_->SampleDuration(&rng_);
  }
  --left_;
  return token_;
}

}  // namespace undriven
