// LoadMotionModel: what a checkpoint holds, the token sources a model can
// make, compatibility, and the errors for incomplete or inconsistent ones.
#include "engine/model/motion_model.h"

#include <cmath>

#include "engine/checkpoint/model_dir.h"
#include "engine/model/head_motion.h"
#include "gtest/gtest.h"
#include "test_model.h"
#include "test_util.h"

namespace undriven {
namespace {

std::vector<int> Draw(TokenSource& s, int n) {
  std::vector<int> out;
  for (int i = 0; i < n; ++i) out.push_back(s.Next());
  return out;
}

TEST(MotionModel, LoadsEveryPartOfAServableCheckpoint) {
  const Checkpoint c = testing_util::MakeTestModel(1, /*with_prior=*/true);
  absl::StatusOr<std::shared_ptr<const MotionModel>> m =
      LoadMotionModel(c, {.require_policy = true});
  ASSERT_TRUE(m.ok()) << m.status();
  const MotionModel& model = **m;
  EXPECT_EQ(model.dim(), 4);
  EXPECT_EQ(model.spec().names, c.spec.names);
  EXPECT_EQ(model.norm().mean, c.norm.mean);
  EXPECT_EQ(model.codebook_size(), 8);
  ASSERT_TRUE(model.has_policy());
  EXPECT_EQ(model.window(), 4);
  EXPECT_EQ(&model.vqvae(), &model.policy()->vqvae()) << "one VQ-VAE, shared with the policy";
  EXPECT_TRUE(model.has_prior());
  EXPECT_TRUE(CheckpointHasPolicy(c));
  EXPECT_TRUE(CheckpointHasTokenPrior(c));
}

TEST(MotionModel, TokenSourcesFollowWhatTheModelHas) {
  Checkpoint c = testing_util::MakeTestModel(1, /*with_prior=*/true);
  std::shared_ptr<const MotionModel> m = *LoadMotionModel(c);
  // The test prior has no token frequencies: data-frequency tokens need them.
  EXPECT_TRUE(m->Supports(TokenSourceKind::kUniform));
  EXPECT_FALSE(m->Supports(TokenSourceKind::kDataFrequency));
  EXPECT_TRUE(m->Supports(TokenSourceKind::kAutoregressive));
  EXPECT_EQ(
      m->SupportedTokenSources(),
      (std::vector<TokenSourceKind>{TokenSourceKind::kUniform, TokenSourceKind::kAutoregressive}));
  absl::StatusOr<std::unique_ptr<TokenSource>> df =
      m->MakeTokenSource({.kind = TokenSourceKind::kDataFrequency});
  EXPECT_EQ(df.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_NE(df.status().message().find("undriven-train prior"), std::string::npos) << df.status();

  // Uniform: the paper's random policy, reproducible from its seed.
  TokenSourceOptions o{.kind = TokenSourceKind::kUniform, .clip_frames = 5, .seed = 9};
  std::unique_ptr<TokenSource> a = *m->MakeTokenSource(o), b = *m->MakeTokenSource(o);
  RandomTokens reference(8, 5, 9);
  const std::vector<int> drawn = Draw(*a, 40);
  EXPECT_EQ(drawn, Draw(*b, 40));
  EXPECT_EQ(drawn, Draw(reference, 40));
  for (int i = 0; i < 40; i += 5) EXPECT_EQ(drawn[i], drawn[i + 4]) << "a token lasts clip_frames";

  // With frequencies, data-frequency tokens draw only the tokens the data uses.
  std::vector<double> unigram(8, 0.0);
  unigram[3] = 1.0;
  TokenPrior prior = *TokenPrior::FromCheckpoint(c).value();
  prior.unigram() = unigram;
  prior.SaveTo(&c);
  m = *LoadMotionModel(c);
  ASSERT_TRUE(m->Supports(TokenSourceKind::kDataFrequency));
  std::unique_ptr<TokenSource> freq =
      *m->MakeTokenSource({.kind = TokenSourceKind::kDataFrequency, .seed = 2});
  for (int t : Draw(*freq, 60)) EXPECT_EQ(t, 3);

  std::unique_ptr<TokenSource> ar =
      *m->MakeTokenSource({.kind = TokenSourceKind::kAutoregressive, .first_token = 6, .seed = 4});
  EXPECT_EQ(ar->Next(), 6) << "the autoregressive source starts from its first token";
  EXPECT_EQ(m->MakeTokenSource({.kind = TokenSourceKind::kAutoregressive, .first_token = 8})
                .status()
                .code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(m->MakeTokenSource({.clip_frames = 0}).status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(MotionModel, TheRecordedTemperatureIsTheDefaultAndABadOneIsRefused) {
  Checkpoint c = testing_util::MakeTestModel(1, /*with_prior=*/true);
  EXPECT_EQ((*LoadMotionModel(c))->default_temperature(), 1) << "the prior's own without a record";
  c.config[kDefaultTemperatureKey] = "2.5";
  std::shared_ptr<const MotionModel> m = *LoadMotionModel(c);
  EXPECT_EQ(m->default_temperature(), 2.5);
  for (const char* bad : {"0", "-1", "1000", "warm", "nan"}) {
    c.config[kDefaultTemperatureKey] = bad;
    absl::StatusOr<std::shared_ptr<const MotionModel>> r = LoadMotionModel(c);
    EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument) << bad;
    EXPECT_NE(r.status().message().find("serve.temperature"), std::string::npos) << r.status();
  }
  for (double t : {0.0, -2.0, 101.0}) {
    TokenSourceOptions o{.kind = TokenSourceKind::kAutoregressive, .temperature = t};
    EXPECT_EQ(m->MakeTokenSource(o).status().code(), absl::StatusCode::kInvalidArgument) << t;
  }
}

// How long autoregressive tokens last: the data's segment durations unless
// the model records "clip" (then clip_frames, as random tokens); a session
// may name either; a bad record is refused naming the key.
TEST(MotionModel, AutoregressiveTokensLastTheRecordedSegmentLengths) {
  Checkpoint c = testing_util::MakeTestModel(1, /*with_prior=*/true);
  std::shared_ptr<const MotionModel> m = *LoadMotionModel(c);
  EXPECT_EQ(m->default_segments(), SegmentLengths::kData) << "the data's without a record";
  std::shared_ptr<const TokenPrior> prior = m->prior();
  // Frames at which a new segment starts.
  auto starts = [](TokenSource* src, int n) {
    std::vector<int> at;
    for (int i = 0; i < n; ++i) {
      if (src->AtBoundary()) at.push_back(i);
      src->Next();
    }
    return at;
  };
  const TokenSourceOptions o{.kind = TokenSourceKind::kAutoregressive,
                             .clip_frames = 7,
                             .top_k = 8,
                             .first_token = 2,
                             .seed = 5};
  AutoregressiveTokens by_data(prior, 8, 1, 2, 5), by_clip(prior, 8, 1, 2, 5, 7);
  EXPECT_EQ(starts(m->MakeTokenSource(o)->get(), 140), starts(&by_data, 140));

  c.config[kDefaultSegmentsKey] = "clip";
  m = *LoadMotionModel(c);
  EXPECT_EQ(m->default_segments(), SegmentLengths::kClip);
  std::vector<int> every7;
  for (int i = 0; i < 140; i += 7) every7.push_back(i);
  EXPECT_EQ(starts(&by_clip, 140), every7);
  EXPECT_EQ(starts(m->MakeTokenSource(o)->get(), 140), every7);
  TokenSourceOptions data = o;
  data.segments = SegmentLengths::kData;
  AutoregressiveTokens by_data_again(prior, 8, 1, 2, 5);
  EXPECT_EQ(starts(m->MakeTokenSource(data)->get(), 140), starts(&by_data_again, 140))
      << "a session that names the data's lengths gets them";

  for (const char* bad : {"", "fixed", "20"}) {
    c.config[kDefaultSegmentsKey] = bad;
    absl::StatusOr<std::shared_ptr<const MotionModel>> r = LoadMotionModel(c);
    EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument) << bad;
    EXPECT_NE(r.status().message().find("serve.ar_segments"), std::string::npos) << r.status();
  }
}

// `mode`'s choice: simplest source first, and only a difference larger than
// the seeds' own moves the default to a more complex one.
TEST(MotionModel, AMoreComplexSourceWinsOnlyByMoreThanTheSeedsDiffer) {
  using K = TokenSourceKind;
  // Body fold 3 (RESULTS §7.5): AR 1 % lower on one seed, the seeds 3-8 apart.
  SourceChoice c = ChooseDefaultSource({{K::kUniform, 222.27, 214.42},
                                        {K::kDataFrequency, 373.4, 359.6},
                                        {K::kAutoregressive, 219.93, 212.0}});
  EXPECT_EQ(c.kind, K::kUniform) << c.why;
  EXPECT_NE(
      c.why.find("autoregressive is lower by 2.38 than uniform, within the seeds' difference 7.93"),
      std::string::npos)
      << c.why;
  EXPECT_NE(c.why.find(": uniform chosen"), std::string::npos) << c.why;
  // 12 % lower with seeds 1-2 apart: AR.
  c = ChooseDefaultSource({{K::kUniform, 168.3, 170.1}, {K::kAutoregressive, 148.3, 149.0}});
  EXPECT_EQ(c.kind, K::kAutoregressive) << c.why;
  EXPECT_NE(c.why.find("autoregressive 20.55 below uniform"), std::string::npos) << c.why;
  // Face fold 2 (RESULTS §7.5): data-frequency clearly below uniform, AR
  // lower again only by noise: data-frequency.
  c = ChooseDefaultSource({{K::kUniform, 9.09, 9.07},
                           {K::kDataFrequency, 8.11, 8.44},
                           {K::kAutoregressive, 8.32, 8.06}});
  EXPECT_EQ(c.kind, K::kDataFrequency) << c.why;
  // Data-frequency within noise of uniform, AR clearly below it: AR.
  c = ChooseDefaultSource(
      {{K::kAutoregressive, 80, 81}, {K::kDataFrequency, 99, 100}, {K::kUniform, 100, 101}});
  EXPECT_EQ(c.kind, K::kAutoregressive) << c.why;
  // A noisy winner: its own spread counts too.
  c = ChooseDefaultSource({{K::kUniform, 100, 100}, {K::kDataFrequency, 80, 100}});
  EXPECT_EQ(c.kind, K::kUniform) << c.why;
  // Uniform lowest, or the only source.
  EXPECT_EQ(ChooseDefaultSource({{K::kUniform, 90, 91}, {K::kDataFrequency, 95, 96}}).kind,
            K::kUniform);
  EXPECT_EQ(ChooseDefaultSource({{K::kUniform, 90, 91}}).kind, K::kUniform);
  // No uniform score: the simplest is the start (AR 1 lower, its seeds 9 apart).
  EXPECT_EQ(ChooseDefaultSource({{K::kDataFrequency, 95, 96}, {K::kAutoregressive, 90, 99}}).kind,
            K::kDataFrequency);
  EXPECT_EQ(ChooseDefaultSource({{K::kDataFrequency, 95, 96}, {K::kAutoregressive, 90, 91}}).kind,
            K::kAutoregressive);
  // Clips tokens (the takes' own sequences) come first: the shipped body's
  // measurement (RESULTS §11), uniform lower by noise, clips kept; clearly
  // beaten, they give way.
  c = ChooseDefaultSource({{K::kUniform, 184.65, 186.96},
                           {K::kAutoregressive, 184.87, 186.00},
                           {K::kClips, 185.53, 179.75}});
  EXPECT_EQ(c.kind, K::kClips) << c.why;
  c = ChooseDefaultSource({{K::kUniform, 150, 151}, {K::kClips, 185.5, 186}});
  EXPECT_EQ(c.kind, K::kUniform) << c.why;
}

TEST(MotionModel, WithoutAPriorOnlyUniformTokens) {
  std::shared_ptr<const MotionModel> m = *LoadMotionModel(testing_util::MakeTestModel(2, false));
  EXPECT_FALSE(m->has_prior());
  EXPECT_EQ(m->SupportedTokenSources(), std::vector<TokenSourceKind>{TokenSourceKind::kUniform});
  TokenSourceOptions ar;
  ar.kind = TokenSourceKind::kAutoregressive;
  EXPECT_EQ(m->MakeTokenSource(ar).status().code(), absl::StatusCode::kFailedPrecondition);
}

TEST(MotionModel, AVqVaeOnlyCheckpointLoadsUnlessAPolicyIsRequired) {
  Checkpoint c = testing_util::MakeTestModel(3);
  for (auto it = c.config.begin(); it != c.config.end();) {
    it = it->first.rfind("policy.", 0) == 0 ? c.config.erase(it) : std::next(it);
  }
  EXPECT_FALSE(CheckpointHasPolicy(c));
  absl::StatusOr<std::shared_ptr<const MotionModel>> m = LoadMotionModel(c);
  ASSERT_TRUE(m.ok()) << m.status();
  EXPECT_FALSE((*m)->has_policy());
  EXPECT_EQ((*m)->window(), 0);
  EXPECT_EQ((*m)->codebook_size(), 8);
  absl::StatusOr<std::shared_ptr<const MotionModel>> serving =
      LoadMotionModel(c, {.require_policy = true});
  EXPECT_EQ(serving.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_NE(serving.status().message().find("no low-level policy"), std::string::npos)
      << serving.status();
}

TEST(MotionModel, APriorOverAnotherCodebookIsRejected) {
  Checkpoint c = testing_util::MakeTestModel(4);
  Rng rng(1);
  TokenPrior prior(16, 2, 8, &rng);
  prior.durations() = {5};
  prior.SaveTo(&c);
  absl::StatusOr<std::shared_ptr<const MotionModel>> m = LoadMotionModel(c);
  EXPECT_EQ(m.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(m.status().message().find("16 tokens"), std::string::npos) << m.status();
}

TEST(MotionModel, CompatibilityIsFeaturesRateCodebookAndWindow) {
  std::shared_ptr<const MotionModel> a = *LoadMotionModel(testing_util::MakeTestModel(1));
  std::shared_ptr<const MotionModel> b = *LoadMotionModel(testing_util::MakeTestModel(2, true));
  std::shared_ptr<const MotionModel> wide =
      *LoadMotionModel(testing_util::MakeTestModel(3, false, 8, 9));
  std::shared_ptr<const MotionModel> more_tokens =
      *LoadMotionModel(testing_util::MakeTestModel(3, false, 16));
  EXPECT_TRUE(a->CompatibleWith(*b)) << "other weights and a prior do not matter";
  EXPECT_FALSE(a->CompatibleWith(*wide));
  EXPECT_FALSE(a->CompatibleWith(*more_tokens));
}

TEST(MotionModel, LoadingAFileNamesItInErrors) {
  testing_util::TempDir dir;
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 1, testing_util::MakeTestModel(1)).ok());
  const std::string path = VersionPath(dir.path(), "face", 1) + "/model.ckpt";
  absl::StatusOr<std::shared_ptr<const MotionModel>> m = LoadMotionModel(path);
  ASSERT_TRUE(m.ok()) << m.status();
  testing_util::WriteText(path, "not a checkpoint");
  m = LoadMotionModel(path);
  EXPECT_FALSE(m.ok());
  EXPECT_NE(m.status().message().find(path), std::string::npos) << m.status();
  m = LoadMotionModel(dir.File("nowhere/model.ckpt"));
  EXPECT_NE(m.status().message().find("nowhere/model.ckpt"), std::string::npos) << m.status();
}

// A face trained without head motion carries a head-pose model of its own.
TEST(MotionModel, AFaceCarriesItsHeadModel) {
  const Checkpoint head = testing_util::MakeTestHeadModel(5);
  absl::StatusOr<std::shared_ptr<const MotionModel>> m =
      LoadMotionModel(testing_util::MakeTestFaceWithHead(1, &head), {.require_policy = true});
  ASSERT_TRUE(m.ok()) << m.status();
  ASSERT_NE((*m)->head(), nullptr);
  EXPECT_EQ((*m)->head()->dim(), 3);
  EXPECT_TRUE((*m)->head()->has_policy());
  EXPECT_EQ((*m)->head_channels(), (std::array<int, 3>{4, 5, 6}));
  EXPECT_EQ((*m)->head_source(), (*m)->head()->default_source());
  EXPECT_EQ((*m)->head_top_k(), (*m)->head()->default_top_k());
  // The face can choose its head's tokens: autoregressive from a head model
  // with a prior, top-3.
  const Checkpoint with_prior = testing_util::MakeTestHeadModel(5, true);
  Checkpoint chosen = testing_util::MakeTestFaceWithHead(1, &with_prior);
  chosen.config[kHeadSourceKey] = "autoregressive";
  chosen.config[kHeadTopKKey] = "3";
  absl::StatusOr<std::shared_ptr<const MotionModel>> ar = LoadMotionModel(chosen);
  ASSERT_TRUE(ar.ok()) << ar.status();
  EXPECT_EQ((*ar)->head_source(), TokenSourceKind::kAutoregressive);
  EXPECT_EQ((*ar)->head_top_k(), 3);
  HeadMotion h(**ar, 1, Eigen::MatrixXf());
  Eigen::VectorXf f = Eigen::VectorXf::Zero(7);
  for (int t = 0; t < 50; ++t) ASSERT_TRUE(h.StepOne(f.data()));
  absl::StatusOr<std::shared_ptr<const MotionModel>> plain =
      LoadMotionModel(testing_util::MakeTestFaceWithHead(1, nullptr));
  ASSERT_TRUE(plain.ok());
  EXPECT_EQ((*plain)->head(), nullptr);
}

TEST(MotionModel, ABadHeadModelIsRefusedNamingIt) {
  auto error = [](const Checkpoint& c) {
    absl::Status s = LoadMotionModel(c).status();
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << s;
    EXPECT_NE(s.message().find(kHeadModelKey), std::string::npos) << s;
    return std::string(s.message());
  };
  Checkpoint head = testing_util::MakeTestHeadModel(5);
  Checkpoint face = testing_util::MakeTestFaceWithHead(1, &head);
  face.config[kHeadModelKey] = "not a checkpoint";
  EXPECT_NE(error(face).find("unreadable"), std::string::npos);
  Checkpoint other = head;
  other.spec.names = {"A", "B", "C"};
  EXPECT_NE(error(testing_util::MakeTestFaceWithHead(1, &other)).find("HeadYaw, HeadPitch"),
            std::string::npos);
  other = head;
  other.spec.fps = 60;
  EXPECT_NE(error(testing_util::MakeTestFaceWithHead(1, &other)).find("60 fps"), std::string::npos);
  Checkpoint no_policy = head;
  no_policy.model_type = "vqvae";
  for (auto it = no_policy.tensors.begin(); it != no_policy.tensors.end();)
    it = it->first.rfind("policy.", 0) == 0 ? no_policy.tensors.erase(it) : std::next(it);
  error(testing_util::MakeTestFaceWithHead(1, &no_policy));
  // Head tokens the head model cannot make, or a top-k past its codebook.
  Checkpoint ar_without_prior = testing_util::MakeTestFaceWithHead(1, &head);
  ar_without_prior.config[kHeadSourceKey] = "autoregressive";
  absl::Status s = LoadMotionModel(ar_without_prior).status();
  EXPECT_NE(s.message().find(kHeadSourceKey), std::string::npos) << s;
  Checkpoint bad_k = testing_util::MakeTestFaceWithHead(1, &head);
  bad_k.config[kHeadTopKKey] = "9";
  s = LoadMotionModel(bad_k).status();
  EXPECT_NE(s.message().find("head_model.top_k must be 1..8"), std::string::npos) << s;
  bad_k.config[kHeadTopKKey] = "1";
  bad_k.config[kHeadSourceKey] = "sideways";
  s = LoadMotionModel(bad_k).status();
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << s;
  EXPECT_NE(s.message().find(kHeadSourceKey), std::string::npos) << s;
  // A face without head channels cannot take one.
  Checkpoint plain = testing_util::MakeTestModel(1, true);
  plain.config[kHeadModelKey] = EncodeCheckpoint(head);
  EXPECT_NE(error(plain).find("needs a HeadYaw channel"), std::string::npos);
}

// The head channels of a stream come from the head model; the rest stays
// the face policy's.
TEST(HeadMotion, WritesTheHeadModelsFramesIntoTheHeadChannels) {
  const Checkpoint head = testing_util::MakeTestHeadModel(5);
  std::shared_ptr<const MotionModel> m =
      *LoadMotionModel(testing_util::MakeTestFaceWithHead(1, &head));
  const OutputStats& hs = *m->head()->output_stats();
  HeadMotion a(*m, 3, Eigen::MatrixXf()), b(*m, 3, Eigen::MatrixXf());
  Eigen::MatrixXf frames(7, 200);
  double moved = 0;
  for (int t = 0; t < 200; ++t) {
    Eigen::VectorXf f = Eigen::VectorXf::Constant(7, 0.25f), g = f;
    ASSERT_TRUE(a.StepOne(f.data()));
    ASSERT_TRUE(b.StepOne(g.data()));
    EXPECT_EQ(f, g) << "same seed, same head motion";
    for (int i = 0; i < 4; ++i) EXPECT_EQ(f[i], 0.25f) << "face channels untouched";
    for (int i = 0; i < 3; ++i) {
      EXPECT_GE(f[4 + i], hs.lo[i]);
      EXPECT_LE(f[4 + i], hs.hi[i]);
    }
    if (t > 0) moved += (f.tail(3) - frames.col(t - 1).tail(3)).norm();
    frames.col(t) = f;
  }
  EXPECT_GT(moved, 0) << "the head moves";
  // A head frame that is not finite never leaves: the last good one does.
  const float nan3[3] = {std::nanf(""), 0.0f, 0.0f};
  Eigen::VectorXf f0 = frames.col(199);
  EXPECT_FALSE(a.Write(nan3, f0.data()));
  EXPECT_TRUE(f0.allFinite());
  EXPECT_EQ(f0.tail(3), frames.col(199).tail(3));
  // Started from frames (a resumed stream): the head goes on from there.
  Eigen::MatrixXf initial = Eigen::MatrixXf::Zero(7, 4);
  initial.bottomRows(3).setConstant(0.1f);
  HeadMotion resumed(*m, 9, initial);
  Eigen::VectorXf f = Eigen::VectorXf::Zero(7);
  ASSERT_TRUE(resumed.StepOne(f.data()));
  EXPECT_LT((f.tail(3) - Eigen::Vector3f::Constant(0.1f)).norm(), 3 * 0.1f * 3.0f)
      << "one bounded step (|delta| <= 3 std) from where it was";
}

}  // namespace
}  // namespace undriven
