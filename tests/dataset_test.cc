#include "engine/data/dataset.h"

#include <algorithm>
#include <map>
#include <set>

#include "gtest/gtest.h"
#include "test_util.h"

namespace undriven {
namespace {

std::vector<MotionClip> MakeClips(int n, int frames, int dim = 3) {
  std::vector<MotionClip> clips;
  for (int i = 0; i < n; ++i) {
    MotionClip c;
    c.source = "clip" + std::to_string(i);
    c.frames = Eigen::MatrixXf::Constant(dim, frames, static_cast<float>(i));
    clips.push_back(c);
  }
  return clips;
}

TEST(Resample, LinearBetweenSamples) {
  Eigen::MatrixXd f(1, 3);
  f << 0, 10, 20;
  Eigen::MatrixXd r = ResampleFrames(f, {0.0, 1.0, 2.0}, 2.0);
  ASSERT_EQ(r.cols(), 5);
  EXPECT_NEAR(r(0, 1), 5.0, 1e-12);
  EXPECT_NEAR(r(0, 4), 20.0, 1e-12);
  // Irregular times (a dropped frame).
  Eigen::MatrixXd g = ResampleFrames(f, {0.0, 2.0, 3.0}, 1.0);
  ASSERT_EQ(g.cols(), 4);
  EXPECT_NEAR(g(0, 1), 5.0, 1e-12);
  EXPECT_NEAR(g(0, 3), 20.0, 1e-12);
}

TEST(NormStats, SurvivesConstantChannels) {
  std::vector<MotionClip> clips = MakeClips(1, 4, 2);
  clips[0].frames.row(0) << 1, 2, 3, 4;  // row 1 stays constant
  NormStats s = NormStats::Fit(clips);
  EXPECT_FALSE(s.constant[0]);
  EXPECT_TRUE(s.constant[1]);
  EXPECT_EQ(s.std[1], 1.0f);
  Eigen::MatrixXf x = clips[0].frames;
  s.Normalize(&x);
  EXPECT_TRUE(x.allFinite());
  EXPECT_NEAR(x.row(0).mean(), 0.0f, 1e-6);
  EXPECT_NEAR(x(1, 2), 0.0f, 1e-6);
  s.Denormalize(&x);
  EXPECT_TRUE(x.isApprox(clips[0].frames, 1e-6f));
}

TEST(NormStats, AFloorLiftsOnlyTheChannelsThatBarelyMove) {
  std::vector<MotionClip> clips = MakeClips(1, 4, 3);
  clips[0].frames.row(0) << 1, 2, 3, 4;              // std 1.118
  clips[0].frames.row(1) << 0, 1e-3f, 0, 1e-3f;      // std 5e-4: barely moves
  clips[0].frames.row(2) << 0.5f, 0.5f, 0.5f, 0.5f;  // constant
  NormStats plain = NormStats::Fit(clips), floored = NormStats::Fit(clips, 0.02);
  EXPECT_NEAR(plain.std[1], 5e-4f, 1e-6f);
  EXPECT_EQ(floored.std[1], 0.02f);
  EXPECT_EQ(floored.std[0], plain.std[0]);
  EXPECT_EQ(floored.mean, plain.mean);
  EXPECT_TRUE(floored.constant[2]);
  EXPECT_EQ(floored.std[2], 1.0f);
  // A change of 0.01 on an unseen take reads as 20 sigma unfloored, 0.5 floored.
  Eigen::MatrixXf x(3, 1);
  x << 2.5f, 0.0105f, 0.5f;
  Eigen::MatrixXf a = x, b = x;
  plain.Normalize(&a);
  floored.Normalize(&b);
  EXPECT_NEAR(a(1, 0), 20.0f, 1e-2f);
  EXPECT_NEAR(b(1, 0), 0.5f, 1e-3f);
  floored.Denormalize(&b);
  EXPECT_TRUE(b.isApprox(x, 1e-6f));
}

TEST(SplitByFile, DeterministicDisjointAndComplete) {
  std::vector<MotionClip> clips = MakeClips(20, 5);
  Split a = SplitByFile(clips, 0.25, 7), b = SplitByFile(clips, 0.25, 7),
        c = SplitByFile(clips, 0.25, 8);
  ASSERT_EQ(a.test.size(), 5u);
  ASSERT_EQ(a.train.size(), 15u);
  std::set<std::string> test, train;
  for (auto& x : a.test) test.insert(x.source);
  for (auto& x : a.train) train.insert(x.source);
  for (auto& s : test) EXPECT_EQ(train.count(s), 0u);
  EXPECT_EQ(test.size() + train.size(), 20u);
  for (size_t i = 0; i < a.test.size(); ++i) EXPECT_EQ(a.test[i].source, b.test[i].source);
  bool differs = false;
  for (size_t i = 0; i < a.test.size(); ++i) differs |= a.test[i].source != c.test[i].source;
  EXPECT_TRUE(differs) << "another seed should give another split";
  // Input order does not matter.
  std::vector<MotionClip> reversed(clips.rbegin(), clips.rend());
  Split d = SplitByFile(reversed, 0.25, 7);
  for (size_t i = 0; i < a.test.size(); ++i) EXPECT_EQ(a.test[i].source, d.test[i].source);
}

TEST(SplitByFile, KeepsOneOnEachSide) {
  std::vector<MotionClip> clips = MakeClips(2, 5);
  Split s = SplitByFile(clips, 0.01, 1);
  EXPECT_EQ(s.test.size(), 1u);
  EXPECT_EQ(s.train.size(), 1u);
}

// Clips of one take (face frames paired with several head tracks, named
// "<take>+head:<body take>") stay together on one side; with one clip per
// file the split is the one clips were split by before takes were grouped
// (the shipped models' recorded splits depend on it).
TEST(SplitByFile, KeepsTheClipsOfATakeTogether) {
  std::vector<MotionClip> clips;
  for (int take = 0; take < 9; ++take) {
    for (int h = 0; h < 5 + take; ++h) {
      MotionClip c;
      c.source = "face/take" + std::to_string(take) + ".csv+head:body/h" + std::to_string(h);
      c.frames = Eigen::MatrixXf::Zero(3, 4);
      clips.push_back(std::move(c));
    }
  }
  EXPECT_EQ(TakeOfSource(clips[0].source), "face/take0.csv");
  EXPECT_EQ(TakeOfSource("body/a.bvh"), "body/a.bvh");
  for (uint64_t seed : {1, 7919}) {
    const Split s = SplitByFile(clips, 0.2, seed);
    std::set<std::string_view> test, train;
    for (const MotionClip& c : s.test) test.insert(TakeOfSource(c.source));
    for (const MotionClip& c : s.train) train.insert(TakeOfSource(c.source));
    EXPECT_EQ(test.size(), 2u) << "ceil(0.2 x 9 takes)";
    EXPECT_EQ(train.size(), 7u);
    for (std::string_view t : test) EXPECT_EQ(train.count(t), 0u) << t;
    EXPECT_EQ(s.test.size() + s.train.size(), clips.size());
  }
  // One clip per file: the clip-by-clip shuffle of before, clip for clip.
  std::vector<MotionClip> files = MakeClips(20, 5);
  std::vector<int> order(files.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = static_cast<int>(i);
  std::sort(order.begin(), order.end(),
            [&](int a, int b) { return files[a].source < files[b].source; });
  Rng rng(7);
  for (size_t i = order.size(); i > 1; --i) std::swap(order[i - 1], order[rng.Below(i)]);
  const Split s = SplitByFile(files, 0.25, 7);
  ASSERT_EQ(s.test.size(), 5u);
  for (size_t i = 0; i < 5; ++i) EXPECT_EQ(s.test[i].source, files[order[i]].source) << i;
  for (size_t i = 5; i < 20; ++i) EXPECT_EQ(s.train[i - 5].source, files[order[i]].source) << i;
}

// K folds by file: each file is held out exactly once, the folds differ in
// size by at most one, and train/test never share a file.
TEST(SplitByFold, EveryFileIsTestedOnceAcrossTheFolds) {
  std::vector<MotionClip> clips = MakeClips(12, 5);
  std::map<std::string, int> tested;
  for (int k = 0; k < 5; ++k) {
    Split s = SplitByFold(clips, 5, k, 3);
    EXPECT_EQ(s.test.size() + s.train.size(), 12u);
    EXPECT_TRUE(s.test.size() == 2u || s.test.size() == 3u) << s.test.size();
    std::set<std::string> train;
    for (auto& x : s.train) train.insert(x.source);
    for (auto& x : s.test) {
      EXPECT_EQ(train.count(x.source), 0u) << x.source;
      ++tested[x.source];
    }
  }
  EXPECT_EQ(tested.size(), 12u);
  for (const auto& [name, n] : tested) EXPECT_EQ(n, 1) << name;
  // Deterministic, and independent of input order.
  std::vector<MotionClip> reversed(clips.rbegin(), clips.rend());
  Split a = SplitByFold(clips, 5, 2, 3), b = SplitByFold(reversed, 5, 2, 3);
  ASSERT_EQ(a.test.size(), b.test.size());
  for (size_t i = 0; i < a.test.size(); ++i) EXPECT_EQ(a.test[i].source, b.test[i].source);
}

TEST(WindowSampler, NeverCrossesAFileBoundary) {
  std::vector<MotionClip> clips = MakeClips(3, 7);
  clips[1].frames = Eigen::MatrixXf::Constant(3, 4, 1.0f);  // shorter than a window: no windows
  WindowSampler w(&clips, 5);
  EXPECT_EQ(w.num_windows(), 3 + 3);
  Rng rng(3);
  Eigen::MatrixXf out(3, 5);
  for (int i = 0; i < 200; ++i) {
    auto win = w.Sample(&rng);
    EXPECT_NE(win.first, 1);
    EXPECT_LE(win.second + 5, clips[win.first].num_frames());
    w.Copy(win, out);
    // Each fixture clip is constant at its index, so a crossing window would mix values.
    EXPECT_EQ(out.minCoeff(), out.maxCoeff());
  }
}

TEST(WindowSampler, ClipWeightsSetHowOftenEachClipIsDrawn) {
  std::vector<MotionClip> clips = MakeClips(4, 12);
  clips[2].frames = Eigen::MatrixXf::Constant(3, 8, 2.0f);  // 4 windows of 5 against 8
  WindowSampler w(&clips, 5);
  // Clip 0 weight 1, clip 1 weight 0 (never drawn), clip 2 weight 2 (half
  // the windows: the same share as clip 0), clip 3 weight 3.
  w.SetClipWeights({1, 0, 2, 3});
  std::vector<int> drawn(4, 0);
  std::vector<std::vector<int>> starts(4, std::vector<int>(8, 0));
  Rng rng(5);
  const int n = 40000;
  for (int i = 0; i < n; ++i) {
    auto [c, s] = w.Sample(&rng);
    ASSERT_LE(s + 5, clips[c].num_frames());
    ++drawn[c];
    ++starts[c][s];
  }
  EXPECT_EQ(drawn[1], 0);
  // Expected shares 8 : 0 : 8 : 24 of 40 (binomial sd ~ 0.2 %).
  EXPECT_NEAR(drawn[0] / double(n), 0.2, 0.01);
  EXPECT_NEAR(drawn[2] / double(n), 0.2, 0.01);
  EXPECT_NEAR(drawn[3] / double(n), 0.6, 0.01);
  // Within a clip every window alike.
  for (int s = 0; s < 4; ++s) EXPECT_NEAR(starts[2][s] / double(drawn[2]), 0.25, 0.03);
  for (int s = 0; s < 8; ++s) EXPECT_NEAR(starts[3][s] / double(drawn[3]), 0.125, 0.02);

  // No weights: the uniform draw, the same windows for the same seed.
  WindowSampler plain(&clips, 5);
  w.SetClipWeights({});
  Rng a(9), b(9);
  for (int i = 0; i < 100; ++i) EXPECT_EQ(w.Sample(&a), plain.Sample(&b));
}

TEST(ActionBalanceWeights, GivesEveryActionTheSameShareAtPowerOne) {
  std::vector<MotionClip> clips = MakeClips(4, 10);
  clips[0].action = clips[1].action = "walk";      // 20 frames
  clips[2].action = "dash";                        // 10 frames
  clips[3].frames = Eigen::MatrixXf::Zero(3, 30);  // unlabelled: 30 frames, a group of its own
  auto weighted = [&](const std::vector<double>& w, const std::string& action) {
    double sum = 0, all = 0;
    for (size_t i = 0; i < clips.size(); ++i) {
      all += w[i] * clips[i].num_frames();
      if (clips[i].action == action) sum += w[i] * clips[i].num_frames();
    }
    return sum / all;
  };
  const std::vector<double> one = ActionBalanceWeights(clips, 1);
  ASSERT_EQ(one.size(), clips.size());
  EXPECT_EQ(one[0], one[1]);  // one action, one weight
  for (const char* a : {"walk", "dash", ""}) EXPECT_NEAR(weighted(one, a), 1.0 / 3, 1e-9) << a;
  EXPECT_EQ(ActionBalanceWeights(clips, 0), std::vector<double>(4, 1.0));
  // Between: the rare action gains, the common loses, the order is kept.
  const std::vector<double> half = ActionBalanceWeights(clips, 0.5);
  EXPECT_GT(weighted(half, "dash"), 10.0 / 60);
  EXPECT_LT(weighted(half, "dash"), 1.0 / 3);
  EXPECT_LT(weighted(half, ""), 30.0 / 60);
  EXPECT_GT(weighted(half, ""), weighted(half, "walk"));
}

TEST(LoadDataset, LoadsFoldersOfBothKinds) {
  testing_util::TempDir dir;
  testing_util::WriteText(dir.File("body/a.bvh"), testing_util::SixChannelBvh(60, 60));
  testing_util::WriteText(dir.File("body/sub/b.bvh"), testing_util::SixChannelBvh(30, 30, 1));
  testing_util::WriteText(dir.File("face/a.csv"), testing_util::LiveLinkCsv(60, 60, 60, false, 6));
  testing_util::WriteText(dir.File("face/b.csv"), testing_util::LiveLinkCsv(30, 30, 60, true));
  LoadOptions body;
  body.kind = MotionKind::kBody;
  body.paths = {dir.File("body")};
  absl::StatusOr<Dataset> b = LoadDataset(body);
  ASSERT_TRUE(b.ok()) << b.status();
  ASSERT_EQ(b->clips.size(), 2u);
  EXPECT_EQ(b->spec.motion_root, "Hips");
  EXPECT_EQ(b->clips[0].num_frames(), 30);  // 60 frames at 60 fps -> 30 at 30 fps
  LoadOptions face;
  face.kind = MotionKind::kFace;
  face.paths = {dir.File("face")};
  absl::StatusOr<Dataset> f = LoadDataset(face);
  ASSERT_TRUE(f.ok()) << f.status();
  EXPECT_EQ(f->clips.size(), 2u);
  EXPECT_EQ(f->lost_rows, 10);
  EXPECT_EQ(f->spec.dim(), 4);
}

TEST(LoadDataset, OneMalformedFileFailsTheLoadAndIsNamed) {
  testing_util::TempDir dir;
  testing_util::WriteText(dir.File("a.csv"), testing_util::LiveLinkCsv(30, 30, 30));
  testing_util::WriteText(dir.File("b.csv"), "Timecode,BlendshapeCount,A\n10:00:00:01.000,1,zz\n");
  LoadOptions face;
  face.paths = {dir.path()};
  absl::StatusOr<Dataset> f = LoadDataset(face);
  ASSERT_FALSE(f.ok());
  EXPECT_NE(f.status().message().find("b.csv:2"), std::string::npos) << f.status();
  face.paths = {dir.File("missing")};
  EXPECT_EQ(LoadDataset(face).status().code(), absl::StatusCode::kNotFound);
}

}  // namespace
}  // namespace undriven
