// What undriven-train's stages share (engine/tools/train_stages.h): the
// progress lines, the base version a stage starts from, publishing, and
// model selection's held-out training takes.
#ifndef UNDRIVEN_ENGINE_TOOLS_STAGE_UTIL_H_
#define UNDRIVEN_ENGINE_TOOLS_STAGE_UTIL_H_

#include <chrono>
#include <cstddef>
#include <string>
#include <vector>

#include "absl/base/attributes.h"
#include "absl/status/statusor.h"
#include "engine/checkpoint/model_dir.h"
#include "engine/tools/load_data.h"
#include "engine/tools/train_stages.h"

namespace undriven {

// One progress line (or several) to stdout, whole: lines of candidates
// training on other threads do not interleave with it. Each starts with this
// thread's prefix (SetSayPrefix).
ABSL_PRINTF_ATTRIBUTE(1, 2) void Say(const char* format, ...);
// The candidate a thread trains for (`all --candidates`): "[c<N>] ", so that
// two candidates training at once can be told apart; "" for none.
void SetSayPrefix(std::string prefix);

// The training takes that model selection holds out (`--select_fraction`):
// the policy stage selects its checkpoint on them and `all --candidates` its
// candidate.
Split SelectionSplit(const std::vector<MotionClip>& train, double fraction);
size_t CountTakes(const std::vector<MotionClip>& clips);
double SecondsSince(std::chrono::steady_clock::time_point t0);
void RecordFlags(const StageCommon& c, const std::string& prefix, Checkpoint* ckpt);
// Publishes the next version of <out>/<name>, saying where.
absl::Status Publish(const std::string& out, const std::string& name, const Checkpoint& ckpt);

// The newest version of <out>/<model> and its training split, normalised
// with the checkpoint's statistics.
struct Base {
  LoadedCheckpoint loaded;
  LoadedSplit data;
};

absl::StatusOr<Base> LoadBase(const StageCommon& c);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_TOOLS_STAGE_UTIL_H_
