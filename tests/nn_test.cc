#include <cmath>

#include "engine/nn/adam.h"
#include "engine/nn/mlp.h"
#include "gtest/gtest.h"

namespace undriven {
namespace {

// Loss = sum(w .* f(x)) for a fixed random w, so d loss / d output = w.
double Loss(Mlp& mlp, const Eigen::MatrixXf& x, const Eigen::MatrixXf& w) {
  Mlp::Cache c;
  return static_cast<double>((mlp.Forward(x, &c).array() * w.array()).sum());
}

// Central differences in float: a small step (few ReLU kinks crossed) and a 2% tolerance.
void CheckGradients(Activation hidden, Activation out) {
  Rng rng(5);
  Mlp mlp({4, 6, 5, 3}, hidden, out, &rng);
  Eigen::MatrixXf x = Eigen::MatrixXf::Random(4, 7);
  Eigen::MatrixXf w = Eigen::MatrixXf::Random(3, 7);
  mlp.ZeroGrad();
  Mlp::Cache cache;
  mlp.Forward(x, &cache);
  Eigen::MatrixXf dx = mlp.Backward(cache, w);
  const float h = 1e-3f;
  for (Param* p : mlp.Params()) {
    for (int i = 0; i < p->value.size(); ++i) {
      float keep = p->value.data()[i];
      p->value.data()[i] = keep + h;
      double up = Loss(mlp, x, w);
      p->value.data()[i] = keep - h;
      double down = Loss(mlp, x, w);
      p->value.data()[i] = keep;
      double numeric = (up - down) / (2 * h);
      EXPECT_NEAR(p->grad.data()[i], numeric, 2e-2 * std::max(1.0, std::abs(numeric)))
          << p->name << "[" << i << "] with " << ActivationName(hidden);
    }
  }
  for (int i = 0; i < x.size(); ++i) {
    Eigen::MatrixXf xp = x, xm = x;
    xp.data()[i] += h;
    xm.data()[i] -= h;
    double numeric = (Loss(mlp, xp, w) - Loss(mlp, xm, w)) / (2 * h);
    EXPECT_NEAR(dx.data()[i], numeric, 2e-2 * std::max(1.0, std::abs(numeric)))
        << "dx[" << i << "]";
  }
}

// ReLU-family kinks make finite differences unreliable exactly at 0, which
// random inputs avoid with probability 1 at this step size in practice.
TEST(Mlp, GradientsMatchFiniteDifferencesTanh) {
  CheckGradients(Activation::kTanh, Activation::kIdentity);
}
TEST(Mlp, GradientsMatchFiniteDifferencesSigmoid) {
  CheckGradients(Activation::kSigmoid, Activation::kSigmoid);
}
TEST(Mlp, GradientsMatchFiniteDifferencesElu) {
  CheckGradients(Activation::kElu, Activation::kTanh);
}
TEST(Mlp, GradientsMatchFiniteDifferencesRelu) {
  CheckGradients(Activation::kRelu, Activation::kIdentity);
}
TEST(Mlp, GradientsMatchFiniteDifferencesLeakyRelu) {
  CheckGradients(Activation::kLeakyRelu, Activation::kIdentity);
}

// Backpropagation through time: x_{t+1} = x_t + f(x_t), loss on the last state.
TEST(Mlp, BackpropagatesThroughAnUnrolledRollout) {
  Rng rng(9);
  Mlp f({3, 8, 3}, Activation::kTanh, Activation::kTanh, &rng, 0.5f);
  const Eigen::MatrixXf x0 = Eigen::MatrixXf::Random(3, 4);
  const Eigen::MatrixXf w = Eigen::MatrixXf::Random(3, 4);
  const int U = 5;
  auto rollout = [&](Mlp& net) {
    Eigen::MatrixXf x = x0;
    for (int t = 0; t < U; ++t) {
      Mlp::Cache c;
      x = x + net.Forward(x, &c);
    }
    return static_cast<double>((x.array() * w.array()).sum());
  };
  f.ZeroGrad();
  std::vector<Mlp::Cache> caches(U);
  Eigen::MatrixXf x = x0;
  for (int t = 0; t < U; ++t) x = x + f.Forward(x, &caches[t]);
  Eigen::MatrixXf dx = w;  // d loss / d x_U
  for (int t = U - 1; t >= 0; --t) dx = dx + f.Backward(caches[t], dx);
  const float h = 1e-2f;
  for (Param* p : f.Params()) {
    for (int i = 0; i < p->value.size(); ++i) {
      float keep = p->value.data()[i];
      p->value.data()[i] = keep + h;
      double up = rollout(f);
      p->value.data()[i] = keep - h;
      double down = rollout(f);
      p->value.data()[i] = keep;
      double numeric = (up - down) / (2 * h);
      EXPECT_NEAR(p->grad.data()[i], numeric, 2e-2 * std::max(1.0, std::abs(numeric))) << p->name;
    }
  }
}

TEST(Mlp, InferMatchesForwardAtEveryBatchSize) {
  Rng rng(2);
  Mlp mlp({5, 16, 16, 4}, Activation::kRelu, Activation::kIdentity, &rng);
  Mlp::Workspace ws;
  for (int b : {1, 3, 64, 2}) {
    Eigen::MatrixXf x = Eigen::MatrixXf::Random(5, b);
    Mlp::Cache c;
    Eigen::MatrixXf want = mlp.Forward(x, &c);
    Eigen::MatrixXf got = mlp.Infer(x, &ws);
    EXPECT_TRUE(got.isApprox(want, 1e-6f)) << "batch " << b;
  }
}

TEST(Mlp, OneWorkspaceServesNetworksOfDifferentShapes) {
  // The engine steps several models with one workspace; each call must see
  // buffers of its own layer widths.
  Rng rng(6);
  Mlp a({5, 16, 16, 4}, Activation::kRelu, Activation::kIdentity, &rng);
  Mlp b({7, 16, 16, 9}, Activation::kRelu, Activation::kIdentity, &rng);
  Mlp::Workspace ws;
  for (int round = 0; round < 3; ++round) {
    Eigen::MatrixXf xa = Eigen::MatrixXf::Random(5, 8), xb = Eigen::MatrixXf::Random(7, 3);
    Mlp::Cache ca, cb;
    Eigen::MatrixXf ya = a.Infer(xa, &ws);
    EXPECT_TRUE(ya.isApprox(a.Forward(xa, &ca), 1e-6f));
    Eigen::MatrixXf yb = b.Infer(xb, &ws);
    ASSERT_EQ(yb.rows(), 9);
    EXPECT_TRUE(yb.isApprox(b.Forward(xb, &cb), 1e-6f));
  }
}

TEST(Mlp, SaveLoadRoundTripAndShapeErrors) {
  Rng rng(3);
  Mlp a({4, 8, 2}, Activation::kTanh, Activation::kIdentity, &rng, 1.0f, "net");
  TensorMap t;
  a.SaveTo(&t);
  EXPECT_EQ(t.size(), 4u);
  Mlp b({4, 8, 2}, Activation::kTanh, Activation::kIdentity, &rng, 1.0f, "net");
  ASSERT_TRUE(b.LoadFrom(t).ok());
  Eigen::MatrixXf x = Eigen::MatrixXf::Random(4, 3);
  Mlp::Cache ca, cb;
  EXPECT_TRUE(a.Forward(x, &ca).isApprox(b.Forward(x, &cb)));
  Mlp wrong({4, 9, 2}, Activation::kTanh, Activation::kIdentity, &rng, 1.0f, "net");
  Mlp::Cache before;
  Eigen::MatrixXf y0 = wrong.Forward(x, &before);
  absl::Status s = wrong.LoadFrom(t);
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(s.message().find("net.0.w"), std::string::npos) << s;
  Mlp::Cache after;
  EXPECT_TRUE(wrong.Forward(x, &after).isApprox(y0)) << "a failed load must change nothing";
  t.erase("net.1.b");
  EXPECT_NE(b.LoadFrom(t).message().find("missing tensor net.1.b"), std::string::npos);
}

TEST(Adam, FitsALinearRegression) {
  Rng rng(4);
  Mlp net({3, 1}, Activation::kIdentity, Activation::kIdentity, &rng);
  Eigen::MatrixXf x = Eigen::MatrixXf::Random(3, 64);
  Eigen::RowVectorXf y = Eigen::RowVector3f(1.5f, -2.0f, 0.5f) * x;
  y.array() += 0.3f;
  Adam adam(net.Params(), {.lr = 0.05f});
  double first = 0, last = 0;
  for (int it = 0; it < 400; ++it) {
    net.ZeroGrad();
    Mlp::Cache c;
    Eigen::MatrixXf err = net.Forward(x, &c) - y;
    double loss = err.squaredNorm() / 64;
    if (it == 0) first = loss;
    last = loss;
    net.Backward(c, err * (2.0f / 64), false);
    adam.Step();
  }
  EXPECT_LT(last, 1e-4 * first);
  EXPECT_NEAR(net.Params()[0]->value(0, 1), -2.0f, 1e-2);
  EXPECT_NEAR(net.Params()[1]->value(0, 0), 0.3f, 1e-2);
}

TEST(Adam, StateRoundTrips) {
  Rng rng(4);
  Mlp net({2, 2}, Activation::kIdentity, Activation::kIdentity, &rng);
  Adam a(net.Params(), {});
  for (Param* p : net.Params()) p->grad.setOnes();
  a.Step();
  TensorMap t;
  a.SaveTo("opt", &t);
  Adam b(net.Params(), {});
  ASSERT_TRUE(b.LoadFrom("opt", t).ok());
  EXPECT_EQ(b.steps(), 1);
  t.erase("opt.t");
  EXPECT_FALSE(b.LoadFrom("opt", t).ok());
}

}  // namespace
}  // namespace undriven
