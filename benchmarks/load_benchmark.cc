// What a hot reload costs, stage by stage, on the shipped default models
// (models/face, models/body): the time the checkpoint-loading thread takes from
// a core the frames share (RESULTS §3.4).
//
// BM_ReadFile/<kind>:        read the checkpoint file's bytes.
// BM_Crc32/<kind>:           the payload checksum.
// BM_Decode/<kind>:          DecodeCheckpoint (checks + parse) of bytes in memory.
// BM_PolicyFromCheckpoint:   the VQ-VAE and low-level policy from a decoded
//                            checkpoint, the inference kernel's weights packed.
// BM_LoadServable/<kind>:    all of it, as ModelManager does on a new version:
//                            LoadMotionModel(path).
// Counter MB/s: the checkpoint file's bytes over the stage's time.
//
//   build/benchmarks/load_benchmark
#include <memory>
#include <string>

#include "benchmark/benchmark.h"
#include "engine/checkpoint/checkpoint.h"
#include "engine/checkpoint/model_dir.h"
#include "engine/model/motion_model.h"
#include "engine/policy/policy.h"
#include "engine/util/crc32.h"
#include "engine/util/file.h"

namespace undriven {
namespace {

std::string PathOf(const std::string& kind) {
  std::vector<int64_t> v = ListVersions(UNDRIVEN_MODELS_DIR, kind);
  if (v.empty()) return "";
  return VersionPath(UNDRIVEN_MODELS_DIR, kind, v.back()) + "/" + kCheckpointFileName;
}

void Bytes(benchmark::State& state, size_t n) {
  state.counters["MB/s"] = benchmark::Counter(static_cast<double>(n) * 1e-6,
                                              benchmark::Counter::kIsIterationInvariantRate);
}

void BM_ReadFile(benchmark::State& state, const std::string& kind) {
  const std::string path = PathOf(kind);
  size_t n = 0;
  for (auto _ : state) {
    absl::StatusOr<std::string> b = ReadFile(path);
    if (!b.ok()) return state.SkipWithError(std::string(b.status().message()).c_str());
    n = b->size();
    benchmark::DoNotOptimize(b->data());
  }
  Bytes(state, n);
}

void BM_Crc32(benchmark::State& state, const std::string& kind) {
  absl::StatusOr<std::string> b = ReadFile(PathOf(kind));
  if (!b.ok()) return state.SkipWithError(std::string(b.status().message()).c_str());
  for (auto _ : state)
    benchmark::DoNotOptimize(Crc32(absl::string_view(*b).substr(kCheckpointHeaderSize)));
  Bytes(state, b->size());
}

void BM_Decode(benchmark::State& state, const std::string& kind) {
  absl::StatusOr<std::string> b = ReadFile(PathOf(kind));
  if (!b.ok()) return state.SkipWithError(std::string(b.status().message()).c_str());
  for (auto _ : state) {
    absl::StatusOr<Checkpoint> c = DecodeCheckpoint(*b, kind);
    if (!c.ok()) return state.SkipWithError(std::string(c.status().message()).c_str());
    benchmark::DoNotOptimize(c->tensors.size());
  }
  Bytes(state, b->size());
}

void BM_PolicyFromCheckpoint(benchmark::State& state, const std::string& kind) {
  absl::StatusOr<Checkpoint> c = ReadCheckpointFile(PathOf(kind));
  if (!c.ok()) return state.SkipWithError(std::string(c.status().message()).c_str());
  for (auto _ : state) {
    absl::StatusOr<std::shared_ptr<const LowLevelPolicy>> p = LowLevelPolicy::FromCheckpoint(*c);
    if (!p.ok()) return state.SkipWithError(std::string(p.status().message()).c_str());
    benchmark::DoNotOptimize(p->get());
  }
}

void BM_LoadServable(benchmark::State& state, const std::string& kind) {
  const std::string path = PathOf(kind);
  size_t n = 0;
  for (auto _ : state) {
    absl::StatusOr<std::shared_ptr<const MotionModel>> m =
        LoadMotionModel(path, {.require_policy = true});
    if (!m.ok()) return state.SkipWithError(std::string(m.status().message()).c_str());
    benchmark::DoNotOptimize(m->get());
    n = static_cast<size_t>(state.iterations());
  }
  absl::StatusOr<std::string> b = ReadFile(path);
  Bytes(state, b.ok() ? b->size() : 0);
  (void)n;
}

#define UNDRIVEN_LOAD_BENCH(fn)                                                    \
  BENCHMARK_CAPTURE(fn, face, std::string("face"))->Unit(benchmark::kMillisecond); \
  BENCHMARK_CAPTURE(fn, body, std::string("body"))->Unit(benchmark::kMillisecond)

UNDRIVEN_LOAD_BENCH(BM_ReadFile);
UNDRIVEN_LOAD_BENCH(BM_Crc32);
UNDRIVEN_LOAD_BENCH(BM_Decode);
UNDRIVEN_LOAD_BENCH(BM_PolicyFromCheckpoint);
UNDRIVEN_LOAD_BENCH(BM_LoadServable);

}  // namespace
}  // namespace undriven

BENCHMARK_MAIN();
