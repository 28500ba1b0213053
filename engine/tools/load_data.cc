#include "engine/tools/load_data.h"

#include <cstdlib>

namespace undriven {

std::string DataRoot(const std::string& flag) {
  if (!flag.empty()) return flag;
  if (const char* env = std::getenv("UNDRIVEN_DATA"); env != nullptr && *env) return env;
  return "../shared/data";
}

absl::StatusOr<LoadedSplit> LoadAndSplit(const DataSplitOptions& options) {
  LoadOptions lo;
  lo.kind = options.kind;
  lo.fps = options.fps;
  lo.paths = {options.data_root + (options.kind == MotionKind::kBody ? "/body" : "/face")};
  lo.min_frames = 20;
  absl::StatusOr<Dataset> ds = LoadDataset(lo);
  if (!ds.ok()) return ds.status();
  LoadedSplit out;
  out.split = SplitByFile(ds->clips, options.test_fraction, options.split_seed);
  out.dataset = *std::move(ds);
  out.dataset.clips.clear();
  return out;
}

}  // namespace undriven
