// The token prior of the autoregressive high-level policy (paper sec. 4.3):
// p(q_next | last L segment tokens) as an MLP over their one-hot codes, the
// distribution of segment durations in the data, and how often the data uses
// each token. Immutable once trained or loaded; Sample takes the caller's RNG.
#ifndef UNDRIVEN_ENGINE_TOKENS_TOKEN_PRIOR_H_
#define UNDRIVEN_ENGINE_TOKENS_TOKEN_PRIOR_H_

#include <deque>
#include <memory>
#include <vector>

#include "absl/status/statusor.h"
#include "engine/checkpoint/checkpoint.h"
#include "engine/nn/mlp.h"
#include "engine/util/random.h"

namespace undriven {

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
  // Samples the next token from the top-k logits, divided by `temperature`
  // (> 0; above 1 flattens the prior towards uniform among the k).
  int Sample(const std::deque<int>& history, int top_k, double temperature, Rng* rng) const;
  int SampleDuration(Rng* rng) const;
  // How often each token occurs in the training frames (K values summing to 1).
  std::vector<double>& unigram() { return unigram_; }
  const std::vector<double>& unigram() const { return unigram_; }

 private:
  // The token in context slot `slot` of Encode's input (-1: no history).
  int SlotToken(const std::deque<int>& history, int slot) const;

  int k_, context_;
  Mlp net_;
  std::vector<int> durations_;   // observed segment lengths (frames)
  std::vector<double> unigram_;  // token frequencies in the training frames
};

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_TOKENS_TOKEN_PRIOR_H_
