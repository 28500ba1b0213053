// Whole-file I/O with absl::Status errors that name the path.
#ifndef UNDRIVEN_ENGINE_UTIL_FILE_H_
#define UNDRIVEN_ENGINE_UTIL_FILE_H_

#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace undriven {

absl::StatusOr<std::string> ReadFile(const std::string& path);

// Writes `contents` to `path` so that a reader sees either the old file or the
// whole new one: writes `path.tmp.<pid>`, fsyncs it, renames it over `path`
// and fsyncs the folder.
absl::Status WriteFileAtomic(const std::string& path, absl::string_view contents);

// Writes a file and fsyncs it (no rename).
absl::Status WriteFileSynced(const std::string& path, absl::string_view contents);

// fsync on a folder, so a rename inside it is durable.
absl::Status SyncDir(const std::string& dir);

// Fault injection for tests of the durability paths: while set, every fsync
// (of a file or a folder) first calls `hook(path)` and fails with its status
// if that is not OK, as a full or failing disk would. Not thread-safe against
// concurrent syncs; set it before and clear it (nullptr) after the code under
// test runs.
using SyncFaultHook = absl::Status (*)(const std::string& path);
void SetSyncFaultHookForTesting(SyncFaultHook hook);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_UTIL_FILE_H_
