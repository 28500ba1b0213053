// The engine's own rate for a crowd: what undriven-server can make with
// nothing else running (no gRPC, no client), the compute floor of the crowd
// sweep (benchmarks/crowd_sweep.sh).
//
// BM_CrowdTick/<kind>/<characters>/<step_threads>: one engine tick of a crowd
//   of the shipped model (models/<kind>) on a fake clock — every character's
//   token choice, the batched policy step (in cache-sized chunks, split over
//   the stepping threads), the output stage, the frame put into the tick
//   block — then the tick packed into CrowdFrames messages as the stream
//   reactor packs them. Counters: character frames/s (wall time: both
//   threads count once) and us/frame.
//   face_eigen: the same with the Eigen kernel instead of the serving one.
// BM_CrowdPack/<characters>[/uint16]: packing alone (float and 16-bit).
//
//   build/benchmarks/crowd_benchmark --benchmark_counters_tabular=true
#include <cmath>
#include <memory>
#include <string>

#include "absl/synchronization/mutex.h"
#include "benchmark/benchmark.h"
#include "server/model_manager.h"
#include "server/motion_engine.h"

namespace undriven {
namespace {

struct Rig {
  FakeClock clock;
  std::unique_ptr<ModelManager> models;
  std::unique_ptr<MotionEngine> engine;
  std::shared_ptr<Crowd> crowd;
  v1::CrowdFrames msg;
};

std::unique_ptr<Rig> MakeRig(const std::string& kind, int characters, int step_threads,
                             bool quantized, std::string* error,
                             PackedMlp::Kernel kernel = PackedMlp::Kernel::kAuto,
                             LowLevelPolicy::LowRank low_rank = {},
                             PackedMlp::Precision weights = PackedMlp::Precision::kFp32) {
  auto r = std::make_unique<Rig>();
  ModelManagerOptions mo{UNDRIVEN_MODELS_DIR, {kind}};
  mo.kernel = kernel;
  mo.weights = weights;
  mo.low_rank[kind] = low_rank;
  r->models = std::make_unique<ModelManager>(mo, nullptr);
  r->models->LoadNow();
  if (!r->models->Get(kind)) {
    *error = "no shipped model " + kind + " under " UNDRIVEN_MODELS_DIR;
    return nullptr;
  }
  EngineOptions o;
  o.max_crowd_characters = characters;
  o.step_threads = step_threads;
  r->engine = std::make_unique<MotionEngine>(r->models.get(), &r->clock, nullptr, o);
  CrowdOptions co;
  co.defaults.model = kind;
  co.defaults.source = TokenSourceChoice::kRandom;
  co.defaults.seed = 1;
  co.count = characters;
  co.quantized = quantized;
  absl::StatusOr<std::shared_ptr<Crowd>> c = r->engine->CreateCrowd(co);
  if (!c.ok()) {
    *error = std::string(c.status().message());
    return nullptr;
  }
  r->crowd = *c;
  return r;
}

// Takes every committed tick out of the crowd, packed as the reactor does.
void Drain(Rig& r) {
  absl::MutexLock l(&r.crowd->mu());
  while (r.crowd->HasFramesLocked()) {
    r.msg.Clear();
    r.crowd->TakeLocked(&r.msg);
    benchmark::DoNotOptimize(r.msg.values_size());
  }
}

void BM_CrowdTick(benchmark::State& state, const std::string& kind,
                  PackedMlp::Kernel kernel = PackedMlp::Kernel::kAuto,
                  LowLevelPolicy::LowRank low_rank = {},
                  PackedMlp::Precision weights = PackedMlp::Precision::kFp32) {
  const int n = static_cast<int>(state.range(0));
  std::string error;
  std::unique_ptr<Rig> r =
      MakeRig(kind, n, static_cast<int>(state.range(1)), false, &error, kernel, low_rank, weights);
  if (!r) {
    state.SkipWithError(error.c_str());
    return;
  }
  const absl::Duration period = absl::Nanoseconds(std::ceil(1e9 / r->crowd->fps()));
  for (auto _ : state) {
    if (r->engine->Tick() != n) {
      state.SkipWithError("a tick did not step the whole crowd");
      return;
    }
    Drain(*r);
    r->clock.Advance(period);
  }
  state.counters["frames/s"] =
      benchmark::Counter(static_cast<double>(n) * state.iterations(), benchmark::Counter::kIsRate);
  state.counters["us/frame"] =
      benchmark::Counter(static_cast<double>(n) * state.iterations() * 1e-6,
                         benchmark::Counter::kIsRate | benchmark::Counter::kInvert);
}

void BM_CrowdPack(benchmark::State& state) {
  const int n = static_cast<int>(state.range(0));
  std::string error;
  std::unique_ptr<Rig> r = MakeRig("face", n, 1, state.range(1) != 0, &error);
  if (!r) {
    state.SkipWithError(error.c_str());
    return;
  }
  r->engine->Tick();
  // Pack the one committed tick again and again (the ring keeps it).
  for (auto _ : state) {
    {
      absl::MutexLock l(&r->crowd->mu());
      r->msg.Clear();
      while (!r->crowd->TakeLocked(&r->msg)) r->msg.Clear();
    }
    state.PauseTiming();
    r->crowd->CommitTick();  // a block of the ring back in (its values are packed again)
    state.ResumeTiming();
  }
  state.counters["us/frame"] =
      benchmark::Counter(static_cast<double>(n) * state.iterations() * 1e-6,
                         benchmark::Counter::kIsRate | benchmark::Counter::kInvert);
}

BENCHMARK_CAPTURE(BM_CrowdTick, face, std::string("face"))
    ->ArgsProduct({{1000, 10000}, {1, 2}})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
// The same tick with the portable Eigen kernel (the serving kernel's baseline).
BENCHMARK_CAPTURE(BM_CrowdTick, face_eigen, std::string("face"), PackedMlp::Kernel::kEigen)
    ->ArgsProduct({{10000}, {1, 2}})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
// The same tick with a low-rank window (undriven-server --window_rank=64).
BENCHMARK_CAPTURE(BM_CrowdTick, face_rank64, std::string("face"), PackedMlp::Kernel::kAuto,
                  {.window = 64})
    ->ArgsProduct({{10000}, {1, 2}})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK_CAPTURE(BM_CrowdTick, face_rank64h96, std::string("face"), PackedMlp::Kernel::kAuto,
                  {.window = 64, .hidden = 96})
    ->ArgsProduct({{10000}, {1, 2}})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
// 16-bit fixed point (undriven-server --weights=int16), exact and low rank.
BENCHMARK_CAPTURE(BM_CrowdTick, face_int16, std::string("face"), PackedMlp::Kernel::kAuto, {},
                  PackedMlp::Precision::kInt16)
    ->ArgsProduct({{10000}, {1, 2}})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK_CAPTURE(BM_CrowdTick, face_int16_rank64h96, std::string("face"), PackedMlp::Kernel::kAuto,
                  {.window = 64, .hidden = 96}, PackedMlp::Precision::kInt16)
    ->ArgsProduct({{10000}, {1, 2}})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
// Lower ranks (RESULTS 9.8: the face's FD-5 unchanged, 5.5 % fewer token hits).
BENCHMARK_CAPTURE(BM_CrowdTick, face_int16_rank48h64, std::string("face"), PackedMlp::Kernel::kAuto,
                  {.window = 48, .hidden = 64}, PackedMlp::Precision::kInt16)
    ->ArgsProduct({{10000}, {1, 2}})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK_CAPTURE(BM_CrowdTick, body, std::string("body"))
    ->ArgsProduct({{1000}, {1, 2}})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK(BM_CrowdPack)->ArgsProduct({{10000}, {0, 1}})->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace undriven

int main(int argc, char** argv) {
  // As undriven-server runs (server/main.cc): Debian's Abseil checks every
  // Mutex lock for deadlock cycles otherwise (1.9 % of a 10,000-character
  // tick in perf), which the server turns off.
  absl::SetMutexDeadlockDetectionMode(absl::OnDeadlockCycle::kIgnore);
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
