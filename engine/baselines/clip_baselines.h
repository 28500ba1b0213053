// The clip baselines of the paper's Table 1: sequences made of real clips.
//
// Random-T: random real T-frame clips, concatenated.
// SRandom-T: the same, with each seam smoothed: the first floor(T/2) frames of
//   every clip after the first are replaced by a linear interpolation from the
//   previous clip's last frame to the clip's frame floor(T/2).
// Whole takes: real clips played whole one after another, each drawn with
//   probability proportional to its length, the first from a random frame —
//   what the retrieval high-level policy (tokens/label_library.h) plays, in
//   real frames instead of tokens: the floor of any model that replays the
//   takes' token sequences, however well it decodes them. With `stay` > 0,
//   at a take's end the next is drawn from the takes of the same action
//   with that chance (ClipTokenOptions::stay).
// GT split: the reference (test) clips split in two halves by file.
#ifndef UNDRIVEN_ENGINE_BASELINES_CLIP_BASELINES_H_
#define UNDRIVEN_ENGINE_BASELINES_CLIP_BASELINES_H_

#include <vector>

#include "Eigen/Core"
#include "engine/data/dataset.h"
#include "engine/util/random.h"

namespace undriven {

// A sequence of `length` frames from random T-frame windows of `clips`.
// REQUIRES: some clip has at least T frames.
// `by_take`: each clip is drawn from a take (clip) chosen uniformly, then a
// window uniform within it; otherwise a window uniform over all frames (long
// takes weigh more).
Eigen::MatrixXd RandomClipSequence(const std::vector<MotionClip>& clips, int T, int length,
                                   bool smooth_seams, Rng* rng, bool by_take = false);

// `length` frames of whole clips (see the top of this file). REQUIRES: a
// clip with frames.
Eigen::MatrixXd WholeTakeSequence(const std::vector<MotionClip>& clips, int length, Rng* rng,
                                  double stay = 0);

// Splits clips into two halves by file (alternating in source order).
void SplitInHalves(const std::vector<MotionClip>& clips, std::vector<MotionClip>* a,
                   std::vector<MotionClip>* b);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_BASELINES_CLIP_BASELINES_H_
