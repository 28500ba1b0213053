// A policy's quality on held-out data, as the trainer records it in the
// checkpoint and the server compares versions by it before one goes live:
// free-running rollouts from the test clips' start windows under uniformly
// random tokens, scored FD-5 + velocity FD-5 against the test clips in a PCA
// space fitted on them (normalised units). Deterministic for a seed; lower is
// better; comparable between versions evaluated on the same clips.
#ifndef UNDRIVEN_ENGINE_POLICY_HELDOUT_SCORE_H_
#define UNDRIVEN_ENGINE_POLICY_HELDOUT_SCORE_H_

#include <vector>

#include "absl/status/statusor.h"
#include "engine/checkpoint/checkpoint.h"
#include "engine/data/dataset.h"
#include "engine/policy/policy.h"

namespace undriven {

struct HeldOutScore {
  double fd5 = 0, vel_fd5 = 0;
  double score() const { return fd5 + vel_fd5; }
};

struct HeldOutOptions {
  int seqs = 8;
  int length = 1000;
  int clip = 20;
  bool standardize = false;  // standardise before PCA (bodies)
  uint64_t seed = 1;
};

// `test`: normalised clips; FailedPrecondition if none is longer than the window.
absl::StatusOr<HeldOutScore> ScoreOnHeldOut(const LowLevelPolicy& policy,
                                            const std::vector<MotionClip>& test,
                                            const HeldOutOptions& options = {});

// The checkpoint's recorded score ("eval.heldout.score"), if any.
absl::StatusOr<double> RecordedHeldOutScore(const Checkpoint& ckpt);
void RecordHeldOutScore(const HeldOutScore& s, Checkpoint* ckpt);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_POLICY_HELDOUT_SCORE_H_
