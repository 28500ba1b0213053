#include "engine/nn/packed_mlp.h"

#include <immintrin.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>

namespace undriven {
namespace {

constexpr int kRows = PackedMlp::kPanelRows;
constexpr int kCols = PackedMlp::kTileCols;
// Infer runs every layer for a chunk of this many columns before the next.
constexpr int kChunk = 128;

template <typename T>
std::shared_ptr<T> AlignedArray(size_t n) {
  const size_t bytes = (n * sizeof(T) + 63) / 64 * 64;
  T* p = static_cast<T*>(std::aligned_alloc(64, std::max<size_t>(bytes, 64)));
  if (p == nullptr) throw std::bad_alloc();
  std::memset(p, 0, std::max<size_t>(bytes, 64));
  return std::shared_ptr<T>(p, [](T* q) { std::free(q); });
}

// Where row r (0..31) of a panel row sits in its interleaved bf16 form.
constexpr int Bf16Slot(int r) { return r < 16 ? 2 * r : 2 * (r - 16) + 1; }

uint16_t ToBf16Bits(float f) {
  uint32_t u;
  std::memcpy(&u, &f, sizeof(u));
  if ((u & 0x7F800000u) == 0x7F800000u && (u & 0x007FFFFFu) != 0)
    return static_cast<uint16_t>((u >> 16) | 0x40);  // NaN stays NaN
  u += 0x7FFFu + ((u >> 16) & 1u);                   // round to nearest, ties to even
  return static_cast<uint16_t>(u >> 16);
}

// Everything below runs only after CpuHasAvx512(). The functions are compiled
// for AVX-512 by attribute and touch nothing but raw pointers and intrinsics,
// so no inline function of another header is emitted with AVX-512 code.
#define UNDRIVEN_AVX512 __attribute__((target("avx512f")))

// One weight row of a panel (kRows = 32 values) as two fp32 vectors.
UNDRIVEN_AVX512 inline void LoadRow(const float* wp, __m512* w0, __m512* w1) {
  *w0 = _mm512_load_ps(wp);
  *w1 = _mm512_load_ps(wp + 16);
}
// bfloat16 is the top half of an fp32. A bf16 row is packed interleaved —
// 32-bit lane j holds row j in its low half and row 16 + j in its high half
// (Bf16Slot) — so both vectors come out of one load with a shift and a mask,
// no lane-crossing widening.
UNDRIVEN_AVX512 inline void LoadRow(const uint16_t* wp, __m512* w0, __m512* w1) {
  const __m512i raw = _mm512_load_si512(wp);
  *w0 = _mm512_castsi512_ps(_mm512_slli_epi32(raw, 16));
  *w1 =
      _mm512_castsi512_ps(_mm512_and_si512(raw, _mm512_set1_epi32(static_cast<int>(0xFFFF0000u))));
}

// y[0:rows, 0:C] = act(W_panel x[:, 0:C] + b) for one panel and C columns.
// U independent partial sums per output vector hide the FMA latency when C
// is small (batch 1 has only two dependency chains otherwise; it takes U = 4,
// 8 chains: 16-19 % faster than U = 2 with bf16 weights, whose rows are half
// the bytes, 0-10 % with fp32).
// Column c starts from the bias at bias + c * ldb (ldb 0: one bias for all).
template <int C, int U, typename WT>
UNDRIVEN_AVX512 void Tile(const WT* __restrict w, const float* __restrict bias, int ldb, int in,
                          const float* __restrict x, int ldx, float* __restrict y, int ldy,
                          __mmask16 m0, __mmask16 m1, bool relu) {
  __m512 acc[U][C][2];
#pragma GCC unroll 16
  for (int c = 0; c < C; ++c) {
    // Masked: a per-column bias has no padding past the layer's last row.
    acc[0][c][0] = _mm512_maskz_loadu_ps(m0, bias + c * ldb);
    acc[0][c][1] = _mm512_maskz_loadu_ps(m1, bias + c * ldb + 16);
#pragma GCC unroll 4
    for (int u = 1; u < U; ++u) acc[u][c][0] = acc[u][c][1] = _mm512_setzero_ps();
  }
  int i = 0;
  for (; i + U <= in; i += U) {
#pragma GCC unroll 4
    for (int u = 0; u < U; ++u) {
      __m512 w0, w1;
      LoadRow(w + static_cast<size_t>(i + u) * kRows, &w0, &w1);
#pragma GCC unroll 16
      for (int c = 0; c < C; ++c) {
        const __m512 xb = _mm512_set1_ps(x[c * ldx + i + u]);
        acc[u][c][0] = _mm512_fmadd_ps(w0, xb, acc[u][c][0]);
        acc[u][c][1] = _mm512_fmadd_ps(w1, xb, acc[u][c][1]);
      }
    }
  }
  for (; i < in; ++i) {
    __m512 w0, w1;
    LoadRow(w + static_cast<size_t>(i) * kRows, &w0, &w1);
#pragma GCC unroll 16
    for (int c = 0; c < C; ++c) {
      const __m512 xb = _mm512_set1_ps(x[c * ldx + i]);
      acc[0][c][0] = _mm512_fmadd_ps(w0, xb, acc[0][c][0]);
      acc[0][c][1] = _mm512_fmadd_ps(w1, xb, acc[0][c][1]);
    }
  }
  const __m512 zero = _mm512_setzero_ps();
#pragma GCC unroll 16
  for (int c = 0; c < C; ++c) {
    __m512 a0 = acc[0][c][0], a1 = acc[0][c][1];
#pragma GCC unroll 4
    for (int u = 1; u < U; ++u) {
      a0 = _mm512_add_ps(a0, acc[u][c][0]);
      a1 = _mm512_add_ps(a1, acc[u][c][1]);
    }
    if (relu) {
      a0 = _mm512_max_ps(a0, zero);
      a1 = _mm512_max_ps(a1, zero);
    }
    _mm512_mask_storeu_ps(y + c * ldy, m0, a0);
    _mm512_mask_storeu_ps(y + c * ldy + 16, m1, a1);
  }
}

// One layer for a block of B columns: every panel of output rows over the
// block's columns.
template <typename WT>
UNDRIVEN_AVX512 void LinearAvx512Block(const WT* w, const float* bias, int ldb, int in, int out,
                                       int panels, const float* x, int ldx, int B, float* y,
                                       int ldy, bool relu) {
  for (int p = 0; p < panels; ++p) {
    const int rows = std::min(kRows, out - p * kRows);
    const __mmask16 m0 = static_cast<__mmask16>(rows >= 16 ? 0xFFFF : (1u << rows) - 1);
    const __mmask16 m1 = static_cast<__mmask16>(rows >= 32   ? 0xFFFF
                                                : rows <= 16 ? 0
                                                             : (1u << (rows - 16)) - 1);
    const WT* wp = w + static_cast<size_t>(p) * in * kRows;
    const float* bp = bias + p * kRows;
    float* yp = y + p * kRows;
    int b = 0;
    for (; b + kCols <= B; b += kCols) {
      Tile<kCols, 1, WT>(wp, bp + static_cast<size_t>(b) * ldb, ldb, in,
                         x + static_cast<size_t>(b) * ldx, ldx, yp + static_cast<size_t>(b) * ldy,
                         ldy, m0, m1, relu);
    }
    const float* xb = x + static_cast<size_t>(b) * ldx;
    const float* bb = bp + static_cast<size_t>(b) * ldb;
    float* yb = yp + static_cast<size_t>(b) * ldy;
    switch (B - b) {
      case 0:
        break;
      case 1:
        Tile<1, 4, WT>(wp, bb, ldb, in, xb, ldx, yb, ldy, m0, m1, relu);
        break;
      case 2:
        Tile<2, 2, WT>(wp, bb, ldb, in, xb, ldx, yb, ldy, m0, m1, relu);
        break;
      case 3:
        Tile<3, 2, WT>(wp, bb, ldb, in, xb, ldx, yb, ldy, m0, m1, relu);
        break;
      case 4:
        Tile<4, 1, WT>(wp, bb, ldb, in, xb, ldx, yb, ldy, m0, m1, relu);
        break;
      case 5:
        Tile<5, 1, WT>(wp, bb, ldb, in, xb, ldx, yb, ldy, m0, m1, relu);
        break;
      case 6:
        Tile<6, 1, WT>(wp, bb, ldb, in, xb, ldx, yb, ldy, m0, m1, relu);
        break;
      default:
        Tile<7, 1, WT>(wp, bb, ldb, in, xb, ldx, yb, ldy, m0, m1, relu);
        break;
    }
  }
}

// One layer for a batch of B columns: y (out x B, leading dimension ldy).
// bias: out values, or with ldb > 0 one column of them per batch column.
// In blocks of kBlockCols columns: each panel streams its block's input, so
// a block (in x 64 floats: 149 KB for the face's 581 inputs) stays in the
// core's cache for all the layer's panels; a whole large batch per panel
// would be re-read from L3 once per panel (measured: batch 256 and up ran at
// 55-60 % of batch 64's speed per frame on a 1 MiB-L2 core).
template <typename WT>
UNDRIVEN_AVX512 void LinearAvx512(const WT* w, const float* bias, int ldb, int in, int out,
                                  int panels, const float* x, int ldx, int B, float* y, int ldy,
                                  bool relu) {
  constexpr int kBlockCols = 64;  // a multiple of kCols
  for (int b0 = 0; b0 < B; b0 += kBlockCols) {
    const int n = std::min(kBlockCols, B - b0);
    LinearAvx512Block(w, bias + static_cast<size_t>(b0) * ldb, ldb, in, out, panels,
                      x + static_cast<size_t>(b0) * ldx, ldx, n, y + static_cast<size_t>(b0) * ldy,
                      ldy, relu);
  }
}

#undef UNDRIVEN_AVX512

// The same layer with AVX2 + FMA (8-float vectors, 16 registers), for CPUs
// without AVX-512 (e.g. AMD Zen 2/3). Same panel layout: a tile computes one
// half of a panel (16 output rows = 2 vectors) for up to kCols2 columns, so
// its accumulators (2 x kCols2 = 12), two weight vectors and one broadcast
// fit the 16 registers; the half's weights are one 64-byte line per input.
// Runs only after CpuHasAvx2(); compiled for AVX2 + FMA by attribute, like
// the AVX-512 functions above.
#define UNDRIVEN_AVX2 __attribute__((target("avx2,fma")))

constexpr int kCols2 = 6;

// y[0:rows, 0:C] = act(W_half x[:, 0:C] + b), rows <= 16 (m0, m1: which of
// each vector's 8 rows exist). U partial sums as in Tile.
template <int C, int U>
UNDRIVEN_AVX2 void Tile2(const float* __restrict w, const float* __restrict bias, int ldb, int in,
                         const float* __restrict x, int ldx, float* __restrict y, int ldy,
                         __m256i m0, __m256i m1, bool relu) {
  __m256 acc[U][C][2];
#pragma GCC unroll 8
  for (int c = 0; c < C; ++c) {
    // Masked: a per-column bias has no padding past the layer's last row.
    acc[0][c][0] = _mm256_maskload_ps(bias + c * ldb, m0);
    acc[0][c][1] = _mm256_maskload_ps(bias + c * ldb + 8, m1);
#pragma GCC unroll 4
    for (int u = 1; u < U; ++u) acc[u][c][0] = acc[u][c][1] = _mm256_setzero_ps();
  }
  int i = 0;
  for (; i + U <= in; i += U) {
#pragma GCC unroll 4
    for (int u = 0; u < U; ++u) {
      const float* wp = w + static_cast<size_t>(i + u) * kRows;
      const __m256 w0 = _mm256_load_ps(wp), w1 = _mm256_load_ps(wp + 8);
#pragma GCC unroll 8
      for (int c = 0; c < C; ++c) {
        const __m256 xb = _mm256_broadcast_ss(x + c * ldx + i + u);
        acc[u][c][0] = _mm256_fmadd_ps(w0, xb, acc[u][c][0]);
        acc[u][c][1] = _mm256_fmadd_ps(w1, xb, acc[u][c][1]);
      }
    }
  }
  for (; i < in; ++i) {
    const float* wp = w + static_cast<size_t>(i) * kRows;
    const __m256 w0 = _mm256_load_ps(wp), w1 = _mm256_load_ps(wp + 8);
#pragma GCC unroll 8
    for (int c = 0; c < C; ++c) {
      const __m256 xb = _mm256_broadcast_ss(x + c * ldx + i);
      acc[0][c][0] = _mm256_fmadd_ps(w0, xb, acc[0][c][0]);
      acc[0][c][1] = _mm256_fmadd_ps(w1, xb, acc[0][c][1]);
    }
  }
  const __m256 zero = _mm256_setzero_ps();
#pragma GCC unroll 8
  for (int c = 0; c < C; ++c) {
    __m256 a0 = acc[0][c][0], a1 = acc[0][c][1];
#pragma GCC unroll 4
    for (int u = 1; u < U; ++u) {
      a0 = _mm256_add_ps(a0, acc[u][c][0]);
      a1 = _mm256_add_ps(a1, acc[u][c][1]);
    }
    if (relu) {
      a0 = _mm256_max_ps(a0, zero);
      a1 = _mm256_max_ps(a1, zero);
    }
    _mm256_maskstore_ps(y + c * ldy, m0, a0);
    _mm256_maskstore_ps(y + c * ldy + 8, m1, a1);
  }
}

// The first `n` (0..8) lanes set.
UNDRIVEN_AVX2 inline __m256i LaneMask(int n) {
  const __m256i lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
  return _mm256_cmpgt_epi32(_mm256_set1_epi32(n), lanes);
}

UNDRIVEN_AVX2 void LinearAvx2Block(const float* w, const float* bias, int ldb, int in, int out,
                                   int panels, const float* x, int ldx, int B, float* y, int ldy,
                                   bool relu) {
  for (int p = 0; p < panels; ++p) {
    for (int h = 0; h < 2; ++h) {
      const int rows = std::min(16, out - p * kRows - 16 * h);
      if (rows <= 0) break;
      const __m256i m0 = LaneMask(std::min(rows, 8)), m1 = LaneMask(std::max(rows - 8, 0));
      const float* wp = w + static_cast<size_t>(p) * in * kRows + 16 * h;
      const float* bp = bias + p * kRows + 16 * h;
      float* yp = y + p * kRows + 16 * h;
      int b = 0;
      for (; b + kCols2 <= B; b += kCols2) {
        Tile2<kCols2, 1>(wp, bp + static_cast<size_t>(b) * ldb, ldb, in,
                         x + static_cast<size_t>(b) * ldx, ldx, yp + static_cast<size_t>(b) * ldy,
                         ldy, m0, m1, relu);
      }
      const float* xb = x + static_cast<size_t>(b) * ldx;
      const float* bb = bp + static_cast<size_t>(b) * ldb;
      float* yb = yp + static_cast<size_t>(b) * ldy;
      switch (B - b) {
        case 0:
          break;
        case 1:
          Tile2<1, 4>(wp, bb, ldb, in, xb, ldx, yb, ldy, m0, m1, relu);
          break;
        case 2:
          Tile2<2, 2>(wp, bb, ldb, in, xb, ldx, yb, ldy, m0, m1, relu);
          break;
        case 3:
          Tile2<3, 2>(wp, bb, ldb, in, xb, ldx, yb, ldy, m0, m1, relu);
          break;
        case 4:
          Tile2<4, 1>(wp, bb, ldb, in, xb, ldx, yb, ldy, m0, m1, relu);
          break;
        default:
          Tile2<5, 1>(wp, bb, ldb, in, xb, ldx, yb, ldy, m0, m1, relu);
          break;
      }
    }
  }
}

// In blocks of columns, for the reason LinearAvx512 gives (48 = 8 tiles).
UNDRIVEN_AVX2 void LinearAvx2(const float* w, const float* bias, int ldb, int in, int out,
                              int panels, const float* x, int ldx, int B, float* y, int ldy,
                              bool relu) {
  constexpr int kBlockCols = 48;  // a multiple of kCols2
  for (int b0 = 0; b0 < B; b0 += kBlockCols) {
    const int n = std::min(kBlockCols, B - b0);
    LinearAvx2Block(w, bias + static_cast<size_t>(b0) * ldb, ldb, in, out, panels,
                    x + static_cast<size_t>(b0) * ldx, ldx, n, y + static_cast<size_t>(b0) * ldy,
                    ldy, relu);
  }
}

// The 16-bit fixed-point layer (Precision::kInt16). Quantise first: each
// column of x (in rows) to integers of magnitude <= qa, its scale to
// scale[c]. The integers go out packed for the tiles (as a GEMM packs its
// right-hand side): columns in groups of kCols2, and within a group, for
// each pair of inputs, the group's columns' two values side by side — so a
// tile's broadcasts for one pair are 24 consecutive bytes behind one
// pointer (QuantSlot). The pad past an odd `in` is left as it is: its
// weight is 0.
constexpr size_t QuantSlot(int pairs, int c, int i) {
  return (static_cast<size_t>(c / kCols2) * pairs + i / 2) * 2 * kCols2 + 2 * (c % kCols2) + i % 2;
}

UNDRIVEN_AVX2 void QuantizeColumns(const float* x, int ldx, int in, int nc, float qa, int pairs,
                                   int16_t* q, float* scale) {
  const __m256 abs_mask = _mm256_castsi256_ps(_mm256_set1_epi32(0x7FFFFFFF));
  alignas(32) int32_t two[8];  // 16 quantised inputs = 8 pairs
  for (int c = 0; c < nc; ++c) {
    const float* xc = x + static_cast<size_t>(c) * ldx;
    __m256 m = _mm256_setzero_ps();
    int i = 0;
    for (; i + 8 <= in; i += 8)
      m = _mm256_max_ps(m, _mm256_and_ps(_mm256_loadu_ps(xc + i), abs_mask));
    __m128 m4 = _mm_max_ps(_mm256_castps256_ps128(m), _mm256_extractf128_ps(m, 1));
    m4 = _mm_max_ps(m4, _mm_movehl_ps(m4, m4));
    m4 = _mm_max_ss(m4, _mm_shuffle_ps(m4, m4, 1));
    float maxabs = _mm_cvtss_f32(m4);
    for (int j = i; j < in; ++j) maxabs = std::max(maxabs, std::abs(xc[j]));
    const float inv = maxabs > 0 ? qa / maxabs : 0.0f;
    scale[c] = maxabs > 0 ? maxabs / qa : 0.0f;
    const __m256 vinv = _mm256_set1_ps(inv);
    int16_t* qc = q + QuantSlot(pairs, c, 0);  // pair p of this column: qc + 2 * kCols2 * p
    i = 0;
    for (; i + 16 <= in; i += 16) {
      const __m256i a = _mm256_cvtps_epi32(_mm256_mul_ps(_mm256_loadu_ps(xc + i), vinv));
      const __m256i b = _mm256_cvtps_epi32(_mm256_mul_ps(_mm256_loadu_ps(xc + i + 8), vinv));
      // packs works within 128-bit lanes: a0-3 b0-3 a4-7 b4-7; put them in order.
      _mm256_store_si256(reinterpret_cast<__m256i*>(two),
                         _mm256_permute4x64_epi64(_mm256_packs_epi32(a, b), 0xD8));
      for (int k = 0; k < 8; ++k)
        std::memcpy(qc + static_cast<size_t>(i / 2 + k) * 2 * kCols2, &two[k], sizeof(int32_t));
    }
    // The rest as the vector path rounds (cvtps: to nearest, ties to even).
    for (; i < in; ++i)
      qc[static_cast<size_t>(i / 2) * 2 * kCols2 + i % 2] =
          static_cast<int16_t>(std::nearbyint(xc[i] * inv));
  }
}

// y[0:rows, 0:C] = act(sw_r * sx_c * (Wq xq)_rc + b) for one half panel
// (rows <= 16) and the C columns of one packed group: for each pair of
// inputs, two weight vectors (8 rows x 2 inputs each) and one 32-bit
// broadcast per column; vpmaddwd gives each row's two products summed in
// int32. 12 accumulators, two weights, a broadcast and a product: the 16
// registers. No unrolling for small C: vpaddd's one-cycle latency does not
// limit the accumulation chain.
template <int C>
UNDRIVEN_AVX2 void TileQ(const int16_t* __restrict w, int pairs, const float* __restrict wscale,
                         const float* __restrict bias, int ldb, const int16_t* __restrict xq,
                         const float* __restrict sx, float* __restrict y, int ldy, __m256i m0,
                         __m256i m1, bool relu) {
  __m256i acc[C][2];
#pragma GCC unroll 8
  for (int c = 0; c < C; ++c) acc[c][0] = acc[c][1] = _mm256_setzero_si256();
  if constexpr (C == kCols2) {
    // The full tile in assembly: written with intrinsics, GCC issues all six
    // broadcasts first and keeps half the accumulators on the stack (2.5x
    // slower). Here the 12 accumulators stay in ymm0-11 (the asm operands;
    // ymm12-15, clobbered, hold the weights, the broadcast and a product).
    // pairs >= 1 (a layer has an input).
    __m256i a0 = acc[0][0], a1 = acc[0][1], a2 = acc[1][0], a3 = acc[1][1], a4 = acc[2][0],
            a5 = acc[2][1], a6 = acc[3][0], a7 = acc[3][1], a8 = acc[4][0], a9 = acc[4][1],
            a10 = acc[5][0], a11 = acc[5][1];
    int n = pairs;
#define UNDRIVEN_QCOL(OFF, A, B)           \
  "vpbroadcastd " #OFF                     \
  "(%[x]), %%ymm14\n\t"                    \
  "vpmaddwd %%ymm14, %%ymm12, %%ymm15\n\t" \
  "vpaddd %%ymm15, %t[" #A "], %t[" #A     \
  "]\n\t"                                  \
  "vpmaddwd %%ymm14, %%ymm13, %%ymm14\n\t" \
  "vpaddd %%ymm14, %t[" #B "], %t[" #B "]\n\t"
    __asm__ volatile(
        "1:\n\t"
        "vmovdqa (%[w]), %%ymm12\n\t"
        "vmovdqa 32(%[w]), %%ymm13\n\t" UNDRIVEN_QCOL(0, a0, a1) UNDRIVEN_QCOL(4, a2, a3)
            UNDRIVEN_QCOL(8, a4, a5) UNDRIVEN_QCOL(12, a6, a7) UNDRIVEN_QCOL(16, a8, a9)
                UNDRIVEN_QCOL(20, a10, a11) "add $128, %[w]\n\t"
        "add $24, %[x]\n\t"
        "dec %[n]\n\t"
        "jnz 1b\n\t"
        : [w] "+r"(w), [x] "+r"(xq), [n] "+r"(n), [a0] "+x"(a0), [a1] "+x"(a1), [a2] "+x"(a2),
          [a3] "+x"(a3), [a4] "+x"(a4), [a5] "+x"(a5), [a6] "+x"(a6), [a7] "+x"(a7),
          [a8] "+x"(a8), [a9] "+x"(a9), [a10] "+x"(a10), [a11] "+x"(a11)
        :
        : "xmm12", "xmm13", "xmm14", "xmm15", "cc", "memory");
#undef UNDRIVEN_QCOL
    acc[0][0] = a0, acc[0][1] = a1, acc[1][0] = a2, acc[1][1] = a3, acc[2][0] = a4;
    acc[2][1] = a5, acc[3][0] = a6, acc[3][1] = a7, acc[4][0] = a8, acc[4][1] = a9;
    acc[5][0] = a10, acc[5][1] = a11;
    pairs = 0;  // done
  }
  for (int p = 0; p < pairs; ++p, w += 2 * kRows, xq += 2 * kCols2) {
    const __m256i w0 = _mm256_load_si256(reinterpret_cast<const __m256i*>(w));
    const __m256i w1 = _mm256_load_si256(reinterpret_cast<const __m256i*>(w + 16));
#pragma GCC unroll 8
    for (int c = 0; c < C; ++c) {
      int32_t two;
      std::memcpy(&two, xq + 2 * c, sizeof(two));
      const __m256i xb = _mm256_set1_epi32(two);
      acc[c][0] = _mm256_add_epi32(acc[c][0], _mm256_madd_epi16(w0, xb));
      acc[c][1] = _mm256_add_epi32(acc[c][1], _mm256_madd_epi16(w1, xb));
    }
  }
  const __m256 s0 = _mm256_loadu_ps(wscale), s1 = _mm256_loadu_ps(wscale + 8);
  const __m256 zero = _mm256_setzero_ps();
#pragma GCC unroll 8
  for (int c = 0; c < C; ++c) {
    const __m256 sc = _mm256_set1_ps(sx[c]);
    __m256 a0 = _mm256_fmadd_ps(_mm256_cvtepi32_ps(acc[c][0]), _mm256_mul_ps(s0, sc),
                                _mm256_maskload_ps(bias + c * ldb, m0));
    __m256 a1 = _mm256_fmadd_ps(_mm256_cvtepi32_ps(acc[c][1]), _mm256_mul_ps(s1, sc),
                                _mm256_maskload_ps(bias + c * ldb + 8, m1));
    if (relu) {
      a0 = _mm256_max_ps(a0, zero);
      a1 = _mm256_max_ps(a1, zero);
    }
    _mm256_maskstore_ps(y + c * ldy, m0, a0);
    _mm256_maskstore_ps(y + c * ldy + 8, m1, a1);
  }
}

// TileQ<C> for C = 1 .. kCols2 columns, by C.
using TileQFn = void (*)(const int16_t*, int, const float*, const float*, int, const int16_t*,
                         const float*, float*, int, __m256i, __m256i, bool);
constexpr TileQFn kTilesQ[kCols2 + 1] = {nullptr,  TileQ<1>, TileQ<2>,     TileQ<3>,
                                         TileQ<4>, TileQ<5>, TileQ<kCols2>};
static_assert(kCols2 == 6, "kTilesQ lists TileQ<1 .. kCols2>");

// One fixed-point layer for B columns of packed quantised input, in blocks
// of columns as LinearAvx2.
UNDRIVEN_AVX2 void LinearInt16(const int16_t* w, const float* wscale, int pairs, const float* bias,
                               int ldb, int out, int panels, const int16_t* xq, const float* sx,
                               int B, float* y, int ldy, bool relu) {
  constexpr int kBlockCols = 48;  // a multiple of kCols2
  for (int b0 = 0; b0 < B; b0 += kBlockCols) {
    const int nb = std::min(kBlockCols, B - b0);
    for (int p = 0; p < panels; ++p) {
      for (int h = 0; h < 2; ++h) {
        const int rows = std::min(16, out - p * kRows - 16 * h);
        if (rows <= 0) break;
        const __m256i m0 = LaneMask(std::min(rows, 8)), m1 = LaneMask(std::max(rows - 8, 0));
        const int16_t* wp = w + static_cast<size_t>(p) * pairs * 2 * kRows + 32 * h;
        const float* sp = wscale + p * kRows + 16 * h;
        for (int b = b0; b < b0 + nb; b += kCols2) {
          const float* bb = bias + p * kRows + 16 * h + static_cast<size_t>(b) * ldb;
          const int16_t* xg = xq + QuantSlot(pairs, b, 0);
          float* yb = y + p * kRows + 16 * h + static_cast<size_t>(b) * ldy;
          kTilesQ[std::min(kCols2, b0 + nb - b)](wp, pairs, sp, bb, ldb, xg, sx + b, yb, ldy, m0,
                                                 m1, relu);
        }
      }
    }
  }
}

#undef UNDRIVEN_AVX2

// Where weight (row r of a panel, input i) sits in its fixed-point panel:
// half r / 16, row r % 16 of it, the pair's first or second input.
constexpr size_t Int16Slot(int pairs, int panel, int r, int i) {
  return (static_cast<size_t>(panel) * pairs + i / 2) * 2 * kRows + 32 * (r / 16) + 2 * (r % 16) +
         i % 2;
}

// Per-row scales and integers of w (out x in) for qw levels, as the
// fixed-point kernel stores them and Int16Reference uses them.
float RowScale(const Eigen::MatrixXf& w, int r, int qw) {
  const float m = w.row(r).cwiseAbs().maxCoeff();
  return m > 0 ? m / static_cast<float>(qw) : 0.0f;
}
int16_t QuantizeWeight(float v, float scale) {
  return scale > 0 ? static_cast<int16_t>(std::nearbyint(v / scale)) : 0;
}

}  // namespace

bool PackedMlp::CpuHasAvx512() {
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx512f");
}

bool PackedMlp::CpuHasAvx2() {
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
}

const char* PackedMlp::PrecisionName(Precision p) {
  switch (p) {
    case Precision::kFp32:
      return "fp32";
    case Precision::kBf16:
      return "bf16";
    case Precision::kInt16:
      return "int16";
  }
  return "?";
}

std::optional<PackedMlp::Precision> PackedMlp::PrecisionFromName(absl::string_view name) {
  for (Precision p : {Precision::kFp32, Precision::kBf16, Precision::kInt16})
    if (name == PrecisionName(p)) return p;
  return std::nullopt;
}

void PackedMlp::Int16Levels(int in, int* qa, int* qw) {
  int bits = 0;  // ceil(log2(in)): in <= 2^bits
  while ((1 << bits) < std::max(in, 1)) ++bits;
  // in * qa * qw < 2^bits * 2^ba * 2^bw = 2^31 with ba + bw = 31 - bits.
  const int total = 31 - bits;
  const int ba = std::min(15, total / 2), bw = std::min(15, total - ba);
  *qa = (1 << ba) - 1;
  *qw = (1 << bw) - 1;
}

Eigen::MatrixXf PackedMlp::Int16Reference(const Eigen::MatrixXf& w, const Eigen::VectorXf& b,
                                          const Eigen::MatrixXf& x) {
  int qa, qw;
  Int16Levels(static_cast<int>(w.cols()), &qa, &qw);
  Eigen::MatrixXf y(w.rows(), x.cols());
  for (Eigen::Index c = 0; c < x.cols(); ++c) {
    const float m = x.col(c).cwiseAbs().maxCoeff();
    const float sx = m > 0 ? m / static_cast<float>(qa) : 0.0f;
    const float inv = m > 0 ? static_cast<float>(qa) / m : 0.0f;
    for (Eigen::Index r = 0; r < w.rows(); ++r) {
      const float sw = RowScale(w, static_cast<int>(r), qw);
      int64_t sum = 0;
      for (Eigen::Index i = 0; i < w.cols(); ++i) {
        const int64_t xi = static_cast<int64_t>(std::nearbyint(x(i, c) * inv));
        sum += xi * QuantizeWeight(w(r, i), sw);
      }
      y(r, c) = static_cast<float>(sum) * (sw * sx) + b(r);
    }
  }
  return y;
}

float PackedMlp::RoundToBf16(float f) {
  const uint32_t u = static_cast<uint32_t>(ToBf16Bits(f)) << 16;
  float r;
  std::memcpy(&r, &u, sizeof(r));
  return r;
}

const char* PackedMlp::KernelName(Kernel k) {
  switch (k) {
    case Kernel::kAuto:
      return "auto";
    case Kernel::kEigen:
      return "eigen";
    case Kernel::kAvx512:
      return "avx512";
    case Kernel::kAvx2:
      return "avx2";
  }
  return "?";
}

std::optional<PackedMlp::Kernel> PackedMlp::KernelFromName(absl::string_view name) {
  for (Kernel k : {Kernel::kAuto, Kernel::kEigen, Kernel::kAvx512, Kernel::kAvx2})
    if (name == KernelName(k)) return k;
  return std::nullopt;
}

bool PackedMlp::CpuRuns(Kernel k) {
  return k == Kernel::kAvx512 ? CpuHasAvx512() : k == Kernel::kAvx2 ? CpuHasAvx2() : true;
}

PackedMlp::PackedMlp(const Mlp& net, Kernel kernel, Precision precision) : net_(net) {
  switch (kernel) {
    case Kernel::kEigen:
      kernel_ = Kernel::kEigen;
      break;
    case Kernel::kAvx512:
    case Kernel::kAvx2:
      kernel_ = CpuRuns(kernel) ? kernel : Kernel::kEigen;
      break;
    case Kernel::kAuto:
      kernel_ = CpuHasAvx512() ? Kernel::kAvx512 : CpuHasAvx2() ? Kernel::kAvx2 : Kernel::kEigen;
      break;
  }
  if (kernel_ == Kernel::kEigen) return;
  if (precision == Precision::kInt16) {
    kernel_ = Kernel::kAvx2;  // the fixed-point kernel is AVX2 (every AVX-512 CPU has it)
    precision_ = Precision::kInt16;
  } else {
    precision_ = kernel_ == Kernel::kAvx512 ? precision : Precision::kFp32;
  }
  for (int l = 0; l < net.num_layers(); ++l) {
    const Eigen::MatrixXf& W = net.weight(l);
    const Eigen::MatrixXf& b = net.bias(l);
    Layer L;
    L.in = static_cast<int>(W.cols());
    L.out = static_cast<int>(W.rows());
    L.panels = (L.out + kRows - 1) / kRows;
    const size_t n = static_cast<size_t>(L.panels) * L.in * kRows;
    L.b = AlignedArray<float>(static_cast<size_t>(L.panels) * kRows);
    for (int o = 0; o < L.out; ++o) L.b.get()[o] = b(o, 0);
    if (precision_ == Precision::kInt16) {
      int qa, qw;
      Int16Levels(L.in, &qa, &qw);
      L.qa = static_cast<float>(qa);
      L.pairs = (L.in + 1) / 2;
      L.wq = AlignedArray<int16_t>(static_cast<size_t>(L.panels) * L.pairs * 2 * kRows);
      L.wscale = AlignedArray<float>(static_cast<size_t>(L.panels) * kRows);
      for (int o = 0; o < L.out; ++o) {
        const float s = RowScale(W, o, qw);
        L.wscale.get()[o] = s;
        for (int i = 0; i < L.in; ++i)
          L.wq.get()[Int16Slot(L.pairs, o / kRows, o % kRows, i)] = QuantizeWeight(W(o, i), s);
      }
      // kChunk columns in groups of kCols2 (QuantSlot), the last one partly used.
      quantized_size_ =
          std::max(quantized_size_,
                   static_cast<size_t>((kChunk + kCols2 - 1) / kCols2) * L.pairs * 2 * kCols2);
      layers_.push_back(std::move(L));
      continue;
    }
    if (precision_ == Precision::kBf16) {
      L.w16 = AlignedArray<uint16_t>(n);
    } else {
      L.w = AlignedArray<float>(n);
    }
    for (int p = 0; p < L.panels; ++p) {
      for (int i = 0; i < L.in; ++i) {
        for (int r = 0; r < kRows && p * kRows + r < L.out; ++r) {
          const size_t row = (static_cast<size_t>(p) * L.in + i) * kRows;
          const float v = W(p * kRows + r, i);
          if (L.w16) {
            L.w16.get()[row + Bf16Slot(r)] = ToBf16Bits(v);
          } else {
            L.w.get()[row + r] = v;
          }
        }
      }
    }
    layers_.push_back(std::move(L));
  }
}

ColBlock PackedMlp::Infer(const Eigen::Ref<const Eigen::MatrixXf>& x, Mlp::Workspace* ws,
                          const Eigen::MatrixXf* first_bias) const {
  if (kernel_ == Kernel::kEigen) return net_.Infer(x, ws, first_bias);
  const int B = static_cast<int>(x.cols());
  net_.Reserve(B, ws);  // no-op once the workspace fits
  if (ws->quantized.size() < quantized_size_) ws->quantized.resize(quantized_size_);
  if (precision_ == Precision::kInt16 && ws->scales.size() < kChunk) ws->scales.resize(kChunk);
  const int n = static_cast<int>(layers_.size());
  // Every layer for a chunk of columns before the next chunk: a chunk's
  // hidden activations stay in the core's cache (a whole large batch layer by
  // layer goes out to L3 and back between layers: measured at batch 1024 on a
  // 512 KiB-L2 core, 1.1x the per-frame time of batch 256). Hidden layers use
  // their buffers' first columns; the last writes its chunk's place.
  for (int c0 = 0; c0 < B; c0 += kChunk) {
    const int nc = std::min(kChunk, B - c0);
    for (int l = 0; l < n; ++l) {
      const Layer& L = layers_[l];
      const bool last = l + 1 == n;
      const Activation act = last ? net_.output_activation() : net_.hidden_activation();
      const bool relu = act == Activation::kRelu;
      const int ldx =
          l == 0 ? static_cast<int>(x.outerStride()) : static_cast<int>(ws->buffers[l - 1].rows());
      const float* in =
          l == 0 ? x.data() + static_cast<size_t>(c0) * ldx : ws->buffers[l - 1].data();
      Eigen::MatrixXf& ybuf = ws->buffers[l];
      const int ldy = static_cast<int>(ybuf.rows());
      const int ycol = last ? c0 : 0;
      float* y = ybuf.data() + static_cast<size_t>(ycol) * ldy;
      const bool per_column = l == 0 && first_bias != nullptr;
      const int ldb = per_column ? static_cast<int>(first_bias->rows()) : 0;
      const float* bias =
          per_column ? first_bias->data() + static_cast<size_t>(c0) * ldb : L.b.get();
      if (L.wq) {
        QuantizeColumns(in, ldx, L.in, nc, L.qa, L.pairs, ws->quantized.data(), ws->scales.data());
        LinearInt16(L.wq.get(), L.wscale.get(), L.pairs, bias, ldb, L.out, L.panels,
                    ws->quantized.data(), ws->scales.data(), nc, y, ldy, relu);
      } else if (kernel_ == Kernel::kAvx2) {
        LinearAvx2(L.w.get(), bias, ldb, L.in, L.out, L.panels, in, ldx, nc, y, ldy, relu);
      } else if (L.w16) {
        LinearAvx512(L.w16.get(), bias, ldb, L.in, L.out, L.panels, in, ldx, nc, y, ldy, relu);
      } else {
        LinearAvx512(L.w.get(), bias, ldb, L.in, L.out, L.panels, in, ldx, nc, y, ldy, relu);
      }
      if (!relu && act != Activation::kIdentity) Activate(act, ybuf.middleCols(ycol, nc));
    }
  }
  return ws->buffers[n - 1].leftCols(B);
}

}  // namespace undriven
