// An inference-only copy of an Mlp with its weights repacked for a
// hand-written AVX-512 or AVX2 kernel, chosen at run time by what the CPU
// supports.
//
// Why: the engine is built for AVX2 (a binary must run on CI machines without
// AVX-512, and Eigen cannot be compiled twice for two ISAs in one program
// without breaking the one-definition rule). On a CPU with AVX-512 the serving
// step is worth twice the FMA width, so the one hot loop — y = act(W x + b)
// for a batch of sessions — has its own kernel in functions compiled for
// AVX-512 by target attribute, used only after a CPUID check. On a CPU
// without AVX-512 (AMD Zen 2/3, many cloud machines) the same layout runs an
// AVX2 + FMA kernel (half a panel, 16 rows, per tile), which skips Eigen's
// per-product overhead for these small, fixed shapes.
//
// Layout: each layer's W (out x in) is cut into panels of kPanelRows output
// rows; a panel stores, for every input i, its kPanelRows weights of column i
// contiguously (zero-padded past `out`), so the kernel reads one sequential
// stream per layer. A tile of up to kTileCols batch columns is accumulated in
// registers over the whole input, bias first, ReLU fused into the store.
//
// Results equal Mlp::Infer up to float summation order (tested).
//
// Precision::kBf16 (opt-in, AVX-512 kernel only) stores the weights as
// bfloat16 — fp32's sign, exponent and top 7 mantissa bits, rounded to
// nearest even — and widens them to fp32 in registers; inputs, biases and
// sums stay fp32. It halves the bytes a batch-1 step streams (the weights),
// at a relative weight error <= 2^-8. Results equal Mlp::Infer on the
// bf16-rounded weights up to summation order (tested).
//
// Precision::kInt16 (opt-in, AVX2 kernel; on AVX-512 CPUs too) computes each
// layer in 16-bit fixed point: the weights are rounded once, per output row,
// to integers of at most qw in magnitude (scale = the row's largest |w| /
// qw), and each layer's input, per batch column, to integers of at most qa
// (scale = the column's largest |x| / qa); vpmaddwd multiplies pairs of
// them into exact int32 sums, which are scaled back to float, biased and
// activated in fp32. qa and qw (Int16Levels) are as large as a worst-case
// sum of `in` products still fits int32 (581 inputs: 1023 and 2047), so no
// sum can overflow or saturate. The integer products are exact, so results
// equal the integer reference (Int16Reference) up to the float epilogue's
// rounding (tested); against fp32 each weight and input is off by at most
// half a step of its row's / column's scale. AVX2 does twice as many 16-bit
// multiply-adds per instruction (vpmaddwd: 16) as fp32 FMAs (8); on Zen 3
// its peak measured 1.57x the fp32 FMA peak and the step 1.1-2.3x the fp32
// step (RESULTS 9.6).
// Thread safety: immutable after construction; Infer is safe concurrently with
// distinct workspaces.
#ifndef UNDRIVEN_ENGINE_NN_PACKED_MLP_H_
#define UNDRIVEN_ENGINE_NN_PACKED_MLP_H_

#include <cstddef>
#include <cstdint>
#include <memory>
#include <optional>
#include <vector>

#include "Eigen/Core"
#include "absl/strings/string_view.h"
#include "engine/nn/mlp.h"

namespace undriven {

class PackedMlp {
 public:
  enum class Kernel {
    kAuto,    // AVX-512 where the CPU has it, else AVX2 + FMA, else Eigen
    kEigen,   // Mlp::Infer's Eigen products (the portable path)
    kAvx512,  // the packed kernel; falls back to kEigen where unsupported
    kAvx2,    // the packed kernel in AVX2 + FMA (fp32); falls back to kEigen likewise
  };
  enum class Precision {
    kFp32,   // the weights as trained
    kBf16,   // bfloat16 weights, fp32 arithmetic (AVX-512 kernel; fp32 elsewhere)
    kInt16,  // 16-bit fixed-point weights and inputs, int32 sums (AVX2 kernel; fp32 on Eigen)
  };
  static constexpr int kPanelRows = 32;  // two 16-float vectors
  static constexpr int kTileCols = 8;

  // True if this CPU (and OS) can run the AVX-512 kernel.
  static bool CpuHasAvx512();
  // True if it can run the AVX2 + FMA kernel.
  static bool CpuHasAvx2();
  static const char* KernelName(Kernel k);
  // The kernel KernelName() calls `name` ("auto", "eigen", "avx512", "avx2"), or
  // nullopt.
  static std::optional<Kernel> KernelFromName(absl::string_view name);
  // Whether this CPU runs `k` (kAuto and kEigen: always).
  static bool CpuRuns(Kernel k);
  static const char* PrecisionName(Precision p);
  // The precision PrecisionName() calls `name` ("fp32", "bf16", "int16"), or nullopt.
  static std::optional<Precision> PrecisionFromName(absl::string_view name);
  // kInt16: the largest integer magnitudes of a layer's quantised inputs (qa)
  // and weights (qw) for `in` inputs: in * qa * qw < 2^31, split evenly.
  static void Int16Levels(int in, int* qa, int* qw);
  // kInt16's result for one layer without its activation, computed in
  // scalar code from the definition above: y = sw_r * sx_c * sum_i
  // round(W_ri / sw_r) round(x_ic / sx_c) + b_r. For tests.
  static Eigen::MatrixXf Int16Reference(const Eigen::MatrixXf& w, const Eigen::VectorXf& b,
                                        const Eigen::MatrixXf& x);
  // `f` rounded to the nearest bfloat16 (ties to even), as a float.
  static float RoundToBf16(float f);

  PackedMlp() = default;
  explicit PackedMlp(const Mlp& net, Kernel kernel = Kernel::kAuto,
                     Precision precision = Precision::kFp32);

  // The kernel actually used: kEigen, kAvx512 or kAvx2, never kAuto (kAvx2
  // whenever the precision is kInt16).
  Kernel kernel() const { return kernel_; }
  // The weights' precision actually used (kFp32 with the Eigen kernel).
  Precision precision() const { return precision_; }
  int in_dim() const { return net_.in_dim(); }
  int out_dim() const { return net_.out_dim(); }
  const Mlp& net() const { return net_; }

  // Same contract as Mlp::Infer: x is in_dim x batch (column-major, contiguous
  // columns); the result lives in `ws` until its next use; allocates nothing
  // once the workspace has seen the batch size.
  // `first_bias` as in Mlp::Infer.
  ColBlock Infer(const Eigen::Ref<const Eigen::MatrixXf>& x, Mlp::Workspace* ws,
                 const Eigen::MatrixXf* first_bias = nullptr) const;

 private:
  struct Layer {
    int in = 0, out = 0, panels = 0;
    std::shared_ptr<float> w;       // panels x in x kPanelRows, 64-byte aligned (kFp32)
    std::shared_ptr<uint16_t> w16;  // the same layout in bfloat16 (kBf16)
    // kInt16: panels x ceil(in / 2) x kPanelRows x 2 — for each pair of
    // inputs, each row's two weights side by side (one vpmaddwd lane) — and
    // each row's scale (panels x kPanelRows).
    std::shared_ptr<int16_t> wq;
    std::shared_ptr<float> wscale;
    int pairs = 0;
    float qa = 0;              // the inputs' integer range, Int16Levels
    std::shared_ptr<float> b;  // panels x kPanelRows
  };

  Mlp net_;  // the weights in Eigen form: the fallback path and the shapes
  Kernel kernel_ = Kernel::kEigen;
  Precision precision_ = Precision::kFp32;
  std::vector<Layer> layers_;
  size_t quantized_size_ = 0;  // kInt16: int16 values of the widest layer input, kChunk columns
};

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_NN_PACKED_MLP_H_
