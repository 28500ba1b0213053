// `undriven-eval --labels`: how well a model plays what it is asked for by
// name, measured on held-out takes (engine/metrics/recogniser.h):
//   - a recogniser trained on the held-out takes' windows names their action
//     and style (cross-validated by take: its accuracy on real clips), then
//     the clips generated for each requested label;
//   - per label, FD-5 against that label's held-out clips beside SRandom-5
//     drawn from its training clips;
//   - the unlabelled default: joint spread per group against the data's,
//     FD-5, and how often consecutive windows are recognised as one action;
//   - the jump where a pushed action starts, against the normal
//     frame-to-frame p99.
#ifndef UNDRIVEN_ENGINE_TOOLS_EVAL_LABELS_H_
#define UNDRIVEN_ENGINE_TOOLS_EVAL_LABELS_H_

#include <cstdint>
#include <optional>
#include <vector>

#include "absl/status/status.h"
#include "engine/model/motion_model.h"
#include "engine/model/output_stage.h"
#include "engine/tools/load_data.h"

namespace undriven {

struct LabelReportOptions {
  int seqs = 8;             // generated sequences per label
  int length = 600;         // frames each
  int window = 60;          // recogniser window (frames)
  int spread_window = 120;  // joint spread window (4 s at 30 fps)
  int pca = 20, clusters = 100, max_clips = 20000;
  double jump = 0;                     // clips tokens' jump probability
  std::optional<double> stay;          // the idle's ClipTokenOptions::stay; unset: as served
  std::optional<double> speed_spread;  // every clips source's; unset: as served
  uint64_t seed = 1;
  bool jump_only = false;                 // only the pushed-action part
  bool root_speed_only = false;           // bodies: only the root speed per action
  bool default_only = false;              // only the unlabelled default's table
  std::optional<RootMotion> root_motion;  // the streamed body's; unset: as served
  // The pushed-action part: bridges of these many tokens (0: straight in),
  // `bridge_frames` frames each.
  std::vector<int> bridges = {0, 3};
  int bridge_frames = 4;
  // > 0: a pushed take is entered at its segment nearest the character's
  // token among the first `entry_fraction` of its segments (ClipTokens::EnterNear).
  std::vector<double> entries = {0};
};

absl::Status PrintLabelReport(const LabelReportOptions& options, const MotionModel& model,
                              const LoadedSplit& data);

// One model of a K-fold run by take and the split it was trained on.
struct LabelFold {
  const MotionModel* model = nullptr;
  const LoadedSplit* data = nullptr;
};

// The per-label tables pooled over folds (`undriven-eval --labels
// --fold_models=...`): each fold's model generates each label it can play
// and its own held-out takes train the recogniser that names them (never a
// take that model learned from); recognised windows are summed over folds,
// and FD-5 / SRandom-5 are measured once per label on the union of the
// folds' generated clips against the union of the folds' held-out clips of
// the label (every take once when the folds cover the data), in the PCA
// space of all the folds' held-out takes. A label then has its clips from
// every fold instead of one split's handful.
absl::Status PrintPooledLabelReport(const LabelReportOptions& options,
                                    const std::vector<LabelFold>& folds);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_TOOLS_EVAL_LABELS_H_
