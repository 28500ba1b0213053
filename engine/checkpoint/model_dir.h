// Versioned model folders: <root>/<model>/<version>/model.ckpt, where
// <version> is a positive integer (TensorFlow Serving's layout). Folders whose
// name is not a number are ignored, so a version being written under a
// temporary name is never seen.
//
// PublishVersion writes the checkpoint into <root>/<model>/.tmp-<version>-<pid>/,
// fsyncs the file and folder, then renames the folder to <version> and fsyncs
// the parent: a reader sees either no version or the whole one.
#ifndef UNDRIVEN_ENGINE_CHECKPOINT_MODEL_DIR_H_
#define UNDRIVEN_ENGINE_CHECKPOINT_MODEL_DIR_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "engine/checkpoint/checkpoint.h"

namespace undriven {

inline constexpr char kCheckpointFileName[] = "model.ckpt";

std::string VersionPath(const std::string& root, const std::string& model, int64_t version);

// Versions under <root>/<model> that hold a checkpoint file, ascending.
// A missing model folder is an empty list.
std::vector<int64_t> ListVersions(const std::string& root, const std::string& model);

// Publishes `ckpt` as `version` (0 = one past the newest). Fails with
// AlreadyExists if that version is there. Returns the version written.
absl::StatusOr<int64_t> PublishVersion(const std::string& root, const std::string& model,
                                       int64_t version, const Checkpoint& ckpt);

// Removes publish folders (<root>/<model>/.tmp-*) last written more than
// `max_age` ago: a trainer that died mid-publish left them. Returns how many.
int RemoveStaleTemporaries(const std::string& root, const std::string& model,
                           absl::Duration max_age);

// Reads the newest version. NotFound if there is none.
struct LoadedCheckpoint {
  int64_t version = 0;
  std::string path;
  Checkpoint checkpoint;
};
absl::StatusOr<LoadedCheckpoint> ReadLatestVersion(const std::string& root,
                                                   const std::string& model);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_CHECKPOINT_MODEL_DIR_H_
