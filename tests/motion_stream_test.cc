// The engine's frame pipeline (engine/model/motion_stream.h): what the
// server's sessions and the tools' rollouts share.
#include "engine/model/motion_stream.h"

#include <cmath>

#include "engine/model/motion_model.h"
#include "gtest/gtest.h"
#include "test_model.h"

namespace undriven {
namespace {

std::shared_ptr<const MotionModel> FaceWithHead() {
  Checkpoint head = testing_util::MakeTestHeadModel(5);
  absl::StatusOr<std::shared_ptr<const MotionModel>> m =
      LoadMotionModel(testing_util::MakeTestFaceWithHead(1, &head));
  EXPECT_TRUE(m.ok()) << m.status();
  return *m;
}

std::vector<MotionClip> Starts(const MotionModel& m) {
  MotionClip c;
  c.frames = Eigen::MatrixXf::Random(m.dim(), 3 * m.window() + 5) * 0.5f;  // normalised
  return {c};
}

// The tools' streams are the server's: finite, in the output stage's range,
// the head channels moving, the tokens asked for recorded, the same for the
// same seed and another for another.
TEST(MotionStream, RolloutsAreStreamedFramesAndRepeatForTheSeed) {
  std::shared_ptr<const MotionModel> m = FaceWithHead();
  ASSERT_NE(m->head(), nullptr);
  const std::vector<MotionClip> starts = Starts(*m);
  StreamRolloutOptions o;
  o.seqs = 5;
  o.length = 60;
  o.seed = 3;
  const int K = m->codebook_size();
  auto tokens = [&](int i) -> std::unique_ptr<TokenSource> {
    return std::make_unique<RandomTokens>(K, 7, 100 + static_cast<uint64_t>(i));
  };
  StreamRollouts a = MakeStreamRollouts(*m, starts, o, tokens);
  ASSERT_EQ(a.frames.size(), 5u);
  EXPECT_EQ(a.replaced, 0);
  const OutputStats& range = *m->output_stats();
  for (int i = 0; i < 5; ++i) {
    ASSERT_EQ(a.frames[i].cols(), 60);
    EXPECT_TRUE(a.frames[i].allFinite());
    for (int c = 0; c < m->dim(); ++c) {
      EXPECT_GE(a.frames[i].row(c).minCoeff(), range.lo[c] - 1e-5f) << "channel " << c;
      EXPECT_LE(a.frames[i].row(c).maxCoeff(), range.hi[c] + 1e-5f) << "channel " << c;
    }
    // The head channels (the last three) move.
    EXPECT_GT((a.frames[i].bottomRows(3).rowwise().maxCoeff() -
               a.frames[i].bottomRows(3).rowwise().minCoeff())
                  .sum(),
              0);
    // The tokens are the source's.
    std::unique_ptr<TokenSource> src = tokens(i);
    for (int t = 0; t < 60; ++t) EXPECT_EQ(a.tokens[i][t], src->Next()) << i << " " << t;
  }
  StreamRollouts b = MakeStreamRollouts(*m, starts, o, tokens);
  for (int i = 0; i < 5; ++i) EXPECT_EQ(a.frames[i], b.frames[i]) << "stream " << i;
  o.seed = 4;
  StreamRollouts c = MakeStreamRollouts(*m, starts, o, tokens);
  EXPECT_NE(a.frames[0], c.frames[0]);
}

// A frame that is not finite never leaves the pipeline: the last good one
// goes out instead and back into the policy's window.
TEST(MotionStream, AFrameThatIsNotFiniteIsReplacedByTheLastGoodOne) {
  std::shared_ptr<const MotionModel> m = FaceWithHead();
  MotionStream::Options so;
  so.window = Eigen::MatrixXf::Zero(m->dim(), m->window());
  so.output_seed = 9;
  so.head_seed = 10;
  MotionStream s(*m, so);
  StreamStepScratch scratch;
  Eigen::VectorXf good;
  for (int t = 0; t < 5; ++t) {
    s.SetToken(t % m->codebook_size());
    StepStreams(
        *m, 1, [&](size_t) { return &s; }, &scratch,
        [&](size_t, Eigen::Ref<const Eigen::VectorXf> f, bool ok) {
          EXPECT_TRUE(ok);
          good = f;
        });
  }
  EXPECT_EQ(s.last_good(), good);
  Eigen::VectorXf bad = Eigen::VectorXf::Constant(m->dim(), std::nanf(""));
  const Eigen::VectorXf before = s.policy_state()->window.col(m->window() - 2);
  EXPECT_FALSE(s.Finish(bad, nullptr));
  EXPECT_EQ(bad, good) << "the last good frame goes out";
  EXPECT_TRUE(s.policy_state()->window.allFinite());
  EXPECT_EQ(Eigen::VectorXf(s.policy_state()->window.col(m->window() - 1)), before)
      << "and the window's newest frame is the one before";
}

}  // namespace
}  // namespace undriven
