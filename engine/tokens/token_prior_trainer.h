// Trains the token prior on the token sequences of the training clips.
#ifndef UNDRIVEN_ENGINE_TOKENS_TOKEN_PRIOR_TRAINER_H_
#define UNDRIVEN_ENGINE_TOKENS_TOKEN_PRIOR_TRAINER_H_

#include <cstdint>
#include <vector>

#include "engine/tokens/token_prior.h"

namespace undriven {

struct TokenPriorTrainOptions {
  int epochs = 30;
  int batch = 256;
  float lr = 1e-3f;
  uint64_t seed = 1;
  int min_duration = 4;  // shorter runs are flicker between neighbouring codes, not segments
};

// Trains a prior on token sequences (one per clip). Returns the final
// training cross-entropy (nats) and fills `prior`.
double TrainTokenPrior(const std::vector<std::vector<int>>& sequences,
                       const TokenPriorTrainOptions& options, TokenPrior* prior);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_TOKENS_TOKEN_PRIOR_TRAINER_H_
