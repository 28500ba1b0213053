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

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_UTIL_FILE_H_
