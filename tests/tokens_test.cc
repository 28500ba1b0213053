// The token sources and the token prior (the high-level policies' parts).
#include <algorithm>
#include <cmath>
#include <deque>
#include <map>
#include <set>
#include <vector>

#include "engine/tokens/token_prior.h"
#include "engine/tokens/token_prior_trainer.h"
#include "engine/tokens/token_source.h"
#include "gtest/gtest.h"

namespace undriven {
namespace {

TEST(RandomTokens, NewTokenEveryClipAndCoversTheCodebook) {
  RandomTokens r(8, 5, 1);
  std::set<int> seen;
  int prev = -1, changes = 0;
  for (int t = 0; t < 4000; ++t) {
    EXPECT_EQ(r.AtBoundary(), t % 5 == 0);
    int tok = r.Next();
    if (t % 5 != 0) {
      EXPECT_EQ(tok, prev);
    }
    changes += t > 0 && tok != prev;
    seen.insert(tok);
    prev = tok;
  }
  EXPECT_EQ(seen.size(), 8u);
  EXPECT_GT(changes, 600);  // 800 draws, 7/8 of them differ from the last
}

TEST(RandomTokens, WeightsSetTheFrequencies) {
  RandomTokens r(4, 1, 3, {0.0, 3.0, 1.0, 0.0});
  std::map<int, int> n;
  for (int t = 0; t < 8000; ++t) ++n[r.Next()];
  EXPECT_EQ(n.count(0) + n.count(3), 0u);
  EXPECT_NEAR(n[1] / 8000.0, 0.75, 0.03);
}

TEST(ScriptedTokens, PlaysSegmentsInOrderAndReportsBoundaries) {
  ScriptedTokens s;
  s.Push({{3, 2}, {5, 1}}, false);
  EXPECT_EQ(s.queued_frames(), 3);
  EXPECT_TRUE(s.AtBoundary());
  EXPECT_EQ(s.Next(), 3);
  EXPECT_FALSE(s.AtBoundary());
  EXPECT_EQ(s.Next(), 3);
  EXPECT_TRUE(s.AtBoundary());
  EXPECT_EQ(s.Next(), 5);
  EXPECT_TRUE(s.empty());
  EXPECT_EQ(s.Next(), -1);
  s.Push({{1, 4}}, false);
  s.Push({{2, 1}}, true);
  EXPECT_EQ(s.queued_frames(), 1);
  EXPECT_EQ(s.Next(), 2);
}

// A prior over 6 tokens trained on the cycle 2, 5, 1, each held 12 frames;
// `ce`: its final cross-entropy.
TokenPrior CyclePrior(double* ce) {
  std::vector<int> seq;
  for (int rep = 0; rep < 60; ++rep) {
    for (int tok : {2, 5, 1}) seq.insert(seq.end(), 12, tok);
  }
  Rng rng(1);
  TokenPrior prior(6, 2, 32, &rng);
  *ce = TrainTokenPrior({seq}, {.epochs = 200, .batch = 32, .lr = 3e-3f}, &prior);
  return prior;
}

TEST(TokenPrior, LearnsACycleAndItsDurations) {
  double ce = 0;
  TokenPrior prior = CyclePrior(&ce);
  EXPECT_LT(ce, 0.2);
  for (int d : prior.durations()) EXPECT_EQ(d, 12);
  EXPECT_NEAR(prior.unigram()[5], 1.0 / 3, 1e-9);
  auto p = std::make_shared<const TokenPrior>(prior);
  AutoregressiveTokens ar(p, /*top_k=*/1, /*temperature=*/1, /*first=*/2, 9);
  std::vector<int> got;
  for (int t = 0; t < 72; ++t) got.push_back(ar.Next());
  std::vector<int> want;
  for (int rep = 0; rep < 2; ++rep) {
    for (int tok : {2, 5, 1}) want.insert(want.end(), 12, tok);
  }
  EXPECT_EQ(got, want);
}

// Temperature: 1 samples the prior as trained (a learnt cycle: nearly always
// the next token of the cycle); high temperatures spread the draw over all
// the top-k tokens.
TEST(TokenPrior, TemperatureFlattensTheDraw) {
  double ce = 0;
  const TokenPrior prior = CyclePrior(&ce);
  const std::deque<int> history = {1, 2};
  auto share_of_five = [&](double temperature, std::vector<int>* counts) {
    Rng r(7);
    counts->assign(6, 0);
    for (int i = 0; i < 3000; ++i) ++(*counts)[prior.Sample(history, 6, temperature, &r)];
    return (*counts)[5] / 3000.0;
  };
  std::vector<int> counts;
  EXPECT_GT(share_of_five(1, &counts), 0.9) << "the cycle's next token";
  const double hot = share_of_five(100, &counts);
  EXPECT_LT(hot, 0.4) << "temperature 100 should be close to uniform over 6";
  for (int tok = 0; tok < 6; ++tok) EXPECT_GT(counts[tok], 200) << "token " << tok;
}

// Sample's first layer adds one weight column per context slot instead of
// multiplying the one-hot input: its top-1 draw must be the argmax of the
// network's own logits on Encode's input, for full and short histories.
TEST(TokenPrior, SampleDrawsFromTheNetworksLogitsOnTheOneHotInput) {
  Rng rng(31);
  TokenPrior prior(7, 3, 16, &rng);
  for (Param* p : prior.net().Params()) p->value.setRandom();  // biases too
  Rng pick(5);
  for (int trial = 0; trial < 300; ++trial) {
    std::deque<int> history;
    const int n = static_cast<int>(pick.Below(5));  // 0..4: shorter and longer than the context
    for (int i = 0; i < n; ++i) history.push_back(static_cast<int>(pick.Below(7)));
    Eigen::VectorXf x(7 * 3);
    prior.Encode(history, x);
    Mlp::Cache cache;
    const Eigen::VectorXf logits = prior.net().Forward(x, &cache);
    Eigen::Index best;
    logits.maxCoeff(&best);
    Rng r(trial);
    ASSERT_EQ(prior.Sample(history, 1, 1.0, &r), static_cast<int>(best))
        << "trial " << trial << ", history of " << n;
  }
}

}  // namespace
}  // namespace undriven
