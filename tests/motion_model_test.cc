// LoadMotionModel: what a checkpoint holds, the token sources a model can
// make, compatibility, and the errors for incomplete or inconsistent ones.
#include "engine/model/motion_model.h"

#include "engine/checkpoint/model_dir.h"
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

TEST(MotionModel, WithoutAPriorOnlyUniformTokens) {
  std::shared_ptr<const MotionModel> m = *LoadMotionModel(testing_util::MakeTestModel(2, false));
  EXPECT_FALSE(m->has_prior());
  EXPECT_EQ(m->SupportedTokenSources(), std::vector<TokenSourceKind>{TokenSourceKind::kUniform});
  EXPECT_EQ(m->MakeTokenSource({.kind = TokenSourceKind::kAutoregressive}).status().code(),
            absl::StatusCode::kFailedPrecondition);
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

}  // namespace
}  // namespace undriven
