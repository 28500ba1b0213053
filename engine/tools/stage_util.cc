#include "engine/tools/stage_util.h"

#include <algorithm>
#include <chrono>
#include <cstdarg>
#include <cstdio>
#include <mutex>
#include <set>
#include <string_view>

#include "absl/strings/str_cat.h"
#include "engine/checkpoint/checkpoint.h"
#include "engine/checkpoint/model_dir.h"

namespace undriven {
namespace {

// The candidate a thread trains for (`all --candidates`): its progress lines
// start with "[c<N>] " so that two candidates training at once can be told
// apart.
thread_local std::string line_prefix;

}  // namespace

void Say(const char* format, ...) {
  std::va_list args, again;
  va_start(args, format);
  va_copy(again, args);
  char buf[512];
  const int n = std::vsnprintf(buf, sizeof(buf), format, args);
  va_end(args);
  std::string text = line_prefix;
  if (n >= static_cast<int>(sizeof(buf))) {  // a long line: formatted again, whole
    const size_t at = text.size();
    text.resize(at + n + 1);
    std::vsnprintf(text.data() + at, n + 1, format, again);
    text.resize(at + n);
  } else if (n > 0) {
    text.append(buf, n);
  }
  va_end(again);
  static std::mutex* mu = new std::mutex;
  std::lock_guard<std::mutex> lock(*mu);
  std::fputs(text.c_str(), stdout);
  std::fflush(stdout);
}

void SetSayPrefix(std::string prefix) { line_prefix = std::move(prefix); }

Split SelectionSplit(const std::vector<MotionClip>& train, double fraction) {
  return SplitByFile(train, fraction, 7919);
}

size_t CountTakes(const std::vector<MotionClip>& clips) {
  std::set<std::string_view> takes;
  for (const MotionClip& c : clips) takes.insert(TakeOfSource(c.source));
  return takes.size();
}

double SecondsSince(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

void RecordFlags(const StageCommon& c, const std::string& prefix, Checkpoint* ckpt) {
  for (const auto& [k, v] : c.flags) ckpt->config[prefix + k] = v;
}

absl::Status Publish(const std::string& out, const std::string& name, const Checkpoint& ckpt) {
  absl::StatusOr<int64_t> v = PublishVersion(out, name, 0, ckpt);
  if (!v.ok()) return v.status();
  Say("published %s\n", VersionPath(out, name, *v).c_str());
  return absl::OkStatus();
}

absl::StatusOr<Base> LoadBase(const StageCommon& c) {
  Base b;
  absl::StatusOr<LoadedCheckpoint> l = ReadLatestVersion(c.out, c.model);
  if (!l.ok()) return l.status();
  b.loaded = *std::move(l);
  const Checkpoint& ck = b.loaded.checkpoint;
  DataSplitOptions dopt;
  dopt.kind = ck.spec.kind;
  dopt.data_root = c.data_root;
  absl::StatusOr<double> fps = ck.GetDouble("data.fps"), tf = ck.GetDouble("data.test_fraction");
  absl::StatusOr<int64_t> ss = ck.GetInt("data.split_seed");
  if (!fps.ok() || !tf.ok() || !ss.ok()) {
    return absl::InvalidArgumentError("base checkpoint lacks its data.* split settings");
  }
  dopt.fps = *fps;
  dopt.test_fraction = *tf;
  dopt.split_seed = static_cast<uint64_t>(*ss);
  dopt.head_from_body =
      ck.config.count("data.head_from_body") && ck.config.at("data.head_from_body") == "1";
  dopt.head_only = ck.config.count("data.head_only") && ck.config.at("data.head_only") == "1";
  dopt.mirror = ck.config.count("data.mirror") && ck.config.at("data.mirror") == "1";
  if (absl::StatusOr<int64_t> f = ck.GetInt("data.folds"); f.ok()) {
    dopt.folds = static_cast<int>(*f);
    absl::StatusOr<int64_t> k = ck.GetInt("data.fold");
    if (!k.ok())
      return absl::InvalidArgumentError("base checkpoint has data.folds but no data.fold");
    dopt.fold = static_cast<int>(*k);
  }
  absl::StatusOr<LoadedSplit> d = LoadAndSplit(dopt);
  if (!d.ok()) return d.status();
  b.data = *std::move(d);
  if (b.data.dataset.spec.names != ck.spec.names) {
    return absl::InvalidArgumentError("the data's features differ from the checkpoint's");
  }
  for (auto* clips : {&b.data.split.train, &b.data.split.test}) {
    for (MotionClip& m : *clips) ck.norm.Normalize(&m.frames);
  }
  return b;
}

}  // namespace undriven
