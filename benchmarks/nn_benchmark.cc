// Engine microbenchmarks: the cost of the networks a session runs per frame.
//
// BM_MlpInfer/<batch>: one batched inference of an MLP of the VQ-VAE decoder's
// shape (latent 16 -> 256 -> 256 -> d) per iteration, with the FLOP rate as a
// counter; BM_GemmFloor/<batch>: the bare Eigen matrix products of the same
// shapes, no bias or activation — the floor the MLP is compared with.
//
//   build/benchmarks/nn_benchmark --benchmark_counters_tabular=true
#include <vector>

#include "benchmark/benchmark.h"
#include "engine/nn/mlp.h"

namespace undriven {
namespace {

const std::vector<int> kShape = {16, 256, 256, 61};

void BM_MlpInfer(benchmark::State& state) {
  const int batch = static_cast<int>(state.range(0));
  Rng rng(1);
  Mlp mlp(kShape, Activation::kRelu, Activation::kIdentity, &rng);
  Mlp::Workspace ws;
  mlp.Reserve(batch, &ws);
  Eigen::MatrixXf x = Eigen::MatrixXf::Random(kShape.front(), batch);
  for (auto _ : state) {
    auto y = mlp.Infer(x, &ws);
    benchmark::DoNotOptimize(y.data());
    benchmark::ClobberMemory();
  }
  const double flops = 2.0 * mlp.MacsPerSample() * batch;
  state.counters["GFLOP/s"] =
      benchmark::Counter(flops * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
  state.counters["us/frame"] = benchmark::Counter(
      static_cast<double>(batch) * 1e-6,
      benchmark::Counter::kIsIterationInvariantRate | benchmark::Counter::kInvert);
}

void BM_GemmFloor(benchmark::State& state) {
  const int batch = static_cast<int>(state.range(0));
  std::vector<Eigen::MatrixXf> w, y;
  for (size_t l = 0; l + 1 < kShape.size(); ++l) {
    w.push_back(Eigen::MatrixXf::Random(kShape[l + 1], kShape[l]));
    y.push_back(Eigen::MatrixXf(kShape[l + 1], batch));
  }
  Eigen::MatrixXf x = Eigen::MatrixXf::Random(kShape.front(), batch);
  double macs = 0;
  for (size_t l = 0; l + 1 < kShape.size(); ++l)
    macs += static_cast<double>(kShape[l]) * kShape[l + 1];
  for (auto _ : state) {
    y[0].noalias() = w[0] * x;
    for (size_t l = 1; l < w.size(); ++l) y[l].noalias() = w[l] * y[l - 1];
    benchmark::DoNotOptimize(y.back().data());
    benchmark::ClobberMemory();
  }
  state.counters["GFLOP/s"] =
      benchmark::Counter(2.0 * macs * batch * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
  state.counters["us/frame"] = benchmark::Counter(
      static_cast<double>(batch) * 1e-6,
      benchmark::Counter::kIsIterationInvariantRate | benchmark::Counter::kInvert);
}

BENCHMARK(BM_MlpInfer)->Arg(1)->Arg(8)->Arg(64)->Arg(256)->Arg(1024);
BENCHMARK(BM_GemmFloor)->Arg(1)->Arg(8)->Arg(64)->Arg(256)->Arg(1024);

}  // namespace
}  // namespace undriven

BENCHMARK_MAIN();
