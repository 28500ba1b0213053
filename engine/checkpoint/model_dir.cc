#include "engine/checkpoint/model_dir.h"

#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <system_error>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "engine/util/file.h"

namespace undriven {
namespace {
namespace fs = std::filesystem;
}  // namespace

std::string VersionPath(const std::string& root, const std::string& model, int64_t version) {
  return absl::StrCat(root, "/", model, "/", version);
}

std::vector<int64_t> ListVersions(const std::string& root, const std::string& model) {
  std::vector<int64_t> versions;
  std::error_code ec;
  fs::path dir = fs::path(root) / model;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    int64_t v;
    std::string name = it->path().filename().string();
    if (!it->is_directory(ec) || name.empty() ||
        !std::all_of(name.begin(), name.end(), ::isdigit) || !absl::SimpleAtoi(name, &v) ||
        v <= 0) {
      continue;
    }
    if (fs::is_regular_file(it->path() / kCheckpointFileName, ec)) versions.push_back(v);
  }
  std::sort(versions.begin(), versions.end());
  return versions;
}

absl::StatusOr<int64_t> PublishVersion(const std::string& root, const std::string& model,
                                       int64_t version, const Checkpoint& ckpt) {
  std::error_code ec;
  fs::path model_dir = fs::path(root) / model;
  fs::create_directories(model_dir, ec);
  if (ec)
    return absl::InternalError(
        absl::StrCat("cannot create ", model_dir.string(), ": ", ec.message()));
  if (version <= 0) {
    std::vector<int64_t> have = ListVersions(root, model);
    version = have.empty() ? 1 : have.back() + 1;
  }
  fs::path final_dir = model_dir / std::to_string(version);
  if (fs::exists(final_dir, ec)) {
    return absl::AlreadyExistsError(absl::StrCat("version ", version, " of ", model,
                                                 " already exists at ", final_dir.string()));
  }
  fs::path tmp = model_dir / absl::StrCat(".tmp-", version, "-", ::getpid());
  fs::remove_all(tmp, ec);
  fs::create_directory(tmp, ec);
  if (ec)
    return absl::InternalError(absl::StrCat("cannot create ", tmp.string(), ": ", ec.message()));
  const std::string file = (tmp / kCheckpointFileName).string();
  if (absl::Status s = WriteFileSynced(file, EncodeCheckpoint(ckpt)); !s.ok()) {
    fs::remove_all(tmp, ec);
    return s;
  }
  if (absl::Status s = SyncDir(tmp.string()); !s.ok()) {
    fs::remove_all(tmp, ec);
    return s;
  }
  fs::rename(tmp, final_dir, ec);
  if (ec) {
    fs::remove_all(tmp, ec);
    return absl::InternalError(
        absl::StrCat("cannot publish ", final_dir.string(), ": ", ec.message()));
  }
  if (absl::Status s = SyncDir(model_dir.string()); !s.ok()) {
    // Readers see the version already; only its durability across a crash is unsure.
    return absl::DataLossError(absl::StrCat("version ", version, " of ", model, " is live at ",
                                            final_dir.string(), " but syncing ", model_dir.string(),
                                            " failed (it may not survive a crash): ", s.message()));
  }
  return version;
}

int RemoveStaleTemporaries(const std::string& root, const std::string& model,
                           absl::Duration max_age) {
  std::error_code ec;
  const fs::path dir = fs::path(root) / model;
  const auto now = fs::file_time_type::clock::now();
  std::vector<fs::path> stale;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    if (name.rfind(".tmp-", 0) != 0) continue;
    const auto mtime = fs::last_write_time(it->path(), ec);
    if (ec) continue;
    if (now - mtime > std::chrono::microseconds(absl::ToInt64Microseconds(max_age)))
      stale.push_back(it->path());
  }
  int removed = 0;
  for (const fs::path& p : stale) removed += fs::remove_all(p, ec) > 0 && !ec;
  return removed;
}

absl::StatusOr<LoadedCheckpoint> ReadLatestVersion(const std::string& root,
                                                   const std::string& model) {
  std::vector<int64_t> versions = ListVersions(root, model);
  if (versions.empty()) {
    return absl::NotFoundError(absl::StrCat("no version of model '", model, "' under ", root));
  }
  LoadedCheckpoint out;
  out.version = versions.back();
  out.path = (fs::path(VersionPath(root, model, out.version)) / kCheckpointFileName).string();
  absl::StatusOr<Checkpoint> c = ReadCheckpointFile(out.path);
  if (!c.ok()) return c.status();
  out.checkpoint = *std::move(c);
  return out;
}

}  // namespace undriven
