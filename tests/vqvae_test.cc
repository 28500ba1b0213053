#include "engine/vqvae/vqvae.h"

#include "engine/vqvae/trainer.h"
#include "gtest/gtest.h"

namespace undriven {
namespace {

// Frames from `clusters` well separated Gaussian blobs in `dim` dimensions.
Eigen::MatrixXf Blobs(int clusters, int per_cluster, int dim, uint64_t seed) {
  Rng rng(seed);
  Eigen::MatrixXf centres(dim, clusters);
  for (int i = 0; i < centres.size(); ++i) centres.data()[i] = static_cast<float>(3 * rng.Normal());
  Eigen::MatrixXf x(dim, clusters * per_cluster);
  for (int c = 0; c < clusters; ++c) {
    for (int j = 0; j < per_cluster; ++j) {
      for (int k = 0; k < dim; ++k) {
        x(k, c * per_cluster + j) = centres(k, c) + 0.1f * static_cast<float>(rng.Normal());
      }
    }
  }
  return x;
}

VqVaeConfig SmallConfig(int dim, int K) {
  VqVaeConfig c;
  c.dim = dim;
  c.latent = 4;
  c.codebook_size = K;
  c.hidden = 32;
  c.layers = 1;
  return c;
}

TEST(VqVae, QuantizeAssignsTheNearestCode) {
  Rng rng(1);
  VqVae m(SmallConfig(3, 4), &rng);
  Eigen::MatrixXf z = m.codebook_values();
  z.col(2) = m.codebook_values().col(1) + Eigen::VectorXf::Constant(4, 1e-3f);
  std::vector<int> tokens;
  std::vector<float> dist;
  m.Quantize(z, &tokens, &dist);
  EXPECT_EQ(tokens, (std::vector<int>{0, 1, 1, 3}));
  EXPECT_NEAR(dist[2], 4e-6f, 1e-6f);
  EXPECT_NEAR(dist[0], 0.0f, 1e-5f);
}

TEST(VqVaeTrainer, LearnsClusteredDataAndUsesItsCodes) {
  Eigen::MatrixXf x = Blobs(8, 256, 6, 3);
  Rng rng(2);
  VqVae m(SmallConfig(6, 8), &rng);
  VqVaeTrainer t(&m, {.batch = 64, .lr = 3e-3f, .seed = 4, .reseed_window = 20});
  VqVaeEpochStats first = t.RunEpoch(x), last;
  for (int e = 0; e < 15; ++e) last = t.RunEpoch(x);
  EXPECT_LT(last.recon_mse, 0.5 * first.recon_mse);
  EXPECT_LT(last.recon_mse, 0.2);
  EXPECT_GE(last.codes_used, 7);
  EXPECT_GT(last.perplexity, 5.0);
}

TEST(VqVaeTrainer, ReseedsCodesThatCollapsed) {
  Eigen::MatrixXf x = Blobs(16, 64, 6, 5);
  Rng rng(2);
  VqVae m(SmallConfig(6, 16), &rng);
  VqVaeTrainer t(&m, {.batch = 64, .lr = 3e-3f, .seed = 4, .reseed_window = 4});
  t.RunEpoch(x);
  // Collapse every code onto one point: all frames pick code 0, the rest die.
  m.codebook().value.colwise() = Eigen::VectorXf::Constant(4, 100.0f);
  m.codebook().value.col(0).setZero();
  VqVaeEpochStats s = t.RunEpoch(x);
  EXPECT_GE(s.reseeded, 10);
  for (int e = 0; e < 5; ++e) s = t.RunEpoch(x);
  EXPECT_GE(s.codes_used, 12);
}

TEST(VqVaeTrainer, DeterministicForASeedAndResumable) {
  Eigen::MatrixXf x = Blobs(4, 128, 5, 7);
  auto train = [&](int epochs) {
    Rng rng(11);
    auto m = std::make_unique<VqVae>(SmallConfig(5, 8), &rng);
    auto t = std::make_unique<VqVaeTrainer>(m.get(), VqVaeTrainOptions{.batch = 32, .seed = 9});
    for (int e = 0; e < epochs; ++e) t->RunEpoch(x);
    return std::make_pair(std::move(m), std::move(t));
  };
  auto [a, ta] = train(4);
  auto [b, tb] = train(4);
  EXPECT_EQ(a->codebook_values(), b->codebook_values());
  // Interrupt after 2 epochs, save, load into a fresh model, run 2 more.
  auto [c, tc] = train(2);
  Checkpoint ck;
  ck.spec.names.assign(5, "f");
  c->SaveTo(&ck);
  tc->SaveState(&ck);
  absl::StatusOr<VqVae> d = VqVae::FromCheckpoint(ck);
  ASSERT_TRUE(d.ok()) << d.status();
  VqVaeTrainer td(&*d, {.batch = 32, .seed = 9});
  ASSERT_TRUE(td.LoadState(ck).ok());
  EXPECT_EQ(td.epochs_done(), 2);
  td.RunEpoch(x);
  td.RunEpoch(x);
  EXPECT_TRUE(d->codebook_values().isApprox(a->codebook_values(), 1e-5f));
}

TEST(VqVaeConfig, RejectsNonsense) {
  VqVaeConfig c = SmallConfig(5, 1);
  EXPECT_FALSE(c.Validate().ok());
  c = SmallConfig(0, 8);
  EXPECT_FALSE(c.Validate().ok());
  EXPECT_TRUE(SmallConfig(5, 8).Validate().ok());
}

}  // namespace
}  // namespace undriven
