// Per-frame cost of the low-level policy step with the shipped default models
// (models/face, models/body), at serving batch sizes, next to its floor.
//
// BM_PolicyStep/<kind>_<kernel>/<batch>: LowLevelPolicy::Step for `batch`
//   sessions — input assembly (token code, offset, window, noise), the batched
//   MLP, the range guard and the window update: all a session needs per frame —
//   with the Eigen kernel (the portable path) and the AVX-512 packed kernel
//   (what serving uses on a CPU that has it). The step's network is the
//   serving form (LowLevelPolicy::serving_net(): the first layer's token part
//   is a per-token table), so FLOPs and floors below are of that network.
// BM_Floor/<kind>/<batch>: the bare Eigen matrix products of the same shapes.
// BM_FmaPeak/<isa>: the core's FMA rate, 12 independent chains in registers:
//   the compute floor of a batched step.
// BM_WeightRead/<kind>[_bf16]: one pass reading the network's weights (fp32,
//   or bfloat16 widened as the bf16 kernel does), the memory floor of a
//   batch-1 step (all weights, once per frame).
// BM_PolicyStep/<kind>_avx512bf16: the step with bfloat16 weights (opt-in
//   serving precision, --weights=bf16).
// BM_PolicyStep/<kind>_int16[_rank...]: the 16-bit fixed-point step
//   (--weights=int16), exact or low rank.
// BM_Int16Peak: the core's vpmaddwd + vpaddd rate, 12 independent int32
//   accumulators in registers, as GOP/s (2 per multiply-add, as GFLOP/s):
//   the compute floor of the int16 step.
// Counters: us/frame and GFLOP/s (2 x multiply-adds of the network).
//
//   build/benchmarks/policy_benchmark --benchmark_counters_tabular=true
#include <immintrin.h>

#include <cstring>
#include <map>
#include <memory>
#include <string>
#include <tuple>
#include <vector>

#include "benchmark/benchmark.h"
#include "engine/checkpoint/model_dir.h"
#include "engine/policy/policy.h"

namespace undriven {
namespace {

using Precision = PackedMlp::Precision;

std::shared_ptr<const LowLevelPolicy> Load(const std::string& kind,
                                           PackedMlp::Kernel kernel = PackedMlp::Kernel::kEigen,
                                           Precision precision = Precision::kFp32,
                                           LowLevelPolicy::LowRank low_rank = {}) {
  using Key = std::tuple<std::string, PackedMlp::Kernel, Precision, int, int>;
  static std::map<Key, std::shared_ptr<const LowLevelPolicy>>* cache =
      new std::map<Key, std::shared_ptr<const LowLevelPolicy>>();  // process only
  auto it = cache->find({kind, kernel, precision, low_rank.window, low_rank.hidden});
  if (it != cache->end()) return it->second;
  absl::StatusOr<LoadedCheckpoint> c = ReadLatestVersion(UNDRIVEN_MODELS_DIR, kind);
  std::shared_ptr<const LowLevelPolicy> p;
  if (c.ok()) {
    absl::StatusOr<std::shared_ptr<const LowLevelPolicy>> l =
        LowLevelPolicy::FromCheckpoint(c->checkpoint, kernel, precision, low_rank);
    if (l.ok()) p = *l;
  }
  (*cache)[{kind, kernel, precision, low_rank.window, low_rank.hidden}] = p;
  return p;
}

void Counters(benchmark::State& state, double macs, int batch) {
  state.counters["us/frame"] = benchmark::Counter(
      static_cast<double>(batch) * 1e-6,
      benchmark::Counter::kIsIterationInvariantRate | benchmark::Counter::kInvert);
  state.counters["GFLOP/s"] =
      benchmark::Counter(2.0 * macs * batch * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
}

// GFLOP/s counts the multiply-adds Step runs (fewer with a low-rank window).
void BM_PolicyStep(benchmark::State& state, const std::string& kind, PackedMlp::Kernel kernel,
                   Precision precision = Precision::kFp32, LowLevelPolicy::LowRank low_rank = {}) {
  std::shared_ptr<const LowLevelPolicy> p = Load(kind, kernel, precision, low_rank);
  if (!p) {
    state.SkipWithError(("no default model at " UNDRIVEN_MODELS_DIR "/" + kind).c_str());
    return;
  }
  if (p->precision() != precision) {
    state.SkipWithError(
        (std::string("this CPU does not run ") + PackedMlp::PrecisionName(precision)).c_str());
    return;
  }
  if (kernel != PackedMlp::Kernel::kAuto && p->kernel() != kernel) {
    state.SkipWithError(kernel == PackedMlp::Kernel::kAvx2 ? "this CPU has no AVX2 + FMA"
                                                           : "this CPU has no AVX-512F");
    return;
  }
  const int batch = static_cast<int>(state.range(0));
  std::vector<PolicyState> states;
  for (int i = 0; i < batch; ++i)
    states.push_back(p->NewState(i, i % p->vqvae().codebook_size(), {}));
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
  Counters(state, static_cast<double>(p->StepMacsPerFrame()), batch);
}

void BM_Floor(benchmark::State& state, const std::string& kind) {
  std::shared_ptr<const LowLevelPolicy> p = Load(kind);
  if (!p) {
    state.SkipWithError("no default model");
    return;
  }
  const int batch = static_cast<int>(state.range(0));
  const std::vector<int>& sizes = p->serving_net().sizes();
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
  Counters(state, static_cast<double>(p->serving_net().MacsPerSample()), batch);
}

// (_mm512_reduce_add_ps trips GCC 12's -Wuninitialized inside its header.)
__attribute__((target("avx512f"))) float Sum16(__m512 v) {
  alignas(64) float o[16];
  _mm512_store_ps(o, v);
  float t = 0;
  for (float f : o) t += f;
  return t;
}

__attribute__((target("avx512f"))) float FmaChains512(int64_t n) {
  __m512 a[12];
  for (int i = 0; i < 12; ++i) a[i] = _mm512_set1_ps(1e-3f * i);
  const __m512 m = _mm512_set1_ps(0.9999f), c = _mm512_set1_ps(1e-4f);
  for (int64_t k = 0; k < n; ++k) {
#pragma GCC unroll 12
    for (int i = 0; i < 12; ++i) a[i] = _mm512_fmadd_ps(a[i], m, c);
  }
  __m512 s = a[0];
  for (int i = 1; i < 12; ++i) s = _mm512_add_ps(s, a[i]);
  return Sum16(s);
}

float FmaChains256(int64_t n) {  // the build's own ISA (AVX2 + FMA)
  __m256 a[12];
  for (int i = 0; i < 12; ++i) a[i] = _mm256_set1_ps(1e-3f * i);
  const __m256 m = _mm256_set1_ps(0.9999f), c = _mm256_set1_ps(1e-4f);
  for (int64_t k = 0; k < n; ++k) {
#pragma GCC unroll 12
    for (int i = 0; i < 12; ++i) a[i] = _mm256_fmadd_ps(a[i], m, c);
  }
  __m256 s = a[0];
  for (int i = 1; i < 12; ++i) s = _mm256_add_ps(s, a[i]);
  float o[8];
  _mm256_storeu_ps(o, s);
  return o[0] + o[7];
}

// 12 chains of acc += vpmaddwd(w, x) (16 multiply-adds each), the int16
// kernel's inner loop without its loads. In assembly: with intrinsics the
// compiler computes the 12 identical products once.
int MaddChains256(int64_t rounds) {
#define UNDRIVEN_MADD(i) \
  "vpmaddwd %%ymm12, %%ymm13, %%ymm14\n\tvpaddd %%ymm14, %%ymm" #i ", %%ymm" #i "\n\t"
  __asm__ volatile("vpxor %%ymm0, %%ymm0, %%ymm0\n\t" ::: "xmm0");
  for (int64_t r = 0; r < rounds; ++r) {
    __asm__ volatile(UNDRIVEN_MADD(0) UNDRIVEN_MADD(1) UNDRIVEN_MADD(2) UNDRIVEN_MADD(3)
                         UNDRIVEN_MADD(4) UNDRIVEN_MADD(5) UNDRIVEN_MADD(6) UNDRIVEN_MADD(7)
                             UNDRIVEN_MADD(8) UNDRIVEN_MADD(9) UNDRIVEN_MADD(10) UNDRIVEN_MADD(11)::
                                 : "xmm0", "xmm1", "xmm2", "xmm3", "xmm4", "xmm5", "xmm6", "xmm7",
                                   "xmm8", "xmm9", "xmm10", "xmm11", "xmm14");
  }
#undef UNDRIVEN_MADD
  int out;
  __asm__ volatile("vmovd %%xmm0, %0\n\tvzeroupper" : "=r"(out)::"xmm0");
  return out;
}

void BM_Int16Peak(benchmark::State& state) {
  if (!PackedMlp::CpuHasAvx2()) {
    state.SkipWithError("this CPU has no AVX2");
    return;
  }
  constexpr int64_t kRounds = 1 << 16;
  int sink = 0;
  for (auto _ : state) {
    sink += MaddChains256(kRounds);
    benchmark::DoNotOptimize(sink);
  }
  state.counters["GOP/s"] = benchmark::Counter(kRounds * 12.0 * 16 * 2 * 1e-9,
                                               benchmark::Counter::kIsIterationInvariantRate);
}

void BM_FmaPeak(benchmark::State& state, int bits) {
  if (bits == 512 && !PackedMlp::CpuHasAvx512()) {
    state.SkipWithError("this CPU has no AVX-512F");
    return;
  }
  constexpr int64_t kRounds = 1 << 16;
  float sink = 0;
  for (auto _ : state) {
    sink += bits == 512 ? FmaChains512(kRounds) : FmaChains256(kRounds);
    benchmark::DoNotOptimize(sink);
  }
  state.counters["GFLOP/s"] = benchmark::Counter(kRounds * 12.0 * (bits / 32) * 2 * 1e-9,
                                                 benchmark::Counter::kIsIterationInvariantRate);
}

__attribute__((target("avx512f"))) float SumFloats512(const float* p, int64_t n) {
  __m512 s0 = _mm512_setzero_ps(), s1 = s0, s2 = s0, s3 = s0;
  int64_t i = 0;
  for (; i + 64 <= n; i += 64) {
    s0 = _mm512_add_ps(s0, _mm512_loadu_ps(p + i));
    s1 = _mm512_add_ps(s1, _mm512_loadu_ps(p + i + 16));
    s2 = _mm512_add_ps(s2, _mm512_loadu_ps(p + i + 32));
    s3 = _mm512_add_ps(s3, _mm512_loadu_ps(p + i + 48));
  }
  float t = Sum16(_mm512_add_ps(_mm512_add_ps(s0, s1), _mm512_add_ps(s2, s3)));
  for (; i < n; ++i) t += p[i];
  return t;
}

__attribute__((target("avx512f"))) float SumBf16_512(const uint16_t* p, int64_t n) {
  __m512 s0 = _mm512_setzero_ps(), s1 = s0, s2 = s0, s3 = s0;
  int64_t i = 0;
  const __m512i high = _mm512_set1_epi32(static_cast<int>(0xFFFF0000u));
  for (; i + 64 <= n; i += 64) {  // widened as the bf16 kernel does (shift and mask)
    const __m512i a = _mm512_loadu_si512(p + i), b = _mm512_loadu_si512(p + i + 32);
    s0 = _mm512_add_ps(s0, _mm512_castsi512_ps(_mm512_slli_epi32(a, 16)));
    s1 = _mm512_add_ps(s1, _mm512_castsi512_ps(_mm512_and_si512(a, high)));
    s2 = _mm512_add_ps(s2, _mm512_castsi512_ps(_mm512_slli_epi32(b, 16)));
    s3 = _mm512_add_ps(s3, _mm512_castsi512_ps(_mm512_and_si512(b, high)));
  }
  return Sum16(_mm512_add_ps(_mm512_add_ps(s0, s1), _mm512_add_ps(s2, s3))) +
         static_cast<float>(n - i);
}

void BM_WeightRead(benchmark::State& state, const std::string& kind,
                   Precision precision = Precision::kFp32) {
  std::shared_ptr<const LowLevelPolicy> p = Load(kind);
  if (!p || !PackedMlp::CpuHasAvx512()) {
    state.SkipWithError(!p ? "no default model" : "this CPU has no AVX-512F");
    return;
  }
  // All layers' weights in one buffer, as the packed kernel streams them.
  std::vector<float> w;
  for (int l = 0; l < p->serving_net().num_layers(); ++l) {
    const Eigen::MatrixXf& m = p->serving_net().weight(l);
    w.insert(w.end(), m.data(), m.data() + m.size());
  }
  std::vector<uint16_t> w16(w.size());
  for (size_t i = 0; i < w.size(); ++i) {
    const float r = PackedMlp::RoundToBf16(w[i]);
    uint32_t u;
    std::memcpy(&u, &r, sizeof(u));
    w16[i] = static_cast<uint16_t>(u >> 16);
  }
  const bool bf16 = precision == Precision::kBf16;
  float sink = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(w.data());
    benchmark::DoNotOptimize(w16.data());
    benchmark::ClobberMemory();  // the weights may have changed: read them again
    sink += bf16 ? SumBf16_512(w16.data(), static_cast<int64_t>(w16.size()))
                 : SumFloats512(w.data(), static_cast<int64_t>(w.size()));
    benchmark::DoNotOptimize(sink);
  }
  const double bytes = static_cast<double>(w.size()) * (bf16 ? 2 : 4);
  state.counters["us/frame"] = benchmark::Counter(
      1e-6, benchmark::Counter::kIsIterationInvariantRate | benchmark::Counter::kInvert);
  state.counters["GB/s"] =
      benchmark::Counter(bytes * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
  state.counters["MB"] = bytes / 1e6;
}

void Batches(benchmark::internal::Benchmark* b) {
  for (int n : {1, 8, 32, 64, 128, 256, 1024}) b->Arg(n);
}

BENCHMARK_CAPTURE(BM_FmaPeak, avx2, 256);
BENCHMARK_CAPTURE(BM_FmaPeak, avx512, 512);
BENCHMARK(BM_Int16Peak);
BENCHMARK_CAPTURE(BM_WeightRead, face, std::string("face"));
BENCHMARK_CAPTURE(BM_WeightRead, body, std::string("body"));
BENCHMARK_CAPTURE(BM_WeightRead, face_bf16, std::string("face"), Precision::kBf16);
BENCHMARK_CAPTURE(BM_WeightRead, body_bf16, std::string("body"), Precision::kBf16);
BENCHMARK_CAPTURE(BM_PolicyStep, face_eigen, std::string("face"), PackedMlp::Kernel::kEigen)
    ->Apply(Batches);
BENCHMARK_CAPTURE(BM_PolicyStep, face_avx512, std::string("face"), PackedMlp::Kernel::kAvx512)
    ->Apply(Batches);
BENCHMARK_CAPTURE(BM_PolicyStep, face_avx512bf16, std::string("face"), PackedMlp::Kernel::kAvx512,
                  Precision::kBf16)
    ->Apply(Batches);
BENCHMARK_CAPTURE(BM_PolicyStep, face_avx2, std::string("face"), PackedMlp::Kernel::kAvx2)
    ->Apply(Batches);
// The low-rank window (undriven-server --window_rank), on the fastest kernel.
BENCHMARK_CAPTURE(BM_PolicyStep, face_auto, std::string("face"), PackedMlp::Kernel::kAuto)
    ->Apply(Batches);
BENCHMARK_CAPTURE(BM_PolicyStep, face_auto_rank64, std::string("face"), PackedMlp::Kernel::kAuto,
                  Precision::kFp32, {.window = 64})
    ->Apply(Batches);
BENCHMARK_CAPTURE(BM_PolicyStep, face_auto_rank64h96, std::string("face"), PackedMlp::Kernel::kAuto,
                  Precision::kFp32, {.window = 64, .hidden = 96})
    ->Apply(Batches);
BENCHMARK_CAPTURE(BM_PolicyStep, face_auto_rank64h64, std::string("face"), PackedMlp::Kernel::kAuto,
                  Precision::kFp32, {.window = 64, .hidden = 64})
    ->Apply(Batches);
// 16-bit fixed point (--weights=int16), exact and at the low ranks above.
BENCHMARK_CAPTURE(BM_PolicyStep, face_int16, std::string("face"), PackedMlp::Kernel::kAuto,
                  Precision::kInt16)
    ->Apply(Batches);
BENCHMARK_CAPTURE(BM_PolicyStep, face_int16_rank64h96, std::string("face"),
                  PackedMlp::Kernel::kAuto, Precision::kInt16, {.window = 64, .hidden = 96})
    ->Apply(Batches);
BENCHMARK_CAPTURE(BM_Floor, face, std::string("face"))->Apply(Batches);
BENCHMARK_CAPTURE(BM_PolicyStep, body_eigen, std::string("body"), PackedMlp::Kernel::kEigen)
    ->Apply(Batches);
BENCHMARK_CAPTURE(BM_PolicyStep, body_avx512, std::string("body"), PackedMlp::Kernel::kAvx512)
    ->Apply(Batches);
BENCHMARK_CAPTURE(BM_PolicyStep, body_avx512bf16, std::string("body"), PackedMlp::Kernel::kAvx512,
                  Precision::kBf16)
    ->Apply(Batches);
BENCHMARK_CAPTURE(BM_PolicyStep, body_avx2, std::string("body"), PackedMlp::Kernel::kAvx2)
    ->Apply(Batches);
BENCHMARK_CAPTURE(BM_PolicyStep, body_auto, std::string("body"), PackedMlp::Kernel::kAuto)
    ->Apply(Batches);
BENCHMARK_CAPTURE(BM_PolicyStep, body_auto_rank128, std::string("body"), PackedMlp::Kernel::kAuto,
                  Precision::kFp32, {.window = 128})
    ->Apply(Batches);
BENCHMARK_CAPTURE(BM_PolicyStep, body_int16, std::string("body"), PackedMlp::Kernel::kAuto,
                  Precision::kInt16)
    ->Apply(Batches);
BENCHMARK_CAPTURE(BM_PolicyStep, body_int16_rank128, std::string("body"), PackedMlp::Kernel::kAuto,
                  Precision::kInt16, {.window = 128})
    ->Apply(Batches);
BENCHMARK_CAPTURE(BM_Floor, body, std::string("body"))->Apply(Batches);

}  // namespace
}  // namespace undriven

BENCHMARK_MAIN();
