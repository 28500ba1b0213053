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
