#include "engine/policy/policy.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <map>
#include <set>

#include "absl/strings/str_cat.h"
#include "engine/baselines/ar_baseline.h"
#include "engine/policy/generate.h"
#include "engine/policy/ppo_trainer.h"
#include "engine/policy/rollout_trainer.h"
#include "engine/tokens/token_prior_trainer.h"
#include "engine/tokens/token_source.h"
#include "engine/vqvae/trainer.h"
#include "gtest/gtest.h"

namespace undriven {
namespace {

// Small synthetic motion: 3 channels of slow sines with random phases.
std::vector<MotionClip> SineClips(int n, int frames, uint64_t seed) {
  Rng rng(seed);
  std::vector<MotionClip> clips;
  for (int c = 0; c < n; ++c) {
    MotionClip m;
    m.source = "sine" + std::to_string(c);
    m.frames.resize(3, frames);
    double ph[3] = {rng.Uniform() * 6, rng.Uniform() * 6, rng.Uniform() * 6};
    for (int t = 0; t < frames; ++t) {
      for (int k = 0; k < 3; ++k)
        m.frames(k, t) = static_cast<float>(std::sin(0.05 * (k + 1) * t + ph[k]));
    }
    clips.push_back(m);
  }
  return clips;
}

std::shared_ptr<const VqVae> TrainSmallVqVae(const std::vector<MotionClip>& clips) {
  VqVaeConfig vc;
  vc.dim = 3;
  vc.latent = 2;
  vc.codebook_size = 8;
  vc.hidden = 32;
  vc.layers = 1;
  Rng rng(2);
  VqVae m(vc, &rng);
  VqVaeTrainer t(&m, {.batch = 64, .lr = 3e-3f, .seed = 3, .reseed_window = 10});
  Eigen::MatrixXf all = ConcatFrames(clips);
  for (int e = 0; e < 30; ++e) t.RunEpoch(all);
  return std::make_shared<const VqVae>(m);
}

PolicyConfig SmallPolicy() {
  PolicyConfig pc;
  pc.dim = 3;
  pc.latent = 2;
  pc.window = 4;
  pc.noise_dim = 2;
  pc.hidden = 32;
  pc.layers = 2;
  return pc;
}

// An untrained VQ-VAE of SmallPolicy's shape (dim 3, latent 2, K = 8).
std::shared_ptr<const VqVae> UntrainedVqVae(Rng* rng) {
  VqVaeConfig vc;
  vc.dim = 3;
  vc.latent = 2;
  vc.codebook_size = 8;
  vc.hidden = 8;
  return std::make_shared<const VqVae>(vc, rng);
}

TEST(LowLevelPolicy, BatchedStepEqualsStepsOneByOne) {
  Rng rng(4);
  auto vq = UntrainedVqVae(&rng);
  PolicyConfig pc = SmallPolicy();
  LowLevelPolicy p(pc, vq, MakePolicyNet(pc, &rng), Eigen::VectorXf::Constant(3, 0.3f),
                   Eigen::VectorXf::Constant(3, -2), Eigen::VectorXf::Constant(3, 2));
  std::vector<PolicyState> batch, single;
  for (int i = 0; i < 3; ++i) {
    batch.push_back(p.NewState(10 + i, i, {}));
    single.push_back(p.NewState(10 + i, i, {}));
  }
  std::vector<PolicyState*> ptrs = {&batch[0], &batch[1], &batch[2]};
  LowLevelPolicy::Workspace ws, ws1;
  Eigen::MatrixXf out(3, 3), one(3, 1);
  for (int t = 0; t < 25; ++t) {
    p.Step(ptrs, &ws, &out);
    for (int i = 0; i < 3; ++i) {
      PolicyState* s = &single[i];
      p.Step(absl::MakeSpan(&s, 1), &ws1, &one);
      EXPECT_TRUE(one.col(0).isApprox(out.col(i), 1e-5f)) << "t=" << t << " i=" << i;
    }
  }
  // The range guard holds frames inside [lo - margin, hi + margin].
  EXPECT_LE(out.maxCoeff(), 2.0f + pc.clamp_margin + 1e-6f);
  // A state from frames keeps them as its window (the first column repeats to fill).
  Eigen::MatrixXf f(3, 2);
  f << 1, 2, 3, 4, 5, 6;
  PolicyState st = p.NewState(1, 0, f);
  EXPECT_EQ(st.window.col(0), f.col(0));
  EXPECT_EQ(st.window.col(3), f.col(1));
}

TEST(LowLevelPolicy, ServingKernelStepsLikeTheEigenPath) {
  // The serving step picks the AVX-512 kernel where the CPU has it (else the
  // AVX2 one); from the same states it must make the same frames as the
  // portable Eigen path.
  Rng rng(7);
  auto vq = UntrainedVqVae(&rng);
  PolicyConfig pc = SmallPolicy();
  Mlp net = MakePolicyNet(pc, &rng);
  const Eigen::VectorXf bound = Eigen::VectorXf::Constant(3, 0.3f);
  LowLevelPolicy fast(pc, vq, net, bound, Eigen::VectorXf::Constant(3, -2),
                      Eigen::VectorXf::Constant(3, 2));
  LowLevelPolicy ref(pc, vq, net, bound, Eigen::VectorXf::Constant(3, -2),
                     Eigen::VectorXf::Constant(3, 2), PackedMlp::Kernel::kEigen);
  EXPECT_EQ(ref.kernel(), PackedMlp::Kernel::kEigen);
  EXPECT_EQ(fast.kernel(), PackedMlp::CpuHasAvx512() ? PackedMlp::Kernel::kAvx512
                           : PackedMlp::CpuHasAvx2() ? PackedMlp::Kernel::kAvx2
                                                     : PackedMlp::Kernel::kEigen);
  std::vector<PolicyState> a, b;
  for (int i = 0; i < 11; ++i) {  // a full 8-column tile and a tail
    a.push_back(fast.NewState(20 + i, i % 8, {}));
    b.push_back(fast.NewState(20 + i, i % 8, {}));
  }
  std::vector<PolicyState*> pa, pb;
  for (int i = 0; i < 11; ++i) {
    pa.push_back(&a[i]);
    pb.push_back(&b[i]);
  }
  LowLevelPolicy::Workspace wa, wb;
  Eigen::MatrixXf oa(3, 11), ob(3, 11);
  for (int t = 0; t < 10; ++t) {
    fast.Step(pa, &wa, &oa);
    ref.Step(pb, &wb, &ob);
    ASSERT_LE((oa - ob).cwiseAbs().maxCoeff(), 1e-4f) << "t=" << t;
  }
}

TEST(LowLevelPolicy, AnInt16StepStaysNearTheFp32StepOverARollout) {
  // --weights=int16: the exact and the low-rank step, each in 16-bit fixed
  // point, against their fp32 form from the same states over 200 frames
  // (the rollout feeds each step's frames back: errors must not grow).
  if (!PackedMlp::CpuHasAvx2()) GTEST_SKIP() << "int16 needs the AVX2 kernel";
  Rng rng(17);
  auto vq = UntrainedVqVae(&rng);
  PolicyConfig pc = SmallPolicy();
  Mlp net = MakePolicyNet(pc, &rng);
  const Eigen::VectorXf bound = Eigen::VectorXf::Constant(3, 0.3f);
  for (int rank : {0, 3}) {
    SCOPED_TRACE(rank);
    const LowLevelPolicy::LowRank lr{.window = rank};
    LowLevelPolicy ref(pc, vq, net, bound, Eigen::VectorXf::Constant(3, -2),
                       Eigen::VectorXf::Constant(3, 2), PackedMlp::Kernel::kAuto,
                       PackedMlp::Precision::kFp32, lr);
    LowLevelPolicy q(pc, vq, net, bound, Eigen::VectorXf::Constant(3, -2),
                     Eigen::VectorXf::Constant(3, 2), PackedMlp::Kernel::kAuto,
                     PackedMlp::Precision::kInt16, lr);
    ASSERT_EQ(q.precision(), PackedMlp::Precision::kInt16);
    ASSERT_EQ(q.window_rank(), rank);
    std::vector<PolicyState> a, b;
    for (int i = 0; i < 13; ++i) {
      a.push_back(ref.NewState(40 + i, i % 8, {}));
      b.push_back(ref.NewState(40 + i, i % 8, {}));
    }
    std::vector<PolicyState*> pa, pb;
    for (int i = 0; i < 13; ++i) {
      pa.push_back(&a[i]);
      pb.push_back(&b[i]);
    }
    LowLevelPolicy::Workspace wa, wb;
    Eigen::MatrixXf oa(3, 13), ob(3, 13);
    double worst = 0, moved = 0;
    for (int t = 0; t < 200; ++t) {
      if (t % 20 == 0) {
        for (int i = 0; i < 13; ++i) a[i].token = b[i].token = (i + t / 20) % 8;
      }
      const Eigen::MatrixXf before = oa;
      ref.Step(pa, &wa, &oa);
      q.Step(pb, &wb, &ob);
      worst = std::max(worst, static_cast<double>((oa - ob).cwiseAbs().maxCoeff()));
      if (t > 0) moved += (oa - before).cwiseAbs().sum();
    }
    // Frames live in [-2.1, 2.1]; fixed point is off by ~1e-3 of a layer's
    // largest value per step.
    EXPECT_LT(worst, 0.05) << "int16 frames stay near the fp32 ones";
    EXPECT_GT(worst, 0) << "int16 is a different computation, not the fp32 one";
    EXPECT_GT(moved, 1.0) << "frames that move, so the comparison means something";
  }
}

TEST(LowLevelPolicy, ALargeBatchStepsInChunksLikeSmallOnes) {
  // Step walks a large batch in chunks; every session's frame must be the one
  // it makes in a batch of its own (the chunks write their own columns).
  Rng rng(8);
  auto vq = UntrainedVqVae(&rng);
  PolicyConfig pc = SmallPolicy();
  Mlp net = MakePolicyNet(pc, &rng);
  LowLevelPolicy p(pc, vq, net, Eigen::VectorXf::Constant(3, 0.3f),
                   Eigen::VectorXf::Constant(3, -2), Eigen::VectorXf::Constant(3, 2));
  constexpr int kN = 300;  // two full chunks of 128 and a partial one
  std::vector<PolicyState> big, alone;
  for (int i = 0; i < kN; ++i) {
    big.push_back(p.NewState(100 + i, i % 8, {}));
    alone.push_back(p.NewState(100 + i, i % 8, {}));
  }
  std::vector<PolicyState*> ptrs;
  for (PolicyState& s : big) ptrs.push_back(&s);
  LowLevelPolicy::Workspace ws, ws1;
  Eigen::MatrixXf out(3, kN), one(3, 1);
  for (int t = 0; t < 3; ++t) {
    p.Step(ptrs, &ws, &out);
    for (int i = 0; i < kN; ++i) {
      PolicyState* s = &alone[i];
      p.Step(absl::MakeConstSpan(&s, 1), &ws1, &one);
      ASSERT_LE((out.col(i) - one.col(0)).cwiseAbs().maxCoeff(), 1e-5f) << "t=" << t << " i=" << i;
    }
  }
  EXPECT_GT((out.col(0) - out.col(kN - 1)).cwiseAbs().maxCoeff(), 0.0f)
      << "sessions with their own seeds and tokens make different frames";
}

TEST(LowLevelPolicy, FoldedServingStepEqualsTheTrainedNetwork) {
  // Step feeds [window, noise] through a first layer whose token part is a
  // per-token bias; each frame must be what the trained network makes from the
  // full input [code, offset, window, noise] (paper form), for both kernels.
  Rng rng(11);
  auto vq = UntrainedVqVae(&rng);
  PolicyConfig pc = SmallPolicy();
  Mlp net({pc.input_dim(), pc.hidden, pc.hidden, pc.dim}, Activation::kRelu, Activation::kTanh,
          &rng, 1.0f, "policy.net");
  for (Param* q : net.Params()) {
    if (q->value.cols() == 1)
      q->value = 0.3f * Eigen::MatrixXf::Random(q->value.rows(), 1);  // biases too
  }
  const Eigen::VectorXf bound = Eigen::VectorXf::Constant(3, 0.3f);
  for (PackedMlp::Kernel kernel : {PackedMlp::Kernel::kEigen, PackedMlp::Kernel::kAuto}) {
    LowLevelPolicy p(pc, vq, net, bound, Eigen::VectorXf::Constant(3, -5),
                     Eigen::VectorXf::Constant(3, 5), kernel);
    EXPECT_EQ(p.serving_net().in_dim(), pc.dim * pc.window + pc.noise_dim);
    EXPECT_EQ(p.net().in_dim(), pc.input_dim());  // what training and checkpoints see
    std::vector<PolicyState> states;
    for (int i = 0; i < 9; ++i) states.push_back(p.NewState(40 + i, (3 * i) % 8, {}));
    std::vector<PolicyState*> ptrs;
    for (PolicyState& s : states) ptrs.push_back(&s);
    LowLevelPolicy::Workspace ws;
    Eigen::MatrixXf out(3, 9), full(pc.input_dim(), 1);
    double moved = 0;
    for (int t = 0; t < 12; ++t) {
      std::vector<PolicyState> before = states;
      for (PolicyState& s : states)
        s.token = (s.token + t) % 8;  // tokens change as they do in serving
      p.Step(ptrs, &ws, &out);
      for (int i = 0; i < 9; ++i) {
        const PolicyState& was = before[i];
        // The noise Step used: resampled at the hold boundary, as it does.
        p.AssembleInput(states[i].token, was.window, states[i].noise, full.col(0));
        Mlp::Cache cache;
        const Eigen::VectorXf delta = p.net().Forward(full, &cache).col(0);
        const Eigen::VectorXf want = was.window.col(pc.window - 1) + bound.cwiseProduct(delta);
        ASSERT_LE((out.col(i) - want).cwiseAbs().maxCoeff(), 1e-5f)
            << PackedMlp::KernelName(p.kernel()) << " t=" << t << " i=" << i;
        moved += (want - was.window.col(pc.window - 1)).cwiseAbs().sum();
      }
    }
    EXPECT_GT(moved, 1.0) << "frames must move for the comparison to mean anything";
  }
}

// Steps `a` and `b` from the same states for `frames` frames, each on its own
// copies, after `warmup` frames both made by `a`; returns the largest
// difference of their frames.
float LargestStepDifference(const LowLevelPolicy& a, const LowLevelPolicy& b, int frames,
                            int warmup = 0) {
  std::vector<PolicyState> sa, sb;
  for (int i = 0; i < 9; ++i) {
    sa.push_back(a.NewState(60 + i, (5 * i) % 8, {}));
    sb.push_back(a.NewState(60 + i, (5 * i) % 8, {}));
  }
  std::vector<PolicyState*> pa, pb;
  for (int i = 0; i < 9; ++i) {
    pa.push_back(&sa[i]);
    pb.push_back(&sb[i]);
  }
  LowLevelPolicy::Workspace wa, wb;
  Eigen::MatrixXf oa(a.config().dim, 9), ob(a.config().dim, 9);
  float worst = 0;
  for (int t = 0; t < warmup + frames; ++t) {
    for (int i = 0; i < 9; ++i) {
      if (t % 6 == 0) sa[i].token = sb[i].token = (sa[i].token + 3) % 8;
    }
    a.Step(pa, &wa, &oa);
    (t < warmup ? a : b).Step(pb, &wb, &ob);
    if (t >= warmup) worst = std::max(worst, (oa - ob).cwiseAbs().maxCoeff());
  }
  return worst;
}

// The low-rank tests' range: wide enough that the clamp rarely acts.
Eigen::VectorXf Wide(float v) { return Eigen::VectorXf::Constant(3, v); }

// A SmallPolicy net with random biases (so the token table and the windows'
// mean matter) whose window weights are `window` (hidden x d*W) and whose
// offset weights are zero: the serving window term is then exactly `window`.
Mlp NetWithWindowWeights(const PolicyConfig& pc, const Eigen::MatrixXf& window, Rng* rng) {
  Mlp net({pc.input_dim(), pc.hidden, pc.hidden, pc.dim}, Activation::kRelu, Activation::kTanh, rng,
          1.0f, "policy.net");
  Eigen::MatrixXf w0 = net.weight(0);
  w0.middleCols(pc.latent, pc.dim).setZero();
  w0.middleCols(pc.latent + pc.dim, pc.dim * pc.window) = window;
  return net.WithFirstLayer(w0, 0.3f * Eigen::VectorXf::Random(pc.hidden));
}

TEST(LowLevelPolicy, ALowRankWindowIsExactWhenTheWindowTermHasThatRank) {
  // With window weights of rank 3, the window term W_win x lives in 3
  // directions: a rank-3 window must step as the exact policy does (the
  // projection, the noise columns and the mean folded into the token table
  // all right), with nothing left out, on fewer multiply-adds.
  Rng rng(12);
  auto vq = UntrainedVqVae(&rng);
  PolicyConfig pc = SmallPolicy();
  const int dw = pc.dim * pc.window;
  const Eigen::MatrixXf window =
      Eigen::MatrixXf::Random(pc.hidden, 3) * Eigen::MatrixXf::Random(3, dw);
  const Mlp net = NetWithWindowWeights(pc, window, &rng);
  const Eigen::VectorXf bound = Eigen::VectorXf::Constant(3, 0.3f), lo = Wide(-5), hi = Wide(5);
  for (PackedMlp::Kernel kernel : {PackedMlp::Kernel::kEigen, PackedMlp::Kernel::kAuto}) {
    LowLevelPolicy exact(pc, vq, net, bound, lo, hi, kernel);
    LowLevelPolicy low(pc, vq, net, bound, lo, hi, kernel, PackedMlp::Precision::kFp32,
                       {.window = 3});
    SCOPED_TRACE(PackedMlp::KernelName(low.kernel()));
    EXPECT_EQ(exact.window_rank(), 0);
    EXPECT_EQ(low.window_rank(), 3);
    EXPECT_LT(low.window_residual(), 1e-6);
    // Exact: (dW + n) h + h h + h d; rank 3: dW 3 + (3 + n) h + h h + h d.
    const int h = pc.hidden, n = pc.noise_dim;
    EXPECT_EQ(exact.StepMacsPerFrame(), (dw + n) * h + h * h + h * pc.dim);
    EXPECT_EQ(low.StepMacsPerFrame(), dw * 3 + (3 + n) * h + h * h + h * pc.dim);
    EXPECT_LE(LargestStepDifference(exact, low, 30), 2e-4f);
  }
}

TEST(LowLevelPolicy, ALowRankHiddenLayerIsExactWhenTheSecondLayerHasThatRank) {
  // Second-layer weights of rank 3: W_1 h_1 lives in 3 directions, so hidden
  // rank 3 (alone, and with a rank-3 window over rank-3 window weights) steps
  // as the exact policy does, on fewer multiply-adds.
  Rng rng(16);
  auto vq = UntrainedVqVae(&rng);
  PolicyConfig pc = SmallPolicy();
  const int dw = pc.dim * pc.window, h = pc.hidden, n = pc.noise_dim;
  Mlp net = NetWithWindowWeights(pc, Eigen::MatrixXf::Random(h, 3) * Eigen::MatrixXf::Random(3, dw),
                                 &rng);
  TensorMap t;
  net.SaveTo(&t);
  t["policy.net.1.w"] = Eigen::MatrixXf::Random(h, 3) * Eigen::MatrixXf::Random(3, h);
  t["policy.net.1.b"] = 0.3f * Eigen::MatrixXf::Random(h, 1);
  ASSERT_TRUE(net.LoadFrom(t).ok());
  const Eigen::VectorXf bound = Eigen::VectorXf::Constant(3, 0.3f), lo = Wide(-5), hi = Wide(5);
  LowLevelPolicy exact(pc, vq, net, bound, lo, hi);
  LowLevelPolicy hidden(pc, vq, net, bound, lo, hi, PackedMlp::Kernel::kAuto,
                        PackedMlp::Precision::kFp32, {.hidden = 3});
  LowLevelPolicy both(pc, vq, net, bound, lo, hi, PackedMlp::Kernel::kAuto,
                      PackedMlp::Precision::kFp32, {.window = 3, .hidden = 3});
  EXPECT_EQ(hidden.window_rank(), 0);
  EXPECT_EQ(hidden.hidden_rank(), 3);
  EXPECT_LT(hidden.hidden_residual(), 1e-6);
  EXPECT_LT(both.window_residual(), 1e-6);
  EXPECT_LT(both.hidden_residual(), 1e-6);
  // Exact: (dW + n) h + h h + h d; hidden rank 3: the h h becomes 3 h + h 3.
  EXPECT_EQ(hidden.StepMacsPerFrame(), (dw + n) * h + 3 * h + h * 3 + h * pc.dim);
  EXPECT_EQ(both.StepMacsPerFrame(), dw * 3 + (3 + n) * h + 3 * h + h * 3 + h * pc.dim);
  EXPECT_LE(LargestStepDifference(exact, hidden, 30), 2e-4f);
  EXPECT_LE(LargestStepDifference(exact, both, 30), 2e-4f);
  EXPECT_EQ(DescribeLowRank(exact), "exact");
  EXPECT_NE(DescribeLowRank(both).find("window rank 3 ("), std::string::npos)
      << DescribeLowRank(both);
  EXPECT_NE(DescribeLowRank(both).find("hidden rank 3 ("), std::string::npos)
      << DescribeLowRank(both);
}

TEST(LowLevelPolicy, ALowRankWindowKeepsTheWindowsMeanInTheTokenTable) {
  // Channel 0 is clamped to 1 (no margin), so every streamed window has the
  // same channel-0 values: a window term a b^T x + c e^T x (e: channel 0 of
  // every frame) varies only along a, and its c part is a constant the
  // rank-1 projection drops — exact only because the windows' mean goes
  // into the token table.
  Rng rng(15);
  auto vq = UntrainedVqVae(&rng);
  PolicyConfig pc = SmallPolicy();
  pc.clamp_margin = 0;
  const int dw = pc.dim * pc.window;
  Eigen::MatrixXf e = Eigen::MatrixXf::Zero(1, dw);
  for (int f = 0; f < pc.window; ++f) e(0, f * pc.dim) = 1;
  const Eigen::MatrixXf window =
      Eigen::MatrixXf::Random(pc.hidden, 1) * Eigen::MatrixXf::Random(1, dw) +
      3 * Eigen::MatrixXf::Random(pc.hidden, 1) * e;
  const Mlp net = NetWithWindowWeights(pc, window, &rng);
  Eigen::VectorXf lo(3), hi(3);
  lo << 1, -5, -5;
  hi << 1, 5, 5;
  const Eigen::VectorXf bound = Eigen::VectorXf::Constant(3, 0.3f);
  LowLevelPolicy exact(pc, vq, net, bound, lo, hi);
  LowLevelPolicy low(pc, vq, net, bound, lo, hi, PackedMlp::Kernel::kAuto,
                     PackedMlp::Precision::kFp32, {.window = 1});
  EXPECT_LT(low.window_residual(), 1e-6);
  // The start windows (the tokens' frames) differ in channel 0; once the
  // window is streamed frames only (W frames of the exact step), the steps
  // must agree.
  EXPECT_LE(LargestStepDifference(exact, low, 20, pc.window), 2e-4f);
}

TEST(LowLevelPolicy, ALowRankHiddenLayerKeepsTheMeanInItsBias) {
  // Hidden unit 0 has no weights and a positive bias: it is the same in every
  // frame. Second-layer weights a b^T + c e_0^T vary only along a; c's part is
  // a constant the rank-1 projection drops — exact only because the mean goes
  // into the next layer's bias.
  Rng rng(17);
  auto vq = UntrainedVqVae(&rng);
  PolicyConfig pc = SmallPolicy();
  const int h = pc.hidden;
  Mlp net = NetWithWindowWeights(pc, Eigen::MatrixXf::Random(h, pc.dim * pc.window), &rng);
  TensorMap t;
  net.SaveTo(&t);
  t["policy.net.0.w"].row(0).setZero();
  t["policy.net.0.b"](0, 0) = 0.5f;
  Eigen::MatrixXf e = Eigen::MatrixXf::Zero(1, h);
  e(0, 0) = 1;
  t["policy.net.1.w"] = Eigen::MatrixXf::Random(h, 1) * Eigen::MatrixXf::Random(1, h) +
                        3 * Eigen::MatrixXf::Random(h, 1) * e;
  ASSERT_TRUE(net.LoadFrom(t).ok());
  const Eigen::VectorXf bound = Eigen::VectorXf::Constant(3, 0.3f), lo = Wide(-5), hi = Wide(5);
  LowLevelPolicy exact(pc, vq, net, bound, lo, hi);
  LowLevelPolicy low(pc, vq, net, bound, lo, hi, PackedMlp::Kernel::kAuto,
                     PackedMlp::Precision::kFp32, {.hidden = 1});
  EXPECT_LT(low.hidden_residual(), 1e-6);
  EXPECT_LE(LargestStepDifference(exact, low, 30), 2e-4f);
}

TEST(LowLevelPolicy, ALowRankWindowApproachesTheExactStepAsItsRankGrows) {
  // A full-rank window term: each rank leaves part of it out (reported), less
  // as the rank grows; the frames differ from the exact step's, less at the
  // largest useful rank than at rank 1. A rank that saves nothing is exact.
  Rng rng(13);
  auto vq = UntrainedVqVae(&rng);
  PolicyConfig pc = SmallPolicy();
  const Mlp net =
      NetWithWindowWeights(pc, Eigen::MatrixXf::Random(pc.hidden, pc.dim * pc.window), &rng);
  const Eigen::VectorXf bound = Eigen::VectorXf::Constant(3, 0.3f), lo = Wide(-5), hi = Wide(5);
  const int max_rank = LowLevelPolicy::MaxUsefulWindowRank(pc);
  ASSERT_EQ(max_rank, 9);  // 32 x 12 / (12 + 32) = 8.7: rank 9 costs more than the 12 inputs
  LowLevelPolicy exact(pc, vq, net, bound, lo, hi);
  LowLevelPolicy r1(pc, vq, net, bound, lo, hi, PackedMlp::Kernel::kAuto,
                    PackedMlp::Precision::kFp32, {.window = 1});
  LowLevelPolicy r8(pc, vq, net, bound, lo, hi, PackedMlp::Kernel::kAuto,
                    PackedMlp::Precision::kFp32, {.window = 8});
  LowLevelPolicy r9(pc, vq, net, bound, lo, hi, PackedMlp::Kernel::kAuto,
                    PackedMlp::Precision::kFp32, {.window = 9});
  EXPECT_EQ(r9.window_rank(), 0) << "a rank that saves nothing keeps the exact step";
  EXPECT_GT(r1.window_residual(), r8.window_residual());
  EXPECT_GT(r8.window_residual(), 0.0);
  EXPECT_LT(r8.StepMacsPerFrame(), exact.StepMacsPerFrame());
  const float d1 = LargestStepDifference(exact, r1, 30), d8 = LargestStepDifference(exact, r8, 30);
  EXPECT_GT(d1, 1e-3f) << "rank 1 of a full-rank term must change the frames";
  EXPECT_LT(d8, d1);
  EXPECT_EQ(LargestStepDifference(exact, r9, 30), 0.0f);
  // The same for the hidden layer (32 hidden units: ranks 1..15 save), on a
  // policy net as training starts it (small steps: its frames stay inside
  // the range, where the clamp would hide differences).
  ASSERT_EQ(LowLevelPolicy::MaxUsefulHiddenRank(pc), 16);
  const Mlp start = MakePolicyNet(pc, &rng);
  LowLevelPolicy exact_start(pc, vq, start, bound, lo, hi);
  LowLevelPolicy h1(pc, vq, start, bound, lo, hi, PackedMlp::Kernel::kAuto,
                    PackedMlp::Precision::kFp32, {.hidden = 1});
  LowLevelPolicy h15(pc, vq, start, bound, lo, hi, PackedMlp::Kernel::kAuto,
                     PackedMlp::Precision::kFp32, {.hidden = 15});
  EXPECT_GT(h1.hidden_residual(), h15.hidden_residual());
  EXPECT_GT(h15.hidden_residual(), 0.0);
  // One step from the same streamed states (over more, this random net's
  // frames diverge to its range whatever the rank).
  const float e1 = LargestStepDifference(exact_start, h1, 1, 30),
              e15 = LargestStepDifference(exact_start, h15, 1, 30);
  EXPECT_GT(e1, 1e-5f) << "rank 1 of a full-rank product must change the frame";
  EXPECT_LT(e15, e1) << e15 << " vs " << e1;
}

TEST(LowLevelPolicy, FromCheckpointRefusesARankOutOfRangeNamingIt) {
  Rng rng(14);
  auto vq = UntrainedVqVae(&rng);
  PolicyConfig pc = SmallPolicy();
  LowLevelPolicy p(pc, vq, MakePolicyNet(pc, &rng), Eigen::VectorXf::Constant(3, 0.3f),
                   Eigen::VectorXf::Constant(3, -2), Eigen::VectorXf::Constant(3, 2));
  Checkpoint ck;
  ck.spec.names = {"a", "b", "c"};
  p.SaveTo(&ck);
  for (int bad : {-1, 9, 100}) {
    absl::StatusOr<std::shared_ptr<const LowLevelPolicy>> r = LowLevelPolicy::FromCheckpoint(
        ck, PackedMlp::Kernel::kAuto, PackedMlp::Precision::kFp32, {.window = bad});
    ASSERT_FALSE(r.ok()) << bad;
    EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_NE(r.status().message().find(absl::StrCat("window rank ", bad, " is out of range")),
              std::string::npos)
        << r.status();
    EXPECT_NE(r.status().message().find("1..8"), std::string::npos) << r.status();
  }
  for (int bad : {-1, 16}) {
    absl::StatusOr<std::shared_ptr<const LowLevelPolicy>> r = LowLevelPolicy::FromCheckpoint(
        ck, PackedMlp::Kernel::kAuto, PackedMlp::Precision::kFp32, {.hidden = bad});
    ASSERT_FALSE(r.ok()) << bad;
    EXPECT_NE(r.status().message().find(
                  absl::StrCat("hidden rank ", bad, " is out of range: 0 (exact) or 1..15")),
              std::string::npos)
        << r.status();
  }
  PolicyConfig one = pc;
  one.layers = 1;
  LowLevelPolicy shallow(one, vq, MakePolicyNet(one, &rng), Eigen::VectorXf::Constant(3, 0.3f),
                         Eigen::VectorXf::Constant(3, -2), Eigen::VectorXf::Constant(3, 2));
  Checkpoint ck1;
  ck1.spec.names = {"a", "b", "c"};
  shallow.SaveTo(&ck1);
  absl::StatusOr<std::shared_ptr<const LowLevelPolicy>> r1 = LowLevelPolicy::FromCheckpoint(
      ck1, PackedMlp::Kernel::kAuto, PackedMlp::Precision::kFp32, {.hidden = 4});
  ASSERT_FALSE(r1.ok());
  EXPECT_NE(r1.status().message().find("hidden rank 4 is out of range: this policy has one hidden "
                                       "layer (0 only)"),
            std::string::npos)
      << r1.status();
  absl::StatusOr<std::shared_ptr<const LowLevelPolicy>> ok = LowLevelPolicy::FromCheckpoint(
      ck, PackedMlp::Kernel::kAuto, PackedMlp::Precision::kFp32, {.window = 4});
  ASSERT_TRUE(ok.ok()) << ok.status();
  EXPECT_EQ((*ok)->window_rank(), 4);
}

// Rollout-trainer options small enough for a test (SmallPolicy's shapes).
RolloutTrainOptions SmallTrainOptions(int batch, int unroll, int eval_length) {
  RolloutTrainOptions o;
  o.batch = batch;
  o.unroll = unroll;
  o.lr = 1e-3f;
  o.disc_lr = 1e-3f;
  o.disc_hidden = 32;
  o.clip = 10;
  o.eval_seqs = 2;
  o.eval_length = eval_length;
  return o;
}

TEST(RolloutTrainer, TinyRunImprovesCorrespondenceAndIsDeterministic) {
  std::vector<MotionClip> clips = SineClips(6, 300, 5);
  auto vq = TrainSmallVqVae(clips);
  RolloutTrainOptions o = SmallTrainOptions(32, 12, 200);
  o.steps = 400;
  RolloutTrainer a(SmallPolicy(), vq, &clips, o), b(SmallPolicy(), vq, &clips, o);
  // Free-running hit rate of the untrained policy (random tokens every 10 frames).
  RolloutEvalStats before = a.Evaluate();
  RolloutStepStats first = a.Step(), firstb = b.Step();
  EXPECT_EQ(first.loss_corr, firstb.loss_corr) << "same seed, same first step";
  EXPECT_EQ(first.disc_loss, firstb.disc_loss);
  for (int s = 1; s < o.steps; ++s) {
    RolloutStepStats st = a.Step();
    ASSERT_TRUE(std::isfinite(st.loss_real) && std::isfinite(st.disc_loss) &&
                std::isfinite(st.loss_corr));
  }
  RolloutEvalStats after = a.Evaluate();
  EXPECT_GT(after.hit, before.hit + 0.1) << "before " << before.hit << ", after " << after.hit;
  EXPECT_TRUE(std::isfinite(after.fd5));
  // The best policy round-trips through a checkpoint.
  Checkpoint ck;
  ck.spec.names = {"a", "b", "c"};
  a.Best()->SaveTo(&ck);
  absl::StatusOr<std::shared_ptr<const LowLevelPolicy>> back = LowLevelPolicy::FromCheckpoint(ck);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ((*back)->config().window, 4);
}

// The step bound: 4 x the RMS frame-to-frame change per channel, or, with a
// quantile, the margin over that quantile of |change| where it is larger —
// so that a fast action's steps (here one clip's fast channel 0) are
// within the policy's reach.
TEST(RolloutTrainer, AQuantileStepBoundReachesTheDatasFastestChange) {
  std::vector<MotionClip> clips = SineClips(6, 300, 5);
  MotionClip fast = clips[0];
  fast.source = "fast";
  for (int t = 0; t < 60; ++t) fast.frames(0, t) = static_cast<float>(std::sin(0.6 * t));
  clips.push_back(fast);
  auto vq = TrainSmallVqVae(clips);
  Eigen::ArrayXd sq = Eigen::ArrayXd::Zero(3), largest = Eigen::ArrayXd::Zero(3);
  double n = 0;
  for (const MotionClip& c : clips) {
    const Eigen::ArrayXXd diff =
        (c.frames.rightCols(c.num_frames() - 1) - c.frames.leftCols(c.num_frames() - 1))
            .cast<double>()
            .array();
    sq += diff.square().rowwise().sum();
    largest = largest.max(diff.abs().rowwise().maxCoeff());
    n += static_cast<double>(diff.cols());
  }
  const Eigen::ArrayXd rms4 = 4 * (sq / n).sqrt();
  ASSERT_GT(kStepBoundMargin * largest[0], 1.5 * rms4[0]) << "the fixture's fast channel";
  auto bound = [&](double quantile) {
    RolloutTrainOptions o = SmallTrainOptions(8, 4, 50);
    o.step_bound_quantile = quantile;
    return RolloutTrainer(SmallPolicy(), vq, &clips, o).Current()->bound();
  };
  const Eigen::VectorXf plain = bound(0), median = bound(0.5), top = bound(1);
  for (int k = 0; k < 3; ++k) {
    EXPECT_NEAR(plain[k], rms4[k], 1e-5 * rms4[k]) << k;
    // The median change of a sine is below 4 x its RMS: nothing changes.
    EXPECT_EQ(median[k], plain[k]) << k;
    EXPECT_NEAR(top[k], std::max(rms4[k], kStepBoundMargin * largest[k]), 1e-5 * rms4[k]) << k;
  }
  EXPECT_GT(top[0], 1.5f * plain[0]);
}

// Data-parallel steps: the batch is cut into a fixed number of shards, each
// shard's gradient computed on some thread and summed in shard order — so 1,
// 2 and 3 threads train the same parameters, bit for bit, and the critic
// (trained on the assembled rollouts) too.
// Every tensor of `a` in `b`, the same bytes.
void ExpectSameBytes(const TensorMap& a, const TensorMap& b, const std::string& what) {
  ASSERT_EQ(a.size(), b.size()) << what;
  for (const auto& [name, value] : a) {
    const auto it = b.find(name);
    ASSERT_NE(it, b.end()) << name << " missing: " << what;
    ASSERT_EQ(it->second.size(), value.size()) << name << ": " << what;
    EXPECT_EQ(std::memcmp(it->second.data(), value.data(), sizeof(float) * value.size()), 0)
        << name << " differs: " << what;
  }
}

TEST(RolloutTrainer, TheSameSeedTrainsTheSameParametersOnAnyNumberOfThreads) {
  std::vector<MotionClip> clips = SineClips(6, 300, 5);
  auto vq = TrainSmallVqVae(clips);
  // Batch 30: shards of 3 and 4 columns, uneven on purpose.
  RolloutTrainOptions o = SmallTrainOptions(30, 8, 100);
  TensorMap params[3], critics[3];
  double losses[3] = {0, 0, 0};
  for (int threads = 1; threads <= 3; ++threads) {
    RolloutTrainOptions ot = o;
    ot.threads = threads;
    RolloutTrainer t(SmallPolicy(), vq, &clips, ot);
    for (int s = 0; s < 12; ++s) losses[threads - 1] += t.Step().loss_corr;
    t.Current()->net().SaveTo(&params[threads - 1]);
    t.discriminator().SaveTo(&critics[threads - 1]);
  }
  for (int i = 1; i < 3; ++i) {
    EXPECT_EQ(losses[i], losses[0]) << i + 1 << " threads";
    ExpectSameBytes(params[0], params[i], absl::StrCat("policy, ", i + 1, " threads"));
    ExpectSameBytes(critics[0], critics[i], absl::StrCat("critic, ", i + 1, " threads"));
  }
  // And the shards matter, not the threads: one shard is another result.
  RolloutTrainOptions one = o;
  one.shards = 1;
  RolloutTrainer t(SmallPolicy(), vq, &clips, one);
  double loss = 0;
  for (int s = 0; s < 12; ++s) loss += t.Step().loss_corr;
  EXPECT_TRUE(std::isfinite(loss));
  EXPECT_NE(loss, losses[0]);
}

// CorrTarget::kTake: a rollout that follows a take's tokens is pulled to the
// take's own frames, so a policy trained that way plays a take's token
// sequence back closer to the take than one pulled to the tokens' decoded
// frames; with no rollout following a take the two are the same training.
TEST(RolloutTrainer, ATakeTargetPlaysATakesTokensBackCloserToTheTake) {
  std::vector<MotionClip> clips = SineClips(6, 300, 5);
  auto vq = TrainSmallVqVae(clips);
  RolloutTrainOptions o = SmallTrainOptions(32, 12, 100);
  o.weights = {0.0f, 1.0f, 0.0f};  // the correspondence term alone
  o.data_token_prob = 1.0f;
  auto train = [&](CorrTarget target, float data_token_prob, int steps) {
    RolloutTrainOptions ot = o;
    ot.corr_target = target;
    ot.data_token_prob = data_token_prob;
    auto t = std::make_unique<RolloutTrainer>(SmallPolicy(), vq, &clips, ot);
    for (int s = 0; s < steps; ++s) t->Step();
    return t;
  };
  // Distance to the takes' frames of a policy's rollouts on takes' tokens:
  // the first step's loss of a kTake trainer started from that policy
  // (reported before its update; the same seed samples the same episodes).
  auto take_distance = [&](const LowLevelPolicy& p) {
    RolloutTrainOptions ot = o;
    ot.corr_target = CorrTarget::kTake;
    ot.seed = 77;
    RolloutTrainer t(SmallPolicy(), vq, &clips, ot);
    EXPECT_TRUE(t.InitPolicy(p).ok());
    return t.Step().loss_corr;
  };
  auto token = train(CorrTarget::kToken, 1.0f, 300);
  auto take = train(CorrTarget::kTake, 1.0f, 300);
  const double d_token = take_distance(*token->Current());
  const double d_take = take_distance(*take->Current());
  EXPECT_LT(d_take, 0.8 * d_token) << "take " << d_take << ", token " << d_token;
  // No rollout follows a take: the same parameters, bit for bit.
  TensorMap a, b;
  train(CorrTarget::kToken, 0.0f, 5)->Current()->net().SaveTo(&a);
  train(CorrTarget::kTake, 0.0f, 5)->Current()->net().SaveTo(&b);
  ExpectSameBytes(a, b, "no rollout follows a take");
}

TEST(ArBaseline, LearnsTheNextFrame) {
  std::vector<MotionClip> clips = SineClips(4, 400, 7);
  Rng rng(1);
  ArBaseline ar(3, 4, 32, 2, &rng);
  double mse = ar.Train(clips, 400, 64, 3e-3f, 1);
  // Frame differences of these sines have variance ~1e-3; a useful model is well below.
  EXPECT_LT(mse, 2e-4);
  std::vector<Eigen::MatrixXf> g = ar.Generate(clips, 2, 50, false, 3);
  ASSERT_EQ(g.size(), 2u);
  EXPECT_TRUE(g[0].allFinite());
}

}  // namespace
}  // namespace undriven

namespace undriven {
namespace {

// GAE against a hand-computed example: gamma = 0.5, lambda = 0.5.
//   r = [1, 0, 2], V = [0.5, 1, 1], bootstrap V(s_3) = 2, no termination
//   delta_2 = 2 + 0.5*2 - 1 = 2          A_2 = 2
//   delta_1 = 0 + 0.5*1 - 1 = -0.5       A_1 = -0.5 + 0.25*2 = 0
//   delta_0 = 1 + 0.5*1 - 0.5 = 1        A_0 = 1 + 0.25*0 = 1
TEST(Gae, MatchesAHandComputedExample) {
  std::vector<float> a, t;
  ComputeGae({1, 0, 2}, {0.5f, 1, 1}, {false, false, false}, 2.0f, 0.5f, 0.5f, &a, &t);
  EXPECT_NEAR(a[2], 2.0f, 1e-6);
  EXPECT_NEAR(a[1], 0.0f, 1e-6);
  EXPECT_NEAR(a[0], 1.0f, 1e-6);
  EXPECT_NEAR(t[0], 1.5f, 1e-6);  // value target = A + V
  // A termination at t = 1 cuts the bootstrap: delta_1 = 0 - 1, A_1 = -1, and A_0 sees it.
  ComputeGae({1, 0}, {0.5f, 1}, {false, true}, 99.0f, 0.5f, 0.5f, &a, &t);
  EXPECT_NEAR(a[1], -1.0f, 1e-6);
  EXPECT_NEAR(a[0], 1.0f + 0.5f * 1.0f - 0.5f + 0.25f * -1.0f, 1e-6);
}

TEST(Rewards, TermsFollowThePaper) {
  EXPECT_NEAR(RealismReward(0.0f), 0.5f, 1e-6);
  EXPECT_GT(RealismReward(4.0f), 0.98f);
  Eigen::Vector2f target(1, 1), prev(0, 0), closer(0.5f, 0.5f), away(-1, -1);
  EXPECT_EQ(CorrespondenceReward(true, prev, away, target, 1.0f),
            1.0f);  // a hit is 1 wherever it came from
  EXPECT_NEAR(CorrespondenceReward(false, prev, closer, target, 1.0f), 0.5f,
              1e-6);  // moved 0.5 closer
  EXPECT_NEAR(CorrespondenceReward(false, prev, away, target, 1.0f), -1.0f, 1e-6);  // clipped at -1
  EXPECT_NEAR(CorrespondenceReward(false, prev, target, target, 0.5f), 0.8f,
              1e-6);  // 2.0, clipped at 0.8
  Eigen::Vector2f eps(1, -1), hat(0, -1);
  EXPECT_NEAR(DiversityReward(eps, hat), -0.5f, 1e-6);  // -|eps - E|^2 / n
  EXPECT_NEAR(DiversityReward(eps, eps), 0.0f, 1e-6);
  RewardWeights w{2.0f, 1.0f, 0.5f};
  EXPECT_NEAR(CombinedReward(w, 0.5f, 0.2f, -1.0f), 2 * 0.5f + 0.2f - 0.5f, 1e-6);
}

TEST(PpoSurrogate, ClipsTheRatioOnTheProfitableSide) {
  float g;
  // Ratio 1: loss = -A, gradient -A.
  EXPECT_NEAR(PpoSurrogate(0.0f, 0.0f, 2.0f, 0.2f, &g), -2.0f, 1e-6);
  EXPECT_NEAR(g, -2.0f, 1e-6);
  // Ratio e^0.5 > 1.2 with A > 0: clipped, no gradient.
  EXPECT_NEAR(PpoSurrogate(0.5f, 0.0f, 1.0f, 0.2f, &g), -1.2f, 1e-6);
  EXPECT_EQ(g, 0.0f);
  // Same ratio with A < 0: the unclipped term is the minimum, it keeps its gradient.
  const float r = std::exp(0.5f);
  EXPECT_NEAR(PpoSurrogate(0.5f, 0.0f, -1.0f, 0.2f, &g), r, 1e-5);
  EXPECT_NEAR(g, r, 1e-5);
}

}  // namespace
}  // namespace undriven

namespace undriven {
namespace {

// A small PPO run's trainer options: `batch` episodes.
RolloutTrainOptions SmallPpoRun(int batch) {
  RolloutTrainOptions o;
  o.batch = batch;
  o.lr = 3e-4f;
  o.disc_hidden = 32;
  o.clip = 10;
  o.eval_seqs = 2;
  o.eval_length = 100;
  return o;
}

// PPO's episodes and minibatches are cut into the same fixed shards as the
// rollout trainer's batch: 1, 2 and 3 threads train the same bytes.
TEST(PpoTrainer, TheSameSeedTrainsTheSameParametersOnAnyNumberOfThreads) {
  std::vector<MotionClip> clips = SineClips(6, 300, 5);
  auto vq = TrainSmallVqVae(clips);
  RolloutTrainOptions o = SmallPpoRun(30);  // episode shards of 3 and 4 columns
  PpoOptions p;
  p.horizon = 8;
  p.minibatch = 100;  // minibatch shards of 12 and 13 columns
  p.mini_epochs = 2;
  TensorMap params[3], critics[3];
  double rewards[3] = {0, 0, 0}, value_losses[3] = {0, 0, 0};
  for (int threads = 1; threads <= 3; ++threads) {
    RolloutTrainOptions ot = o;
    ot.threads = threads;
    PpoTrainer t(SmallPolicy(), vq, &clips, ot, p);
    for (int s = 0; s < 6; ++s) {
      const PpoStepStats st = t.Step();
      rewards[threads - 1] += st.reward;
      value_losses[threads - 1] += st.value_loss;
    }
    t.Current()->net().SaveTo(&params[threads - 1]);
    t.discriminator().SaveTo(&critics[threads - 1]);
  }
  ASSERT_TRUE(std::isfinite(rewards[0]) && value_losses[0] > 0);
  for (int i = 1; i < 3; ++i) {
    EXPECT_EQ(rewards[i], rewards[0]) << i + 1 << " threads";
    EXPECT_EQ(value_losses[i], value_losses[0]) << i + 1 << " threads";
    ExpectSameBytes(params[0], params[i], absl::StrCat("policy, ", i + 1, " threads"));
    ExpectSameBytes(critics[0], critics[i], absl::StrCat("critic, ", i + 1, " threads"));
  }
  // The shard count is part of the result: one shard trains other parameters.
  RolloutTrainOptions one = o;
  one.shards = 1;
  PpoTrainer t(SmallPolicy(), vq, &clips, one, p);
  double reward = 0;
  for (int s = 0; s < 6; ++s) reward += t.Step().reward;
  EXPECT_TRUE(std::isfinite(reward));
  EXPECT_NE(reward, rewards[0]);
}

TEST(PpoTrainer, TinyRunRaisesTheReward) {
  std::vector<MotionClip> clips = SineClips(6, 300, 5);
  auto vq = TrainSmallVqVae(clips);
  RolloutTrainOptions o = SmallPpoRun(64);
  PpoOptions p;
  p.horizon = 16;
  p.minibatch = 256;
  PpoTrainer t(SmallPolicy(), vq, &clips, o, p);
  double first = 0, last = 0;
  const int iters = 60;
  for (int i = 0; i < iters; ++i) {
    PpoStepStats s = t.Step();
    ASSERT_TRUE(std::isfinite(s.reward) && std::isfinite(s.value_loss));
    if (i < 5) first += s.reward / 5;
    if (i >= iters - 5) last += s.reward / 5;
  }
  EXPECT_GT(last, first) << "first " << first << " last " << last;
}

}  // namespace
}  // namespace undriven
