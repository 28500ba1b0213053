// Named control's engine side: labels read from the data, the label library
// in a checkpoint, clips tokens, and the recogniser the measurements use.
#include "engine/data/labels.h"

#include <set>

#include "Eigen/Geometry"
#include "engine/checkpoint/checkpoint.h"
#include "engine/data/dataset.h"
#include "engine/metrics/recogniser.h"
#include "engine/model/motion_model.h"
#include "engine/tokens/label_library.h"
#include "gtest/gtest.h"
#include "test_model.h"
#include "test_util.h"

namespace undriven {
namespace {

using testing_util::TempDir;
using testing_util::WriteText;

LoadOptions Options(MotionKind kind, const std::string& dir) {
  LoadOptions o;
  o.kind = kind;
  o.paths = {dir};
  return o;
}

// A Bandai-style folder: two labelled takes, one without labels.
void WriteBandaiFolder(const std::string& dir) {
  WriteText(dir + "/cfg/content_label.txt", "dataset-1_walk\ndataset-1_wave-right-hand\n");
  WriteText(dir + "/cfg/style_label.txt", "dataset-1_normal\ndataset-1_tired\n");
  WriteText(dir + "/a.bvh", testing_util::SixChannelBvh(30, 30, 1));
  WriteText(dir + "/a.json", "{\"content\": 1, \"style\": 1}");
  WriteText(dir + "/b.bvh", testing_util::SixChannelBvh(30, 30, 2));
  WriteText(dir + "/b.json", "{\"content\":0,\"style\":0}");
  WriteText(dir + "/c.bvh", testing_util::SixChannelBvh(30, 30, 3));
}

TEST(Labels, ReadFromTheJsonBesideATakeWithoutTheDatasetPrefix) {
  TempDir dir;
  WriteBandaiFolder(dir.path());
  absl::StatusOr<ClipLabels> a = ReadBodyLabels(dir.File("a.bvh"));
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->action, "wave-right-hand");
  EXPECT_EQ(a->style, "tired");
  absl::StatusOr<ClipLabels> c = ReadBodyLabels(dir.File("c.bvh"));
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_TRUE(c->action.empty() && c->style.empty()) << "no JSON: unlabelled, not an error";

  absl::StatusOr<Dataset> ds = LoadDataset(Options(MotionKind::kBody, dir.path()));
  ASSERT_TRUE(ds.ok()) << ds.status();
  ASSERT_EQ(ds->clips.size(), 3u);
  EXPECT_EQ(ds->clips[0].action, "wave-right-hand");
  EXPECT_EQ(ds->clips[1].action, "walk");
  EXPECT_EQ(ds->clips[1].style, "normal");
  EXPECT_EQ(ds->clips[2].action, "");
}

TEST(Labels, AMalformedLabelFileFailsTheLoadNamingIt) {
  TempDir dir;
  WriteBandaiFolder(dir.path());
  WriteText(dir.File("a.json"), "{\"content\": \"walk\"}");
  absl::StatusOr<ClipLabels> a = ReadBodyLabels(dir.File("a.bvh"));
  ASSERT_FALSE(a.ok());
  EXPECT_EQ(a.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(a.status().message().find("a.json"), std::string::npos) << a.status();
  absl::StatusOr<Dataset> ds = LoadDataset(Options(MotionKind::kBody, dir.path()));
  EXPECT_FALSE(ds.ok());

  WriteText(dir.File("a.json"), "{\"content\": 7, \"style\": 0}");
  a = ReadBodyLabels(dir.File("a.bvh"));
  ASSERT_FALSE(a.ok());
  EXPECT_NE(a.status().message().find("content 7 is past the 2"), std::string::npos) << a.status();
}

TEST(Labels, FaceEmotionsMirrorsAndPrefixes) {
  EXPECT_EQ(FaceEmotionFromPath("x/angry_myslate_164_iPhone_cal.csv"), "angry");
  EXPECT_EQ(FaceEmotionFromPath("happy.csv"), "happy");
  EXPECT_EQ(FaceEmotionFromPath("Sad-2.csv"), "sad");
  EXPECT_EQ(FaceEmotionFromPath("alex_rom_3.csv"), "");
  EXPECT_EQ(FaceEmotionFromPath("sadness.csv"), "sad");
  EXPECT_EQ(MirrorLabel("wave-right-hand"), "wave-left-hand");
  EXPECT_EQ(MirrorLabel("walk-turn-left"), "walk-turn-right");
  EXPECT_EQ(MirrorLabel("bow"), "bow");
  EXPECT_EQ(StripDatasetPrefix("dataset-2_walk"), "walk");
  EXPECT_EQ(StripDatasetPrefix("dataset-_walk"), "dataset-_walk");
  EXPECT_EQ(StripDatasetPrefix("walk"), "walk");

  TempDir dir;
  WriteText(dir.File("sad_1.csv"), testing_util::LiveLinkCsv(20, 30, 30));
  WriteText(dir.File("rom_1.csv"), testing_util::LiveLinkCsv(20, 30, 30));
  absl::StatusOr<Dataset> ds = LoadDataset(Options(MotionKind::kFace, dir.path()));
  ASSERT_TRUE(ds.ok()) << ds.status();
  ASSERT_EQ(ds->clips.size(), 2u);
  EXPECT_EQ(ds->clips[0].style, "");  // rom_1
  EXPECT_EQ(ds->clips[1].style, "sad");
}

std::shared_ptr<const LabelLibrary> TestLibrary() {
  Checkpoint c = testing_util::MakeTestModel(1);
  testing_util::AddTestLabels(&c);
  absl::StatusOr<std::shared_ptr<const LabelLibrary>> lib = LabelLibrary::FromCheckpoint(c, 8);
  EXPECT_TRUE(lib.ok()) << lib.status();
  return lib.ok() ? *lib : nullptr;
}

TEST(LabelLibrary, RoundTripsThroughACheckpointWithShares) {
  std::shared_ptr<const LabelLibrary> lib = TestLibrary();
  ASSERT_NE(lib, nullptr);
  EXPECT_EQ(lib->actions(), (std::vector<std::string>{"bow", "wave"}));
  EXPECT_EQ(lib->styles(), (std::vector<std::string>{"happy", "tired"}));
  // bow 12 frames, wave 16 + 10, of 38.
  EXPECT_NEAR(lib->action_shares()[0], 12.0 / 38, 1e-5);
  EXPECT_NEAR(lib->style_shares()[1], 22.0 / 38, 1e-5);
  ASSERT_EQ(lib->sequences().size(), 3u);
  EXPECT_EQ(lib->sequences()[1].segments, (std::vector<std::pair<int, int>>{{5, 8}, {6, 8}}));
}

TEST(LabelLibrary, ACorruptLibraryIsRefusedNamingThePart) {
  Checkpoint c = testing_util::MakeTestModel(1);
  testing_util::AddTestLabels(&c);
  Checkpoint bad = c;
  bad.tensors["labels.segments"](0, 0) = 99;  // a token past the codebook
  absl::StatusOr<std::shared_ptr<const LabelLibrary>> lib = LabelLibrary::FromCheckpoint(bad, 8);
  ASSERT_FALSE(lib.ok());
  EXPECT_NE(lib.status().message().find("labels.segments"), std::string::npos) << lib.status();
  bad = c;
  bad.tensors["labels.sequences"](0, 0) = 5;  // an action index past the list
  EXPECT_FALSE(LabelLibrary::FromCheckpoint(bad, 8).ok());
  bad = c;
  bad.config["labels.action_shares"] = "0.5";
  EXPECT_FALSE(LabelLibrary::FromCheckpoint(bad, 8).ok());
  // And the model will not load with it: a corrupt checkpoint never serves.
  bad = c;
  bad.tensors["labels.segments"](1, 0) = 0;  // a zero-length segment
  EXPECT_FALSE(LoadMotionModel(bad).ok());
  Checkpoint none = testing_util::MakeTestModel(1);
  absl::StatusOr<std::shared_ptr<const LabelLibrary>> absent =
      LabelLibrary::FromCheckpoint(none, 8);
  ASSERT_TRUE(absent.ok());
  EXPECT_EQ(*absent, nullptr);
}

TEST(LabelLibrary, SelectNamesWhatTheModelKnows) {
  std::shared_ptr<const LabelLibrary> lib = TestLibrary();
  ASSERT_NE(lib, nullptr);
  EXPECT_EQ(*lib->Select("wave", ""), (std::vector<int>{1, 2}));
  EXPECT_EQ(*lib->Select("", "tired"), (std::vector<int>{0, 2}));
  EXPECT_EQ(*lib->Select("wave", "tired"), (std::vector<int>{2}));
  EXPECT_EQ(lib->Select("", "")->size(), 3u);
  absl::StatusOr<std::vector<int>> kick = lib->Select("kick", "");
  ASSERT_FALSE(kick.ok());
  EXPECT_EQ(kick.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(kick.status().message().find("bow, wave"), std::string::npos) << kick.status();
  absl::StatusOr<std::vector<int>> none = lib->Select("bow", "happy");
  ASSERT_FALSE(none.ok());
  EXPECT_NE(none.status().message().find("bow comes in: tired"), std::string::npos)
      << none.status();
}

TEST(ClipTokens, PlaysATakesSegmentsAtItsSpeedThenAnother) {
  std::shared_ptr<const LabelLibrary> lib = TestLibrary();
  ASSERT_NE(lib, nullptr);
  ClipTokenOptions o;
  o.speed_spread = 0;
  o.seed = 3;
  ClipTokens src(lib, {1}, o);  // wave/happy: 5 x 8, 6 x 8, again and again
  std::vector<int> got;
  for (int i = 0; i < 32; ++i) got.push_back(src.Next());
  for (int i = 0; i < 32; ++i) EXPECT_EQ(got[i], (i % 16) < 8 ? 5 : 6) << i;

  // Speeds vary per take, within the spread; a whole take keeps its tokens' order.
  o.speed_spread = 0.2;
  ClipTokens varied(lib, {1}, o);
  int fives = 0;
  for (int i = 0; i < 16; ++i) fives += varied.Next() == 5;
  EXPECT_GE(fives, 6);
  EXPECT_LE(fives, 10);

  // Once: one take from its start, then the end.
  o.once = true;
  o.speed_spread = 0;
  ClipTokens once(lib, {0}, o);
  EXPECT_EQ(once.current_token(), 1);
  for (int i = 0; i < 12; ++i) EXPECT_EQ(once.Next(), i < 6 ? 1 : 2);
  EXPECT_EQ(once.Next(), -1);
  EXPECT_TRUE(once.finished());
}

TEST(ClipTokens, EnterNearStartsAtTheSegmentClosestToAToken) {
  std::shared_ptr<const LabelLibrary> lib = TestLibrary();
  ASSERT_NE(lib, nullptr);
  ClipTokenOptions o;
  o.speed_spread = 0;
  o.once = true;
  auto distance = [](int a, int b) { return static_cast<double>((a - b) * (a - b)); };
  ClipTokens near(lib, {1}, o);  // wave/happy: 5 x 8, 6 x 8
  near.EnterNear(6, 1.0, distance);
  EXPECT_EQ(near.current_token(), 6);
  for (int i = 0; i < 8; ++i) EXPECT_EQ(near.Next(), 6);
  EXPECT_EQ(near.Next(), -1);
  // Only the first half of the segments may be entered: the first one.
  ClipTokens half(lib, {1}, o);
  half.EnterNear(6, 0.5, distance);
  EXPECT_EQ(half.current_token(), 5);
}

TEST(ClipTokens, JumpsStayInTheLabelsTakes) {
  std::shared_ptr<const LabelLibrary> lib = TestLibrary();
  ASSERT_NE(lib, nullptr);
  ClipTokenOptions o;
  o.jump = 1;
  o.seed = 5;
  o.start_anywhere = true;
  ClipTokens src(lib, *lib->Select("", "tired"), o);
  std::set<int> seen;
  for (int i = 0; i < 400; ++i) seen.insert(src.Next());
  EXPECT_EQ(seen, (std::set<int>{1, 2, 7}));
}

// `stay`: at a take's end the next take keeps the action with that chance;
// a pool of one action is played exactly as without it.
TEST(ClipTokens, StayKeepsTheActionAcrossTakes) {
  std::shared_ptr<const LabelLibrary> lib = TestLibrary();
  ASSERT_NE(lib, nullptr);
  for (double stay : {0.0, 1.0}) {
    ClipTokenOptions o;
    o.seed = 3;
    o.stay = stay;
    ClipTokens src(lib, {0, 1, 2}, o);
    const int first = lib->sequences()[src.current_sequence()].action;
    int changes = 0, takes = 0;
    for (int i = 0; i < 2000; ++i) {
      const int64_t before = src.clips_started();
      src.Next();
      if (src.clips_started() == before) continue;
      ++takes;
      changes += lib->sequences()[src.current_sequence()].action != first;
    }
    EXPECT_GT(takes, 50) << "stay " << stay;
    if (stay == 1.0) {
      EXPECT_EQ(changes, 0);
    } else {
      EXPECT_GT(changes, takes / 5);
    }
  }
  ClipTokenOptions a, b;
  a.seed = b.seed = 9;
  b.stay = 0.9;
  ClipTokens waves(lib, {1, 2}, a), waves_stay(lib, {1, 2}, b);
  for (int i = 0; i < 500; ++i) ASSERT_EQ(waves.Next(), waves_stay.Next()) << "frame " << i;
}

TEST(MotionModel, ClipsTokensTakeLabelsAndOtherSourcesDoNot) {
  Checkpoint c = testing_util::MakeTestModel(1, true);
  testing_util::AddTestLabels(&c);
  std::shared_ptr<const MotionModel> m = *LoadMotionModel(c);
  EXPECT_TRUE(m->Supports(TokenSourceKind::kClips));
  TokenSourceOptions t;
  t.kind = TokenSourceKind::kClips;
  t.action = "bow";
  std::unique_ptr<TokenSource> src = *m->MakeTokenSource(t);
  for (int i = 0; i < 50; ++i) {
    const int k = src->Next();
    EXPECT_TRUE(k == 1 || k == 2) << k;
  }
  t.kind = TokenSourceKind::kUniform;
  EXPECT_EQ(m->MakeTokenSource(t).status().code(), absl::StatusCode::kInvalidArgument);
  t.kind = TokenSourceKind::kClips;
  t.action = "kick";
  EXPECT_EQ(m->MakeTokenSource(t).status().code(), absl::StatusCode::kInvalidArgument);
  // Without a library: no clips tokens, said as such.
  std::shared_ptr<const MotionModel> plain = *LoadMotionModel(testing_util::MakeTestModel(1, true));
  EXPECT_FALSE(plain->Supports(TokenSourceKind::kClips));
  t.action = "";
  EXPECT_EQ(plain->MakeTokenSource(t).status().code(), absl::StatusCode::kFailedPrecondition);
}

TEST(MotionModel, ATokenBridgeWalksBetweenTwoTokensDecodedFrames) {
  std::shared_ptr<const MotionModel> m =
      *LoadMotionModel(testing_util::MakeTestModel(2, false, 64));
  const std::vector<std::pair<int, int>> b = m->TokenBridge(0, 63, 3, 4);
  EXPECT_LE(b.size(), 3u);
  for (const auto& [token, frames] : b) {
    EXPECT_NE(token, 0);
    EXPECT_NE(token, 63);
    EXPECT_EQ(frames % 4, 0);
  }
  EXPECT_TRUE(m->TokenBridge(5, 5, 3, 4).empty());
  EXPECT_TRUE(m->TokenBridge(5, 64, 3, 4).empty());
}

TEST(Recogniser, LearnsSeparableClassesFromWindowStatistics) {
  // Three classes of sequences: still at 0, still at 1, oscillating around 0.
  std::vector<Eigen::MatrixXd> seqs;
  std::vector<int> label;
  Rng rng(1);
  for (int i = 0; i < 30; ++i) {
    Eigen::MatrixXd s(2, 80);
    const int c = i % 3;
    for (int t = 0; t < 80; ++t) {
      s(0, t) = (c == 1 ? 1 : 0) + 0.05 * rng.Normal();
      s(1, t) = (c == 2 ? std::sin(t * 0.5) : 0) + 0.05 * rng.Normal();
    }
    seqs.push_back(s);
    label.push_back(c);
  }
  std::vector<int> owner;
  const Eigen::MatrixXd x = SlidingWindowStats(seqs, 20, 10, &owner);
  ASSERT_EQ(x.cols(), 6);
  std::vector<int> y;
  for (int o : owner) y.push_back(label[o]);
  const Recogniser r = Recogniser::Train(x, y, 3);
  const std::vector<int> p = r.Predict(x);
  int hit = 0;
  for (size_t i = 0; i < p.size(); ++i) hit += p[i] == y[i];
  EXPECT_GT(hit, 0.95 * p.size());
}

TEST(JointSpread, StillJointsSpreadZeroAndMovingOnesTheirAngle) {
  FeatureSpec spec;
  spec.kind = MotionKind::kBody;
  for (int k = 0; k < 6; ++k) spec.names.push_back("UpperArm_L_r6_" + std::to_string(k));
  Eigen::MatrixXd still(6, 120), swing(6, 120);
  for (int t = 0; t < 120; ++t) {
    double r6[6];
    RotationTo6d(Eigen::Matrix3d::Identity(), r6);
    for (int k = 0; k < 6; ++k) still(k, t) = r6[k];
    // +-0.2 rad about z, alternating: 0.2 rad from the mean, every frame.
    const double a = (t % 2 ? 0.2 : -0.2);
    RotationTo6d(Eigen::AngleAxisd(a, Eigen::Vector3d::UnitZ()).toRotationMatrix(), r6);
    for (int k = 0; k < 6; ++k) swing(k, t) = r6[k];
  }
  std::vector<double> s = JointSpread(spec, {still}, 120);
  EXPECT_NEAR(s[1], 0, 1e-6);
  EXPECT_EQ(s[0], -1);  // no upper-body joint in this rig
  s = JointSpread(spec, {swing}, 120);
  EXPECT_NEAR(s[1], 0.2, 1e-3);
}

}  // namespace
}  // namespace undriven
