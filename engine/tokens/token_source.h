// High-level policies (paper sec. 4.3): where the tokens come from.
//
// A TokenSource yields the token for each next frame. Three kinds:
//   RandomTokens         a uniformly random token every `clip` frames
//   AutoregressiveTokens a token prior over the last segment tokens, top-k sampled,
//                        each segment lasting a duration drawn from the data's
//   ScriptedTokens       (token, frames) pairs pushed by a client
//
// Sources own their RNG (seeded), so a session is reproducible from its seed.
// Not thread-safe: one per session.
#ifndef UNDRIVEN_ENGINE_TOKENS_TOKEN_SOURCE_H_
#define UNDRIVEN_ENGINE_TOKENS_TOKEN_SOURCE_H_

#include <cstdint>
#include <deque>
#include <memory>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "engine/checkpoint/checkpoint.h"
#include "engine/nn/mlp.h"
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

// The token prior: p(q_next | last L segment tokens), an MLP over their
// one-hot codes, plus the distribution of segment durations in the data.
class TokenPrior {
 public:
  // rng null: zero weights, for a prior about to be loaded.
  TokenPrior(int codebook_size, int context, int hidden, Rng* rng);

  static absl::StatusOr<std::shared_ptr<const TokenPrior>> FromCheckpoint(const Checkpoint& ckpt);
  void SaveTo(Checkpoint* ckpt) const;

  int codebook_size() const { return k_; }
  int context() const { return context_; }
  Mlp& net() { return net_; }
  const Mlp& net() const { return net_; }
  std::vector<int>& durations() { return durations_; }
  const std::vector<int>& durations() const { return durations_; }

  // One-hot input (K*L x 1) of a history (most recent last; shorter is padded by repeating).
  void Encode(const std::deque<int>& history, Eigen::Ref<Eigen::VectorXf> out) const;
  // Samples the next token from the top-k logits.
  int Sample(const std::deque<int>& history, int top_k, Rng* rng) const;
  int SampleDuration(Rng* rng) const;
  // How often each token occurs in the training frames (K values summing to 1).
  std::vector<double>& unigram() { return unigram_; }
  const std::vector<double>& unigram() const { return unigram_; }

 private:
  int k_, context_;
  Mlp net_;
  std::vector<int> durations_;  // observed segment lengths (frames)
  std::vector<double> unigram_;  // token frequencies in the training frames
};

class AutoregressiveTokens : public TokenSource {
 public:
  AutoregressiveTokens(std::shared_ptr<const TokenPrior> prior, int top_k, int first_token, uint64_t seed);
  int Next() override;
  bool AtBoundary() const override { return left_ == 0; }

 private:
  std::shared_ptr<const TokenPrior> prior_;
  int top_k_;
  Rng rng_;
  std::deque<int> history_;
  int token_, left_ = 0;
  bool first_ = true;
};

// Run-length segments of a token sequence: (token, length).
std::vector<std::pair<int, int>> Segments(const std::vector<int>& tokens);

struct TokenPriorTrainOptions {
  int epochs = 30;
  int batch = 256;
  float lr = 1e-3f;
  uint64_t seed = 1;
  int min_duration = 4;  // shorter runs are flicker between neighbouring codes, not segments
};

// Trains a prior on token sequences (one per clip). Returns the final
// training cross-entropy (nats) and fills `prior`.
double TrainTokenPrior(const std::vector<std::vector<int>>& sequences, const TokenPriorTrainOptions& options,
                       TokenPrior* prior);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_TOKENS_TOKEN_SOURCE_H_
