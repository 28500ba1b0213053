// Shared by the tools: where the data lives and how it is split.
#ifndef UNDRIVEN_ENGINE_TOOLS_LOAD_DATA_H_
#define UNDRIVEN_ENGINE_TOOLS_LOAD_DATA_H_

#include <string>

#include "absl/status/statusor.h"
#include "engine/data/dataset.h"

namespace undriven {

// The data root: `flag` if set, else $UNDRIVEN_DATA, else ../shared/data.
std::string DataRoot(const std::string& flag);

struct DataSplitOptions {
  MotionKind kind = MotionKind::kFace;
  std::string data_root;
  double fps = 30;
  double test_fraction = 0.2;
  uint64_t split_seed = 1;
  // Faces: head channels from the body mocap (head_pose.h), each split's
  // faces paired with the same split of the body takes (split the same way).
  bool head_from_body = false;
  // Faces: head motion alone (implies head_from_body): the same paired clips
  // with only HeadYaw/HeadPitch/HeadRoll kept (KeepHeadChannels).
  bool head_only = false;
  // K-fold cross-validation by file (take): folds >= 2 makes fold `fold`
  // (0-based) the test side instead of test_fraction (SplitByFold). With
  // head_from_body the body clips are split into the same number of folds.
  int folds = 0;
  int fold = 0;
  // Adds the mirror image (mirror.h) of every training clip to the training
  // side, after the split (the test side is never mirrored).
  bool mirror = false;
};

// InvalidArgument naming the problem when folds/fold are inconsistent.
absl::Status CheckFolds(const DataSplitOptions& options);

struct LoadedSplit {
  Dataset dataset;  // spec and counts; clips moved into the split
  Split split;
};

// Loads <root>/body (BVH) or <root>/face (Live Link CSV) and splits it by file.
absl::StatusOr<LoadedSplit> LoadAndSplit(const DataSplitOptions& options);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_TOOLS_LOAD_DATA_H_
