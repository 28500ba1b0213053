// The inference path allocates nothing per frame: malloc is interposed and
// counted while Mlp::Infer, PackedMlp::Infer and LowLevelPolicy::Step run at
// serving batch sizes.
#include <atomic>
#include <cstdlib>
#include <memory>
#include <utility>
#include <vector>

#include "engine/nn/mlp.h"
#include "engine/nn/packed_mlp.h"
#include "engine/policy/policy.h"
#include "gtest/gtest.h"
#include "malloc_counter.h"

namespace undriven {
namespace {

TEST(MlpInfer, AllocatesNothingAfterWarmUp) {
  UNDRIVEN_NEED_MALLOC_COUNT();
  Rng rng(1);
  // The shapes of a VQ-VAE decoder and of a policy network.
  Mlp small({16, 256, 256, 61}, Activation::kRelu, Activation::kIdentity, &rng);
  Mlp wide({600, 512, 512, 136}, Activation::kRelu, Activation::kTanh, &rng);
  for (Mlp* mlp : {&small, &wide}) {
    for (int batch : {1, 8, 64, 256}) {
      SCOPED_TRACE(batch);
      Mlp::Workspace ws;
      mlp->Reserve(batch, &ws);
      Eigen::MatrixXf x = Eigen::MatrixXf::Random(mlp->in_dim(), batch);
      float sink = mlp->Infer(x, &ws)(0, 0);  // warm-up
      g_mallocs = 0;
      g_counting = true;
      for (int i = 0; i < 20; ++i) sink += mlp->Infer(x, &ws)(0, 0);
      g_counting = false;
      EXPECT_EQ(g_mallocs.load(), 0) << "mallocs in 20 inference calls";
      EXPECT_TRUE(std::isfinite(sink));
    }
  }
}

TEST(PackedMlpInfer, AllocatesNothingAfterWarmUp) {
  UNDRIVEN_NEED_MALLOC_COUNT();
  Rng rng(2);
  Mlp net({581, 256, 256, 61}, Activation::kRelu, Activation::kTanh, &rng);
  for (PackedMlp::Kernel k : {PackedMlp::Kernel::kEigen, PackedMlp::Kernel::kAuto}) {
    PackedMlp packed(net, k);
    SCOPED_TRACE(PackedMlp::KernelName(packed.kernel()));
    for (int batch : {1, 8, 64, 256}) {
      Mlp::Workspace ws;
      Eigen::MatrixXf x = Eigen::MatrixXf::Random(net.in_dim(), batch);
      float sink = packed.Infer(x, &ws)(0, 0);  // warm-up sizes the workspace
      g_mallocs = 0;
      g_counting = true;
      for (int i = 0; i < 20; ++i) sink += packed.Infer(x, &ws)(0, 0);
      g_counting = false;
      EXPECT_EQ(g_mallocs.load(), 0) << "mallocs in 20 inference calls at batch " << batch;
      EXPECT_TRUE(std::isfinite(sink));
    }
  }
}

TEST(PolicyStep, AllocatesNothingAfterWarmUp) {
  // The whole serving step (input assembly, per-token first-layer bias, the
  // network, window update), with each kernel and weight precision.
  UNDRIVEN_NEED_MALLOC_COUNT();
  Rng rng(3);
  VqVaeConfig vc;
  vc.dim = 61;
  vc.latent = 16;
  vc.codebook_size = 64;
  vc.hidden = 64;
  auto vq = std::make_shared<const VqVae>(vc, &rng);
  PolicyConfig pc;
  pc.dim = 61;
  pc.latent = 16;
  const Mlp net = MakePolicyNet(pc, &rng);
  for (PackedMlp::Kernel k : {PackedMlp::Kernel::kEigen, PackedMlp::Kernel::kAuto}) {
    for (auto [prec, rank] : {std::pair{PackedMlp::Precision::kFp32, PolicyLowRank{}},
                              std::pair{PackedMlp::Precision::kBf16, PolicyLowRank{}},
                              std::pair{PackedMlp::Precision::kFp32, PolicyLowRank{48, 0}},
                              std::pair{PackedMlp::Precision::kFp32, PolicyLowRank{48, 32}},
                              std::pair{PackedMlp::Precision::kFp32, PolicyLowRank{0, 32}}}) {
      LowLevelPolicy p(pc, vq, net, Eigen::VectorXf::Constant(61, 0.1f),
                       Eigen::VectorXf::Constant(61, -3), Eigen::VectorXf::Constant(61, 3), k, prec,
                       rank);
      ASSERT_EQ(p.window_rank(), rank.window);
      ASSERT_EQ(p.hidden_rank(), rank.hidden);
      SCOPED_TRACE(testing::Message()
                   << PackedMlp::KernelName(p.kernel()) << " "
                   << PackedMlp::PrecisionName(p.precision()) << " " << DescribeLowRank(p));
      for (int batch : {1, 8, 64}) {
        std::vector<PolicyState> states;
        for (int i = 0; i < batch; ++i) states.push_back(p.NewState(i + 1, i % 64, {}));
        std::vector<PolicyState*> ptrs;
        for (PolicyState& s : states) ptrs.push_back(&s);
        LowLevelPolicy::Workspace ws;
        Eigen::MatrixXf out(61, batch);
        p.Step(ptrs, &ws, &out);  // warm-up sizes the workspace
        g_mallocs = 0;
        g_counting = true;
        for (int i = 0; i < 25; ++i) {  // crosses a noise resample (every 10 frames)
          for (PolicyState& s : states) s.token = (s.token + 1) % 64;
          p.Step(ptrs, &ws, &out);
        }
        g_counting = false;
        EXPECT_EQ(g_mallocs.load(), 0) << "mallocs in 25 steps at batch " << batch;
        EXPECT_TRUE(out.allFinite());
      }
    }
  }
}

TEST(MlpInfer, CounterSeesAllocations) {
  UNDRIVEN_NEED_MALLOC_COUNT();
  // Guards the test above against an interposer that counts nothing.
  g_mallocs = 0;
  g_counting = true;
  Eigen::MatrixXf* m = new Eigen::MatrixXf(100, 100);
  g_counting = false;
  delete m;
  EXPECT_GE(g_mallocs.load(), 1);
}

}  // namespace
}  // namespace undriven
