// Per-frame cost of the low-level policy step with the shipped default models
// (models/face, models/body), at serving batch sizes, next to its floor.
//
// BM_PolicyStep/<kind>/<batch>: LowLevelPolicy::Step for `batch` sessions —
//   input assembly (token code, offset, window, noise), the batched MLP, the
//   range guard and the window update: all a session needs per frame.
// BM_Floor/<kind>/<batch>: the bare Eigen matrix products of the same shapes.
// Counters: us/frame and GFLOP/s (2 x multiply-adds of the network).
//
//   build/benchmarks/policy_benchmark --benchmark_counters_tabular=true
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "benchmark/benchmark.h"
#include "engine/checkpoint/model_dir.h"
#include "engine/policy/policy.h"

namespace undriven {
namespace {

std::shared_ptr<const LowLevelPolicy> Load(const std::string& kind) {
  static std::map<std::string, std::shared_ptr<const LowLevelPolicy>>* cache =
      new std::map<std::string, std::shared_ptr<const LowLevelPolicy>>();  // benchmark process only
  auto it = cache->find(kind);
  if (it != cache->end()) return it->second;
  absl::StatusOr<LoadedCheckpoint> c = ReadLatestVersion(UNDRIVEN_MODELS_DIR, kind);
  std::shared_ptr<const LowLevelPolicy> p;
  if (c.ok()) {
    absl::StatusOr<std::shared_ptr<const LowLevelPolicy>> l = LowLevelPolicy::FromCheckpoint(c->checkpoint);
    if (l.ok()) p = *l;
  }
  (*cache)[kind] = p;
  return p;
}

void Counters(benchmark::State& state, double macs, int batch) {
  state.counters["us/frame"] = benchmark::Counter(static_cast<double>(batch) * 1e-6,
                                                  benchmark::Counter::kIsIterationInvariantRate |
                                                      benchmark::Counter::kInvert);
  state.counters["GFLOP/s"] = benchmark::Counter(2.0 * macs * batch * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
}

void BM_PolicyStep(benchmark::State& state, const std::string& kind) {
  std::shared_ptr<const LowLevelPolicy> p = Load(kind);
  if (!p) {
    state.SkipWithError(("no default model at " UNDRIVEN_MODELS_DIR "/" + kind).c_str());
    return;
  }
  const int batch = static_cast<int>(state.range(0));
  std::vector<PolicyState> states;
  for (int i = 0; i < batch; ++i) states.push_back(p->NewState(i, i % p->vqvae().codebook_size(), {}));
  std::vector<PolicyState*> ptrs;
  for (auto& s : states) ptrs.push_back(&s);
  LowLevelPolicy::Workspace ws;
  Eigen::MatrixXf out(p->config().dim, batch);
  p->Step(ptrs, &ws, &out);
  for (auto _ : state) {
    p->Step(ptrs, &ws, &out);
    benchmark::DoNotOptimize(out.data());
    benchmark::ClobberMemory();
  }
  Counters(state, static_cast<double>(p->net().MacsPerSample()), batch);
}

void BM_Floor(benchmark::State& state, const std::string& kind) {
  std::shared_ptr<const LowLevelPolicy> p = Load(kind);
  if (!p) {
    state.SkipWithError("no default model");
    return;
  }
  const int batch = static_cast<int>(state.range(0));
  const std::vector<int>& sizes = p->net().sizes();
  std::vector<Eigen::MatrixXf> w, y;
  for (size_t l = 0; l + 1 < sizes.size(); ++l) {
    w.push_back(Eigen::MatrixXf::Random(sizes[l + 1], sizes[l]));
    y.push_back(Eigen::MatrixXf(sizes[l + 1], batch));
  }
  Eigen::MatrixXf x = Eigen::MatrixXf::Random(sizes[0], batch);
  for (auto _ : state) {
    y[0].noalias() = w[0] * x;
    for (size_t l = 1; l < w.size(); ++l) y[l].noalias() = w[l] * y[l - 1];
    benchmark::DoNotOptimize(y.back().data());
    benchmark::ClobberMemory();
  }
  Counters(state, static_cast<double>(p->net().MacsPerSample()), batch);
}

BENCHMARK_CAPTURE(BM_PolicyStep, face, std::string("face"))->Arg(1)->Arg(8)->Arg(64)->Arg(256)->Arg(1024);
BENCHMARK_CAPTURE(BM_Floor, face, std::string("face"))->Arg(1)->Arg(8)->Arg(64)->Arg(256)->Arg(1024);
BENCHMARK_CAPTURE(BM_PolicyStep, body, std::string("body"))->Arg(1)->Arg(8)->Arg(64)->Arg(256)->Arg(1024);
BENCHMARK_CAPTURE(BM_Floor, body, std::string("body"))->Arg(1)->Arg(8)->Arg(64)->Arg(256)->Arg(1024);

}  // namespace
}  // namespace undriven

BENCHMARK_MAIN();
