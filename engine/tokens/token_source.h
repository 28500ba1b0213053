// High-level policies (paper sec. 4.3): where the tokens come from.
//
// A TokenSource yields the token for each next frame. Three kinds:
//   RandomTokens         a uniformly random token every `clip` frames
//   AutoregressiveTokens a token prior over the last segment tokens, top-k sampled,
//                        each segment lasting a duration drawn from the data's
//                        (or a fixed number of frames)
//   ScriptedTokens       (token, frames) pairs pushed by a client
//
// The token prior itself is in token_prior.h, its trainer in
// token_prior_trainer.h. Sources own their RNG (seeded), so a session is reproducible from its
// seed. Not thread-safe: one per session.
#ifndef UNDRIVEN_ENGINE_TOKENS_TOKEN_SOURCE_H_
#define UNDRIVEN_ENGINE_TOKENS_TOKEN_SOURCE_H_

#include <cstdint>
#include <deque>
#include <memory>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "engine/tokens/token_prior.h"
#include "engine/util/random.h"

namespace undriven {

class TokenSource {
 public:
  virtual ~TokenSource() = default;
  // The token of the next frame. -1 only from a ScriptedTokens that ran out.
  virtual int Next() = 0;
  // True when the next segment starts at the next frame (a token boundary).
  virtual bool AtBoundary() const = 0;
};

class RandomTokens : public TokenSource {
 public:
  // Uniform over [0, K) (the paper's random high-level policy), or, given
  // `weights` (K non-negative values, e.g. how often the data uses each
  // token), proportional to them.
  RandomTokens(int codebook_size, int clip_frames, uint64_t seed, std::vector<double> weights = {});
  int Next() override;
  bool AtBoundary() const override { return left_ == 0; }

 private:
  int k_, clip_;
  Rng rng_;
  std::vector<double> cumulative_;  // empty = uniform
  int token_ = 0, left_ = 0;
};

class ScriptedTokens : public TokenSource {
 public:
  // Appends (or replaces the queue with) segments. REQUIRES: frames > 0.
  void Push(const std::vector<std::pair<int, int>>& segments, bool replace);
  int Next() override;
  bool AtBoundary() const override;
  bool empty() const { return queue_.empty(); }
  int64_t queued_frames() const;

 private:
  std::deque<std::pair<int, int>> queue_;  // (token, frames left)
  bool started_segment_ = false;
};

class AutoregressiveTokens : public TokenSource {
 public:
  // `segment_frames` > 0: every token lasts that long; 0: each segment's
  // length is drawn from the data's (TokenPrior::SampleDuration).
  AutoregressiveTokens(std::shared_ptr<const TokenPrior> prior, int top_k, double temperature,
                       int first_token, uint64_t seed, int segment_frames = 0);
  int Next() override;
  bool AtBoundary() const override { return left_ == 0; }

 private:
  std::shared_ptr<const TokenPrior> prior_;
  int top_k_;
  double temperature_;
  int segment_frames_;
  Rng rng_;
  std::deque<int> history_;
  int token_, left_ = 0;
  bool first_ = true;
};

// Run-length segments of a token sequence: (token, length).
std::vector<std::pair<int, int>> Segments(const std::vector<int>& tokens);
// The same with flicker merged: a run shorter than `min_duration` frames (a
// frame or two between neighbouring codes) joins the segment before it.
std::vector<std::pair<int, int>> SegmentsWithoutFlicker(const std::vector<int>& tokens,
                                                        int min_duration);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_TOKENS_TOKEN_SOURCE_H_
