#include <cmath>

#include "Eigen/LU"
#include "engine/baselines/clip_baselines.h"
#include "engine/metrics/frechet.h"
#include "engine/metrics/kmeans.h"
#include "engine/metrics/pca.h"
#include "engine/metrics/quality.h"
#include "gtest/gtest.h"

namespace undriven {
namespace {

Gaussian Diag(const Eigen::VectorXd& mean, const Eigen::VectorXd& var) {
  return Gaussian{mean, var.asDiagonal()};
}

TEST(Frechet, MatchesClosedFormForDiagonalGaussians) {
  // For commuting covariances, tr sqrt(S1 S2) = sum sqrt(s1_i s2_i), so
  // FD = |mu1 - mu2|^2 + sum (sqrt(s1_i) - sqrt(s2_i))^2.
  Eigen::Vector3d m1(0, 1, 2), m2(1, 1, 0), v1(1, 4, 9), v2(4, 1, 0.25);
  double want = (m1 - m2).squaredNorm();
  for (int i = 0; i < 3; ++i) want += std::pow(std::sqrt(v1[i]) - std::sqrt(v2[i]), 2);
  EXPECT_NEAR(FrechetDistance(Diag(m1, v1), Diag(m2, v2)), want, 1e-9);
}

TEST(Frechet, MatchesClosedFormForRotatedCovariances) {
  // Same covariance rotated: S2 = R S1 R^T. In 2-D with S1 = diag(a, b) and a
  // rotation by 90 degrees, S2 = diag(b, a): FD = 2 (sqrt a - sqrt b)^2.
  Eigen::Matrix2d s1 = Eigen::Vector2d(4, 1).asDiagonal();
  Eigen::Matrix2d r;
  r << 0, -1, 1, 0;
  Gaussian a{Eigen::Vector2d::Zero(), s1}, b{Eigen::Vector2d::Zero(), r * s1 * r.transpose()};
  EXPECT_NEAR(FrechetDistance(a, b), 2.0, 1e-9);
  // A full (non-commuting) case against the 2x2 closed form tr sqrt(M) =
  // sqrt(tr M + 2 sqrt(det M)) for M = S1 S2 (valid for 2x2 matrices with
  // non-negative real eigenvalues).
  Eigen::Matrix2d c1, c2;
  c1 << 2, 0.5, 0.5, 1;
  c2 << 1, -0.3, -0.3, 3;
  Eigen::Matrix2d m = c1 * c2;
  double tr_sqrt = std::sqrt(m.trace() + 2 * std::sqrt(m.determinant()));
  double want = c1.trace() + c2.trace() - 2 * tr_sqrt;
  EXPECT_NEAR(FrechetDistance({Eigen::Vector2d::Zero(), c1}, {Eigen::Vector2d::Zero(), c2}), want,
              1e-9);
}

TEST(Frechet, ZeroForIdenticalAndSymmetric) {
  Eigen::MatrixXd a = Eigen::MatrixXd::Random(6, 6);
  Gaussian g{Eigen::VectorXd::Random(6), a * a.transpose()};
  EXPECT_NEAR(FrechetDistance(g, g), 0.0, 1e-8);
  Eigen::MatrixXd b = Eigen::MatrixXd::Random(6, 6);
  Gaussian h{Eigen::VectorXd::Random(6), b * b.transpose() + Eigen::MatrixXd::Identity(6, 6)};
  EXPECT_NEAR(FrechetDistance(g, h), FrechetDistance(h, g), 1e-8);
  // Singular covariances (constant channels) are fine.
  Gaussian z{Eigen::VectorXd::Zero(6), Eigen::MatrixXd::Zero(6, 6)};
  EXPECT_NEAR(FrechetDistance(z, z), 0.0, 1e-12);
}

TEST(Frechet, FdTFromSamplesApproachesTheGaussianValue) {
  Rng rng(3);
  auto seq = [&](double mean, double sd, int n) {
    Eigen::MatrixXd s(1, n);
    for (int i = 0; i < n; ++i) s(0, i) = mean + sd * rng.Normal();
    return s;
  };
  // White noise: T-frame clips are Gaussian with cov sd^2 I_T.
  std::vector<Eigen::MatrixXd> a = {seq(0, 1, 40000)}, b = {seq(1, 2, 40000)};
  double fd = FdT(a, b, 3, 0, &rng);
  EXPECT_NEAR(fd, 3 * (1.0 + 1.0), 0.15);  // 3 x (|dmu|^2 + (sd1 - sd2)^2)
  std::vector<Eigen::MatrixXd> diffs = Differences(b);
  EXPECT_EQ(diffs[0].cols(), 39999);
}

TEST(Frechet, PartsSplitTheDistanceIntoMeanAndSpread) {
  Eigen::Vector3d m1(0, 1, 2), m2(1, 1, 0), v1(1, 4, 9), v2(4, 1, 0.25);
  const FdParts p = FrechetParts(Diag(m1, v1), Diag(m2, v2));
  EXPECT_NEAR(p.mean, 5.0, 1e-9);  // |(−1, 0, 2)|^2
  double spread = 0;
  for (int i = 0; i < 3; ++i) spread += std::pow(std::sqrt(v1[i]) - std::sqrt(v2[i]), 2);
  EXPECT_NEAR(p.spread, spread, 1e-9);
  EXPECT_NEAR(p.mean + p.spread, FrechetDistance(Diag(m1, v1), Diag(m2, v2)), 1e-9);
  // Only the mean moved / only the spread changed.
  EXPECT_NEAR(FrechetParts(Diag(m1, v1), Diag(m2, v1)).spread, 0.0, 1e-9);
  EXPECT_NEAR(FrechetParts(Diag(m1, v1), Diag(m1, v2)).mean, 0.0, 1e-12);
  // FdT hands back the parts of the distance it returns.
  Rng rng(5);
  std::vector<Eigen::MatrixXd> a = {Eigen::MatrixXd(1, 20000)}, b = {Eigen::MatrixXd(1, 20000)};
  for (int i = 0; i < 20000; ++i) {
    a[0](0, i) = rng.Normal();
    b[0](0, i) = 2 + rng.Normal();
  }
  FdParts q;
  const double fd = FdT(a, b, 2, 0, &rng, &q);
  EXPECT_NEAR(q.mean, 2 * 4.0, 0.2);  // two frames a clip, each 2 apart
  EXPECT_NEAR(q.spread, 0.0, 0.05);
  EXPECT_NEAR(q.mean + q.spread, fd, 1e-9);
}

TEST(Quality, GroupsFeaturesByJointAndFaceRegion) {
  const std::vector<FeatureGroup> body = GroupFeatures(
      {"root_height", "root_vx", "Hips_r6_0", "Hips_r6_1", "Spine_r6_0", "root_yaw_rate"}, true);
  ASSERT_EQ(body.size(), 3u);
  EXPECT_EQ(body[0].name, "root");
  EXPECT_EQ(body[0].channels, (std::vector<int>{0, 1, 5}));
  EXPECT_EQ(body[1].name, "Hips");
  EXPECT_EQ(body[1].channels, (std::vector<int>{2, 3}));
  EXPECT_EQ(body[2].name, "Spine");
  const std::vector<FeatureGroup> face =
      GroupFeatures({"EyeBlinkLeft", "JawOpen", "EyeWideRight", "LeftEyeYaw", "RightEyePitch",
                     "HeadYaw", "LeftEyeRoll", "X"},
                    false);
  std::vector<std::string> names;
  for (const FeatureGroup& g : face) names.push_back(g.name);
  EXPECT_EQ(names, (std::vector<std::string>{"Eye", "Jaw", "LeftEye", "RightEye", "Head", "X"}));
  EXPECT_EQ(face[0].channels, (std::vector<int>{0, 2}));
  EXPECT_EQ(face[2].channels, (std::vector<int>{3, 6}));
}

TEST(Quality, BreakdownPutsTheGapInTheGroupThatDiffers) {
  // Reference: 4 channels of white noise in two groups. Generated: the same,
  // but group "b" shifted by 2 (its mean) and group "a" untouched; then with
  // group "a" moving twice as fast frame to frame.
  Rng rng(9);
  auto seqs = [&](double shift_b, double scale_a) {
    std::vector<Eigen::MatrixXd> out;
    for (int s = 0; s < 4; ++s) {
      Eigen::MatrixXd x(4, 3000);
      for (int t = 0; t < x.cols(); ++t)
        for (int c = 0; c < 4; ++c)
          x(c, t) = rng.Normal() * (c < 2 ? scale_a : 1.0) + (c >= 2 ? shift_b : 0);
      out.push_back(x);
    }
    return out;
  };
  QualityEvaluator ev(seqs(0, 1), /*pca_k=*/4, 4, 0, /*raw=*/false, 1);
  ev.SetGroups({{"a", {0, 1}}, {"b", {2, 3}}});
  const QualityRow shifted = ev.Score("shifted", seqs(2, 1));
  ASSERT_EQ(shifted.group_pose.size(), 2u);
  EXPECT_LT(shifted.group_pose[0], 0.05);
  EXPECT_NEAR(shifted.group_pose[1], 2 * 4.0, 0.5);  // two channels, each mean 2 off
  EXPECT_NEAR(shifted.group_pose_mean[1], 2 * 4.0, 0.5);
  EXPECT_LT(shifted.group_vel[1], 0.1);  // differences do not see a shift
  EXPECT_GT(shifted.fd5_mean, 10 * shifted.fd5_spread);
  EXPECT_NEAR(shifted.fd5_mean + shifted.fd5_spread, shifted.fd5, 1e-9);
  const QualityRow faster = ev.Score("faster", seqs(0, 2));
  EXPECT_GT(faster.group_pose[0], 1.0);  // 2 x (2 - 1)^2 = 2
  EXPECT_LT(faster.group_pose_mean[0], 0.05);
  EXPECT_NEAR(faster.group_pose_scale[0], 2.0, 0.05);  // sd 2 against 1
  EXPECT_NEAR(faster.group_pose_scale[1], 1.0, 0.05);
  EXPECT_GT(faster.group_vel[0], 3.0);  // differences: sd 2 sqrt 2 vs sqrt 2: 2 x 2 = 4
  EXPECT_LT(faster.group_pose[1], 0.05);
  EXPECT_LT(faster.group_vel[1], 0.1);
  EXPECT_GT(faster.fd5_spread, 10 * faster.fd5_mean);
}

TEST(Pca, FindsTheDominantDirection) {
  Rng rng(1);
  Eigen::MatrixXd x(3, 2000);
  for (int i = 0; i < x.cols(); ++i) {
    double t = 5 * rng.Normal();
    x.col(i) << t + 0.1 * rng.Normal(), t + 0.1 * rng.Normal(), 0.1 * rng.Normal();
  }
  Pca p = Pca::Fit(x, 1, /*standardize=*/false);
  EXPECT_GT(p.explained(), 0.99);
  Eigen::MatrixXd y = p.Project(x);
  EXPECT_NEAR(y.row(0).squaredNorm() / x.cols(), 50.0,
              5.0);  // variance of t along (1,1,0)/sqrt2 is 2 x 25
}

TEST(Pca, ConstantAndNearlyConstantChannelsDoNotExplode) {
  Eigen::MatrixXd x = Eigen::MatrixXd::Random(3, 500);
  x.row(1).setConstant(2.0);
  x.row(2) *= 1e-6;
  Pca p = Pca::Fit(x, 2, /*standardize=*/true);
  Eigen::MatrixXd y = Eigen::MatrixXd::Zero(3, 1);
  y(2, 0) = 1.0;  // a unit move of the nearly constant channel
  EXPECT_LT(p.Project(y).cwiseAbs().maxCoeff(), 100.0);
  EXPECT_TRUE(p.Project(x).allFinite());
}

TEST(KMeans, RecoversSeparatedClustersAndEntropy) {
  Rng rng(2);
  Eigen::MatrixXd x(2, 400);
  for (int i = 0; i < 400; ++i) {
    int c = i % 4;
    x.col(i) << 10 * (c % 2) + 0.1 * rng.Normal(), 10 * (c / 2) + 0.1 * rng.Normal();
  }
  KMeans km = FitKMeans(x, 4, &rng);
  std::vector<int> ids = km.Assign(x);
  for (int i = 4; i < 400; ++i) EXPECT_EQ(ids[i], ids[i % 4]);
  EXPECT_NEAR(ClusterEntropyBits(km, x), 2.0, 1e-9);  // uniform over 4 clusters
  EXPECT_NEAR(ClusterEntropyBits(km, x.leftCols(1)), 0.0, 1e-12);
  EXPECT_LT(km.inertia, 400 * 0.1);
}

TEST(Baselines, RandomClipsComeFromTheDataAndSeamsAreSmoothed) {
  std::vector<MotionClip> clips(2);
  clips[0].source = "a";
  clips[0].frames.resize(1, 50);
  clips[1].source = "b";
  clips[1].frames.resize(1, 50);
  for (int t = 0; t < 50; ++t) {
    clips[0].frames(0, t) = static_cast<float>(t);
    clips[1].frames(0, t) = static_cast<float>(1000 + t);
  }
  Rng r1(4), r2(4);
  Eigen::MatrixXd raw = RandomClipSequence(clips, 5, 40, false, &r1);
  Eigen::MatrixXd smooth = RandomClipSequence(clips, 5, 40, true, &r2);
  ASSERT_EQ(raw.cols(), 40);
  for (int s = 0; s < 40; s += 5) {
    for (int i = 1; i < 5; ++i) EXPECT_EQ(raw(0, s + i), raw(0, s) + i);  // consecutive real frames
  }
  for (int s = 5; s < 40; s += 5) {
    // SRandom: frames s, s+1 lie on the line from frame s-1 to frame s+2.
    double a = smooth(0, s - 1), b = smooth(0, s + 2);
    EXPECT_NEAR(smooth(0, s), a + (b - a) / 3, 1e-9);
    EXPECT_NEAR(smooth(0, s + 1), a + 2 * (b - a) / 3, 1e-9);
    EXPECT_EQ(smooth(0, s + 2), raw(0, s + 2));
  }
  std::vector<MotionClip> h1, h2;
  SplitInHalves(clips, &h1, &h2);
  EXPECT_EQ(h1.size(), 1u);
  EXPECT_EQ(h2[0].source, "b");
}

// Whole takes: every take after the first plays from its first frame to its
// last, and takes are drawn by length (a take 9x as long plays ~9x as often).
TEST(Baselines, WholeTakesPlayFromStartToEndDrawnByLength) {
  std::vector<MotionClip> clips(2);
  clips[0].frames.resize(1, 10);
  clips[1].frames.resize(1, 90);
  for (int t = 0; t < 10; ++t) clips[0].frames(0, t) = static_cast<float>(t);
  for (int t = 0; t < 90; ++t) clips[1].frames(0, t) = static_cast<float>(1000 + t);
  Rng rng(3);
  const Eigen::MatrixXd x = WholeTakeSequence(clips, 20000, &rng);
  ASSERT_EQ(x.cols(), 20000);
  int starts[2] = {0, 0};
  for (int t = 1; t < x.cols(); ++t) {
    const double prev = x(0, t - 1), v = x(0, t);
    if (v == prev + 1) continue;  // within a take
    // A seam: the take before ended on its last frame, the next starts on its first.
    EXPECT_TRUE(prev == 9 || prev == 1089) << "frame " << t << " after " << prev;
    ASSERT_TRUE(v == 0 || v == 1000) << "frame " << t << " is " << v;
    ++starts[v == 0 ? 0 : 1];
  }
  const double ratio = static_cast<double>(starts[1]) / starts[0];
  EXPECT_GT(ratio, 6.0) << starts[0] << " / " << starts[1];
  EXPECT_LT(ratio, 13.0) << starts[0] << " / " << starts[1];
  // `stay`: a take of one action is followed by one of the same action with
  // that chance, on top of the draw by length (three equal takes, two waves
  // and a bow: a wave goes on as a wave 0.9 + 0.1 x 2/3 of the time).
  std::vector<MotionClip> labelled(3);
  for (int i = 0; i < 3; ++i) {
    labelled[i].action = i < 2 ? "wave" : "bow";
    labelled[i].frames.resize(1, 10);
    for (int t = 0; t < 10; ++t) labelled[i].frames(0, t) = static_cast<float>(100 * i + t);
  }
  for (double stay : {0.0, 0.9}) {
    Rng r(5);
    const Eigen::MatrixXd y = WholeTakeSequence(labelled, 30000, &r, stay);
    int waves = 0, kept = 0;
    for (int t = 1; t < y.cols(); ++t) {
      if (static_cast<int>(y(0, t)) % 100 != 0) continue;  // not a take's first frame
      if (y(0, t - 1) < 200) {                             // after a wave
        ++waves;
        kept += y(0, t) < 200;
      }
    }
    EXPECT_NEAR(static_cast<double>(kept) / waves, stay + (1 - stay) * 2.0 / 3.0, 0.03)
        << "stay " << stay;
  }
}

}  // namespace
}  // namespace undriven
