// Datasets of feature clips: loading folders of recordings, normalisation,
// the train/test split and window sampling.
//
//   absl::StatusOr<Dataset> ds = LoadDataset({.kind = MotionKind::kFace,
//                                             .paths = {"../shared/data/face"}});
//   Split split = SplitByFile(ds->clips, /*test_fraction=*/0.2, /*seed=*/1);
//   NormStats stats = NormStats::Fit(split.train);
#ifndef UNDRIVEN_ENGINE_DATA_DATASET_H_
#define UNDRIVEN_ENGINE_DATA_DATASET_H_

#include <cstdint>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "Eigen/Core"
#include "absl/status/statusor.h"
#include "engine/data/motion.h"
#include "engine/util/random.h"

namespace undriven {

struct LoadOptions {
  MotionKind kind = MotionKind::kFace;
  // Files or folders; folders are searched recursively for *.bvh (body) or
  // *.csv (face). Files are taken in sorted path order.
  std::vector<std::string> paths;
  double fps = 30;          // every clip is resampled to this rate
  std::string motion_root;  // body only; empty = detect from the first file
  int min_frames = 2;       // shorter clips are skipped (and counted)
};

struct Dataset {
  FeatureSpec spec;
  std::vector<MotionClip> clips;
  int lost_rows = 0;      // face rows skipped because tracking was lost
  int skipped_clips = 0;  // clips shorter than min_frames

  int64_t TotalFrames() const;
};

// Loads every file. Any malformed file fails the whole load with its error
// (which names the file and line): a dataset is never silently partial.
// Clips carry their labels (labels.h): a body take's from the JSON beside it,
// a face take's emotion from its file name.
absl::StatusOr<Dataset> LoadDataset(const LoadOptions& options);

// Per-channel mean and standard deviation. Channels whose deviation is below
// kMinStd (constant channels) get std = 1, so they normalise to 0 instead of
// dividing by zero; `constant` marks them. `min_std` > 0 floors every other
// channel's deviation: a channel that barely moves in the training data (a
// toe's rotation, std 3e-5) would otherwise weigh as much as an arm's in
// every loss, and its smallest change on an unseen take read as 30 sigma.
struct NormStats {
  static constexpr float kMinStd = 1e-5f;

  Eigen::VectorXf mean;
  Eigen::VectorXf std;
  std::vector<bool> constant;

  static NormStats Fit(const std::vector<MotionClip>& clips, double min_std = 0);
  void Normalize(Eigen::MatrixXf* frames) const;
  void Denormalize(Eigen::MatrixXf* frames) const;
  int dim() const { return static_cast<int>(mean.size()); }
};

struct Split {
  std::vector<MotionClip> train;
  std::vector<MotionClip> test;
};

// A clip made of two takes is named "<take>" kPairedTakeSeparator "<other>"
// (head_pose.h: a face take's frames with a body take's head motion); it
// belongs to its first take. A mirror image (mirror.h) is named
// "<source>" kMirroredMarker and belongs to its source's take.
inline constexpr char kPairedTakeSeparator[] = "+head:";
inline constexpr char kMirroredMarker[] = "+mirrored";
std::string_view TakeOfSource(std::string_view source);

// Deterministic split by file (take): the takes (TakeOfSource of the clips'
// sources) are ordered by name, shuffled with `seed`, and the first
// ceil(test_fraction * n) go to test (at least one of each when n >= 2).
// Every clip of a take lands on one side, so a split of face clips paired
// with head motion holds whole face takes out.
Split SplitByFile(const std::vector<MotionClip>& clips, double test_fraction, uint64_t seed);

// K-fold cross-validation by file (take): the same order and shuffle, take i
// in fold i % folds; fold `fold` (0-based) is the test side. Every take is in
// exactly one test fold across the K splits. Needs 2 <= folds <= takes.
Split SplitByFold(const std::vector<MotionClip>& clips, int folds, int fold, uint64_t seed);

// All windows of `length` consecutive frames that lie inside one clip.
class WindowSampler {
 public:
  // `clips` must outlive the sampler.
  WindowSampler(const std::vector<MotionClip>* clips, int length);

  int64_t num_windows() const { return static_cast<int64_t>(starts_.size()); }
  int length() const { return length_; }
  // The i-th window as (clip index, first frame).
  std::pair<int, int> Window(int64_t i) const { return starts_[i]; }
  // A window, every window equally likely; or, after SetClipWeights, a
  // window of clip c with probability proportional to weight[c] x its
  // windows (the clip's windows equally likely among themselves).
  std::pair<int, int> Sample(Rng* rng) const;
  // Per-clip weights (one per clip, >= 0, not all of the windowed clips 0).
  // Empty: back to every window equally likely.
  void SetClipWeights(const std::vector<double>& weight);
  // Copies a window's frames (d x length) into `out`.
  void Copy(std::pair<int, int> w, Eigen::Ref<Eigen::MatrixXf> out) const;

 private:
  const std::vector<MotionClip>* clips_;
  int length_;
  std::vector<std::pair<int, int>> starts_;
  // With clip weights: per clip, its first window in starts_, its window
  // count, and the running total of weight x windows up to and with it.
  std::vector<int64_t> clip_first_, clip_windows_;
  std::vector<double> cumulative_;
};

// Per-clip weights that balance actions: a clip's weight is its action's
// share of the clips' frames to the power -`power` (clips without an action
// are one group of their own). 0: every frame alike (all weights 1); 1:
// every action gets the same share of sampled windows. A rare, fast action
// (a dash: 1 % of the frames) is otherwise seldom what a trainer sees.
std::vector<double> ActionBalanceWeights(const std::vector<MotionClip>& clips, double power);

// Concatenates clips' frames into one d x N matrix (frame order kept).
Eigen::MatrixXf ConcatFrames(const std::vector<MotionClip>& clips);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_DATA_DATASET_H_
