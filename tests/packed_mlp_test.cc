// The AVX-512 packed inference kernel against the Eigen reference
// (Mlp::Forward), over shapes that exercise every tail: inputs not a multiple
// of the unroll, outputs not a multiple of the 32-row panel (and below 16),
// batches of every column-tile remainder, every activation.
#include "engine/nn/packed_mlp.h"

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

class PackedMlpTest : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!PackedMlp::CpuHasAvx512()) {
      GTEST_SKIP()
          << "this CPU has no AVX-512F; the serving step uses the Eigen path, tested in nn_test";
    }
  }
};

TEST_F(PackedMlpTest, MatchesEigenOverShapesAndBatches) {
  Rng rng(11);
  const std::vector<std::vector<int>> shapes = {{5, 16, 4},       {581, 256, 256, 61},
                                                {37, 33, 31, 17}, {3, 1},
                                                {64, 48, 136},    {1256, 256, 256, 136}};
  for (const auto& sizes : shapes) {
    Mlp mlp(sizes, Activation::kRelu, Activation::kTanh, &rng);
    // Non-zero biases, so the bias path is checked too.
    TensorMap t;
    mlp.SaveTo(&t);
    for (auto& [name, m] : t) {
      if (name.back() == 'b') m.setRandom();
    }
    ASSERT_TRUE(mlp.LoadFrom(t).ok());
    PackedMlp packed(mlp);
    ASSERT_EQ(packed.kernel(), PackedMlp::Kernel::kAvx512);
    Mlp::Workspace ws;
    for (int b : {1, 2, 3, 4, 5, 6, 7, 8, 9, 15, 16, 17, 64, 100, 256}) {
      SCOPED_TRACE(testing::Message() << "shape " << sizes.front() << "->" << sizes.back());
      ExpectMatchesForward(mlp, packed, b, &ws);
    }
  }
}

TEST_F(PackedMlpTest, EveryActivation) {
  for (Activation hidden : {Activation::kIdentity, Activation::kRelu, Activation::kLeakyRelu,
                            Activation::kTanh, Activation::kSigmoid, Activation::kElu}) {
    Rng rng(3);
    Mlp mlp({20, 40, 9}, hidden, hidden, &rng);
    PackedMlp packed(mlp);
    Mlp::Workspace ws;
    SCOPED_TRACE(ActivationName(hidden));
    ExpectMatchesForward(mlp, packed, 5, &ws);
    ExpectMatchesForward(mlp, packed, 13, &ws);
  }
}

TEST_F(PackedMlpTest, SharesAWorkspaceWithOtherShapes) {
  Rng rng(4);
  Mlp a({5, 16, 16, 4}, Activation::kRelu, Activation::kIdentity, &rng);
  Mlp b({70, 50, 9}, Activation::kRelu, Activation::kIdentity, &rng);
  PackedMlp pa(a), pb(b);
  Mlp::Workspace ws;
  for (int round = 0; round < 3; ++round) {
    ExpectMatchesForward(a, pa, 8, &ws);
    ExpectMatchesForward(b, pb, 3, &ws);
    ExpectMatchesForward(a, pa, 1, &ws);
  }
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
  EXPECT_EQ(autok.kernel(),
            PackedMlp::CpuHasAvx512() ? PackedMlp::Kernel::kAvx512 : PackedMlp::Kernel::kEigen);
}

}  // namespace
}  // namespace undriven
