// The inference path allocates nothing per frame: malloc is interposed and
// counted while Mlp::Infer runs at serving batch sizes.
#include <dlfcn.h>

#include <atomic>
#include <cstdlib>

#include "engine/nn/mlp.h"
#include "engine/nn/packed_mlp.h"
#include "gtest/gtest.h"

namespace {
std::atomic<long> g_mallocs{0};
std::atomic<bool> g_counting{false};
}  // namespace

extern "C" void* __libc_malloc(size_t);
extern "C" void* malloc(size_t n) {
  if (g_counting.load(std::memory_order_relaxed)) g_mallocs.fetch_add(1, std::memory_order_relaxed);
  return __libc_malloc(n);
}

namespace undriven {
namespace {

TEST(MlpInfer, AllocatesNothingAfterWarmUp) {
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

TEST(MlpInfer, CounterSeesAllocations) {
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
