// The packed inference kernels (AVX-512, AVX2 + FMA: each one this CPU
// runs) against the Eigen reference (Mlp::Forward), over shapes that exercise
// every tail: inputs not a multiple of the unroll, outputs not a multiple of
// the 32-row panel (and below 16 and 8), batches of every column-tile
// remainder, every activation.
#include "engine/nn/packed_mlp.h"

#include <cmath>
#include <vector>

#include "gtest/gtest.h"

namespace undriven {
namespace {

void ExpectMatchesForward(const Mlp& mlp, const PackedMlp& packed, int batch, Mlp::Workspace* ws) {
  Eigen::MatrixXf x = Eigen::MatrixXf::Random(mlp.in_dim(), batch);
  Mlp::Cache c;
  Eigen::MatrixXf want = mlp.Forward(x, &c);
  Eigen::MatrixXf got = packed.Infer(x, ws);
  ASSERT_EQ(got.rows(), want.rows());
  ASSERT_EQ(got.cols(), want.cols());
  const float err = (got - want).cwiseAbs().maxCoeff();
  EXPECT_LE(err, 1e-5f * std::max(1.0f, want.cwiseAbs().maxCoeff())) << "batch " << batch;
}

void RandomizeBiases(Mlp* mlp) {
  for (Param* p : mlp->Params()) {
    if (p->name.back() == 'b') p->value.setRandom();
  }
}

// The packed kernels this CPU runs (the tests skip where it runs none).
std::vector<PackedMlp::Kernel> PackedKernels() {
  std::vector<PackedMlp::Kernel> k;
  if (PackedMlp::CpuHasAvx512()) k.push_back(PackedMlp::Kernel::kAvx512);
  if (PackedMlp::CpuHasAvx2()) k.push_back(PackedMlp::Kernel::kAvx2);
  return k;
}

class PackedMlpTest : public ::testing::Test {
 protected:
  void SetUp() override {
    if (PackedKernels().empty()) {
      GTEST_SKIP() << "this CPU has neither AVX-512F nor AVX2 + FMA; the serving step uses "
                      "the Eigen path, tested in nn_test";
    }
  }
};

TEST_F(PackedMlpTest, MatchesEigenOverShapesAndBatches) {
  Rng rng(11);
  const std::vector<std::vector<int>> shapes = {
      {5, 16, 4},    {581, 256, 256, 61},   {37, 33, 31, 17}, {3, 1},
      {64, 48, 136}, {1256, 256, 256, 136}, {9, 7, 40, 25}};
  for (PackedMlp::Kernel kernel : PackedKernels()) {
    for (const auto& sizes : shapes) {
      Mlp mlp(sizes, Activation::kRelu, Activation::kTanh, &rng);
      RandomizeBiases(&mlp);  // so the bias path is checked too
      PackedMlp packed(mlp, kernel);
      ASSERT_EQ(packed.kernel(), kernel);
      Mlp::Workspace ws;
      for (int b :
           {1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 15, 16, 17, 47, 48, 49, 64, 100, 256, 300}) {
        SCOPED_TRACE(testing::Message() << PackedMlp::KernelName(kernel) << " shape "
                                        << sizes.front() << "->" << sizes.back());
        ExpectMatchesForward(mlp, packed, b, &ws);
      }
    }
  }
}

TEST_F(PackedMlpTest, EveryActivation) {
  for (PackedMlp::Kernel kernel : PackedKernels()) {
    for (Activation hidden : {Activation::kIdentity, Activation::kRelu, Activation::kLeakyRelu,
                              Activation::kTanh, Activation::kSigmoid, Activation::kElu}) {
      Rng rng(3);
      Mlp mlp({20, 40, 9}, hidden, hidden, &rng);
      PackedMlp packed(mlp, kernel);
      Mlp::Workspace ws;
      SCOPED_TRACE(testing::Message()
                   << PackedMlp::KernelName(kernel) << " " << ActivationName(hidden));
      ExpectMatchesForward(mlp, packed, 5, &ws);
      ExpectMatchesForward(mlp, packed, 13, &ws);
    }
  }
}

TEST_F(PackedMlpTest, SharesAWorkspaceWithOtherShapes) {
  Rng rng(4);
  Mlp a({5, 16, 16, 4}, Activation::kRelu, Activation::kIdentity, &rng);
  Mlp b({70, 50, 9}, Activation::kRelu, Activation::kIdentity, &rng);
  for (PackedMlp::Kernel kernel : PackedKernels()) {
    SCOPED_TRACE(PackedMlp::KernelName(kernel));
    PackedMlp pa(a, kernel), pb(b, kernel);
    Mlp::Workspace ws;
    for (int round = 0; round < 3; ++round) {
      ExpectMatchesForward(a, pa, 8, &ws);
      ExpectMatchesForward(b, pb, 3, &ws);
      ExpectMatchesForward(a, pa, 1, &ws);
    }
  }
}

// A copy of `mlp` with every weight rounded to bfloat16 (biases untouched).
Mlp RoundedToBf16(const Mlp& mlp) {
  Mlp r = mlp;
  TensorMap t;
  r.SaveTo(&t);
  for (auto& [name, m] : t) {
    if (name.back() == 'w') m = m.unaryExpr([](float v) { return PackedMlp::RoundToBf16(v); });
  }
  EXPECT_TRUE(r.LoadFrom(t).ok());
  return r;
}

TEST_F(PackedMlpTest, Bf16WeightsComputeTheRoundedNetworkInFp32) {
  if (!PackedMlp::CpuHasAvx512()) GTEST_SKIP() << "bf16 weights need the AVX-512 kernel";
  Rng rng(12);
  for (const std::vector<int>& sizes :
       std::vector<std::vector<int>>{{37, 33, 31, 17}, {488 + 16, 256, 256, 61}}) {
    Mlp mlp(sizes, Activation::kRelu, Activation::kTanh, &rng);
    RandomizeBiases(&mlp);
    PackedMlp bf16(mlp, PackedMlp::Kernel::kAuto, PackedMlp::Precision::kBf16);
    ASSERT_EQ(bf16.precision(), PackedMlp::Precision::kBf16);
    const Mlp rounded = RoundedToBf16(mlp);
    Mlp::Workspace ws;
    for (int b : {1, 2, 3, 7, 8, 9, 64}) {
      SCOPED_TRACE(testing::Message() << "shape " << sizes.front() << " batch " << b);
      // Exactly the rounded network, up to summation order...
      ExpectMatchesForward(rounded, bf16, b, &ws);
      // ...which is near the fp32 one: |dW| <= 2^-8 |W| per weight.
      Eigen::MatrixXf x = Eigen::MatrixXf::Random(mlp.in_dim(), b);
      Mlp::Cache c;
      const Eigen::MatrixXf want = mlp.Forward(x, &c);
      const float err = (Eigen::MatrixXf(bf16.Infer(x, &ws)) - want).cwiseAbs().maxCoeff();
      EXPECT_GT(err, 0.0f) << "bf16 weights must differ from fp32 somewhere";
      EXPECT_LT(err, 2e-2f);
    }
  }
}

// The fixed-point network computed layer by layer from Int16Reference (the
// definition), each layer's activation applied in fp32.
Eigen::MatrixXf Int16Forward(const Mlp& mlp, const Eigen::MatrixXf& x,
                             const Eigen::MatrixXf* first_bias = nullptr) {
  Eigen::MatrixXf h = x;
  for (int l = 0; l < mlp.num_layers(); ++l) {
    const Eigen::VectorXf b = mlp.bias(l).col(0);
    Eigen::MatrixXf y = PackedMlp::Int16Reference(mlp.weight(l), b, h);
    if (l == 0 && first_bias != nullptr) {  // the column's bias instead of the layer's
      y.colwise() -= b;
      y += first_bias->leftCols(x.cols());
    }
    Activate(l + 1 == mlp.num_layers() ? mlp.output_activation() : mlp.hidden_activation(), y);
    h = std::move(y);
  }
  return h;
}

TEST(PackedMlp, Int16LevelsNeverOverflowAnInt32Sum) {
  for (int in : {1, 2, 3, 7, 16, 61, 64, 80, 256, 257, 581, 1256, 4096, 100000}) {
    int qa = 0, qw = 0;
    PackedMlp::Int16Levels(in, &qa, &qw);
    SCOPED_TRACE(in);
    EXPECT_LE(qa, 32767);
    EXPECT_LE(qw, 32767);
    EXPECT_LT(static_cast<int64_t>(in) * qa * qw, int64_t{1} << 31);  // a worst-case sum fits
    // ... and with one more bit for either it might not: the levels are as fine as that allows.
    if (qa < 32767) {
      EXPECT_GE(static_cast<int64_t>(in) * (2 * qa + 1) * qw, int64_t{1} << 30);
    }
  }
  int qa = 0, qw = 0;
  PackedMlp::Int16Levels(581, &qa, &qw);  // the face's first layer
  EXPECT_EQ(qa, 1023);
  EXPECT_EQ(qw, 2047);
  EXPECT_EQ(PackedMlp::PrecisionFromName("int16"), PackedMlp::Precision::kInt16);
  EXPECT_FALSE(PackedMlp::PrecisionFromName("int8").has_value());
}

TEST(PackedMlp, Int16ReferenceIsTheFixedPointDefinition) {
  // A 1 x 3 layer worked by hand: qa = qw = 8191 for 3 inputs (3 * 8191 *
  // 16383 < 2^31 is 14 / 15 bits; Int16Levels says which) — check against
  // the definition with those levels.
  int qa = 0, qw = 0;
  PackedMlp::Int16Levels(3, &qa, &qw);
  Eigen::MatrixXf w(1, 3);
  w << 0.5f, -0.25f, 0.125f;
  Eigen::VectorXf b(1);
  b << 1.0f;
  Eigen::MatrixXf x(3, 1);
  x << 2.0f, 1.0f, -0.3f;
  const float sw = 0.5f / qw, sx = 2.0f / qa;
  const int64_t sum = static_cast<int64_t>(qw) * qa +
                      static_cast<int64_t>(std::nearbyint(-0.25f / sw)) *
                          static_cast<int64_t>(std::nearbyint(1.0f * (qa / 2.0f))) +
                      static_cast<int64_t>(std::nearbyint(0.125f / sw)) *
                          static_cast<int64_t>(std::nearbyint(-0.3f * (qa / 2.0f)));
  const Eigen::MatrixXf y = PackedMlp::Int16Reference(w, b, x);
  EXPECT_FLOAT_EQ(y(0, 0), static_cast<float>(sum) * (sw * sx) + 1.0f);
  EXPECT_NEAR(y(0, 0), 0.5f * 2 - 0.25f - 0.125f * 0.3f + 1.0f, 1e-3f);
  // A zero column gives the bias.
  EXPECT_EQ(PackedMlp::Int16Reference(w, b, Eigen::MatrixXf::Zero(3, 1))(0, 0), 1.0f);
}

TEST_F(PackedMlpTest, Int16ComputesTheFixedPointNetwork) {
  if (!PackedMlp::CpuHasAvx2()) GTEST_SKIP() << "int16 needs the AVX2 kernel";
  Rng rng(21);
  const std::vector<std::vector<int>> shapes = {{5, 16, 4}, {581, 256, 256, 61}, {37, 33, 31, 17},
                                                {3, 1},     {64, 48, 136},       {9, 7, 40, 25}};
  for (const auto& sizes : shapes) {
    Mlp mlp(sizes, Activation::kRelu, Activation::kTanh, &rng);
    RandomizeBiases(&mlp);
    for (PackedMlp::Kernel kernel : PackedKernels()) {
      PackedMlp packed(mlp, kernel, PackedMlp::Precision::kInt16);
      ASSERT_EQ(packed.precision(), PackedMlp::Precision::kInt16);
      ASSERT_EQ(packed.kernel(), PackedMlp::Kernel::kAvx2) << "int16 is the AVX2 kernel";
      Mlp::Workspace ws;
      for (int b : {1, 2, 3, 5, 6, 7, 11, 12, 13, 47, 48, 49, 100, 129, 300}) {
        SCOPED_TRACE(testing::Message()
                     << "shape " << sizes.front() << "->" << sizes.back() << " batch " << b);
        Eigen::MatrixXf x = Eigen::MatrixXf::Random(mlp.in_dim(), b) * 3.0f;
        x.col(0).setZero();  // a zero column: its scale is 0
        const Eigen::MatrixXf got = packed.Infer(x, &ws);
        const Eigen::MatrixXf want = Int16Forward(mlp, x);
        // Exact integer sums; only the float epilogue may round differently
        // (one ulp can move a later layer's quantised input by one step).
        EXPECT_LE((got - want).cwiseAbs().maxCoeff(),
                  1e-4f * std::max(1.0f, want.cwiseAbs().maxCoeff()));
        // And close to fp32: half a step per weight and input.
        Mlp::Cache cache;
        const Eigen::MatrixXf exact = mlp.Forward(x, &cache);
        EXPECT_LE((got - exact).cwiseAbs().maxCoeff(),
                  1e-2f * std::max(1.0f, exact.cwiseAbs().maxCoeff()));
      }
    }
  }
}

TEST_F(PackedMlpTest, Int16PerColumnBiasAndActivations) {
  if (!PackedMlp::CpuHasAvx2()) GTEST_SKIP() << "int16 needs the AVX2 kernel";
  for (Activation act :
       {Activation::kIdentity, Activation::kRelu, Activation::kTanh, Activation::kElu}) {
    Rng rng(22);
    Mlp mlp({21, 40, 33, 5}, act, Activation::kIdentity, &rng);
    RandomizeBiases(&mlp);
    PackedMlp packed(mlp, PackedMlp::Kernel::kAuto, PackedMlp::Precision::kInt16);
    for (int b : {1, 4, 11}) {
      SCOPED_TRACE(testing::Message() << ActivationName(act) << " batch " << b);
      const Eigen::MatrixXf x = Eigen::MatrixXf::Random(21, b);
      const Eigen::MatrixXf bias = Eigen::MatrixXf::Random(40, b + 3);
      Mlp::Workspace ws;
      const Eigen::MatrixXf got = packed.Infer(x, &ws, &bias);
      // (Elu's exp may round one ulp apart in the two paths, which can move a
      // later layer's quantised input by one step.)
      EXPECT_LE((got - Int16Forward(mlp, x, &bias)).cwiseAbs().maxCoeff(), 1e-3f);
    }
  }
}

TEST(PackedMlp, Int16NeedsAnAvx2Cpu) {
  Rng rng(23);
  Mlp mlp({12, 32, 7}, Activation::kRelu, Activation::kTanh, &rng);
  PackedMlp eigen(mlp, PackedMlp::Kernel::kEigen, PackedMlp::Precision::kInt16);
  EXPECT_EQ(eigen.precision(), PackedMlp::Precision::kFp32) << "the Eigen path is fp32 only";
  EXPECT_EQ(eigen.kernel(), PackedMlp::Kernel::kEigen);
}

TEST_F(PackedMlpTest, PerColumnFirstLayerBias) {
  Rng rng(13);
  Mlp mlp({21, 40, 33, 5}, Activation::kRelu, Activation::kIdentity, &rng);
  for (PackedMlp::Kernel kernel : PackedKernels()) {
    SCOPED_TRACE(PackedMlp::KernelName(kernel));
    PackedMlp packed(mlp, kernel);
    for (int b : {1, 3, 8, 11}) {
      Eigen::MatrixXf x = Eigen::MatrixXf::Random(21, b);
      Eigen::MatrixXf bias =
          Eigen::MatrixXf::Random(40, b + 2);  // wider than the batch, as a workspace is
      Mlp::Workspace ws1, ws2;
      const Eigen::MatrixXf want = mlp.Infer(x, &ws1, &bias);
      // The Eigen path is the definition: layer 0 = W x + bias column.
      Eigen::MatrixXf h = (mlp.weight(0) * x + bias.leftCols(b)).cwiseMax(0.0f);
      h = (mlp.weight(1) * h).colwise() + mlp.bias(1).col(0);
      h = ((mlp.weight(2) * h.cwiseMax(0.0f)).colwise() + mlp.bias(2).col(0)).eval();
      ASSERT_LE((want - h).cwiseAbs().maxCoeff(), 1e-5f) << b;
      EXPECT_LE((Eigen::MatrixXf(packed.Infer(x, &ws2, &bias)) - want).cwiseAbs().maxCoeff(), 1e-5f)
          << b;
    }
  }
}

TEST(PackedMlp, Bf16Rounding) {
  EXPECT_EQ(PackedMlp::RoundToBf16(1.0f), 1.0f);
  EXPECT_EQ(PackedMlp::RoundToBf16(1.0f + 0x1p-7f), 1.0f + 0x1p-7f);      // representable
  EXPECT_EQ(PackedMlp::RoundToBf16(1.0f + 0x1p-8f), 1.0f);                // tie: to even
  EXPECT_EQ(PackedMlp::RoundToBf16(1.0f + 3 * 0x1p-8f), 1.0f + 0x1p-6f);  // tie: to even
  EXPECT_EQ(PackedMlp::RoundToBf16(-2.0f - 0x1p-7f), -2.0f);              // below half: down
  EXPECT_TRUE(std::isinf(PackedMlp::RoundToBf16(INFINITY)));
  EXPECT_TRUE(std::isnan(PackedMlp::RoundToBf16(NAN)));
  Rng rng(2);
  for (int i = 0; i < 10000; ++i) {
    const float v = static_cast<float>(rng.Normal() * 10);
    EXPECT_LE(std::abs(PackedMlp::RoundToBf16(v) - v), std::abs(v) * 0x1p-8f) << v;
  }
}

TEST(PackedMlp, Bf16NeedsTheAvx512Kernel) {
  Rng rng(6);
  Mlp mlp({12, 32, 7}, Activation::kRelu, Activation::kTanh, &rng);
  PackedMlp eigen(mlp, PackedMlp::Kernel::kEigen, PackedMlp::Precision::kBf16);
  EXPECT_EQ(eigen.precision(), PackedMlp::Precision::kFp32)
      << "the Eigen path has fp32 weights only";
  PackedMlp avx2(mlp, PackedMlp::Kernel::kAvx2, PackedMlp::Precision::kBf16);
  EXPECT_EQ(avx2.precision(), PackedMlp::Precision::kFp32) << "the AVX2 kernel has fp32 only";
}

TEST(PackedMlp, AKernelTheCpuLacksFallsBackToEigen) {
  Rng rng(7);
  Mlp mlp({12, 32, 7}, Activation::kRelu, Activation::kTanh, &rng);
  EXPECT_EQ(PackedMlp(mlp, PackedMlp::Kernel::kAvx512).kernel(),
            PackedMlp::CpuHasAvx512() ? PackedMlp::Kernel::kAvx512 : PackedMlp::Kernel::kEigen);
  EXPECT_EQ(PackedMlp(mlp, PackedMlp::Kernel::kAvx2).kernel(),
            PackedMlp::CpuHasAvx2() ? PackedMlp::Kernel::kAvx2 : PackedMlp::Kernel::kEigen);
  for (PackedMlp::Kernel k : {PackedMlp::Kernel::kAuto, PackedMlp::Kernel::kEigen,
                              PackedMlp::Kernel::kAvx512, PackedMlp::Kernel::kAvx2})
    EXPECT_EQ(PackedMlp::KernelFromName(PackedMlp::KernelName(k)), k);
  EXPECT_FALSE(PackedMlp::KernelFromName("sse").has_value());
  EXPECT_EQ(PackedMlp::CpuRuns(PackedMlp::Kernel::kAvx512), PackedMlp::CpuHasAvx512());
  EXPECT_TRUE(PackedMlp::CpuRuns(PackedMlp::Kernel::kEigen));
}

TEST(PackedMlp, EigenKernelIsTheReferencePath) {
  // Runs on every CPU: asking for Eigen gives Eigen, with Mlp::Infer's results.
  Rng rng(5);
  Mlp mlp({12, 32, 7}, Activation::kRelu, Activation::kTanh, &rng);
  PackedMlp packed(mlp, PackedMlp::Kernel::kEigen);
  EXPECT_EQ(packed.kernel(), PackedMlp::Kernel::kEigen);
  Mlp::Workspace ws1, ws2;
  Eigen::MatrixXf x = Eigen::MatrixXf::Random(12, 6);
  Eigen::MatrixXf want = mlp.Infer(x, &ws1);
  EXPECT_EQ(Eigen::MatrixXf(packed.Infer(x, &ws2)), want);
  PackedMlp autok(mlp);
  EXPECT_EQ(autok.kernel(), PackedMlp::CpuHasAvx512() ? PackedMlp::Kernel::kAvx512
                            : PackedMlp::CpuHasAvx2() ? PackedMlp::Kernel::kAvx2
                                                      : PackedMlp::Kernel::kEigen);
}

}  // namespace
}  // namespace undriven
