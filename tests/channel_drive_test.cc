// Driven channels (engine/model/channel_drive.h): which values a frame gets,
// how a drive starts and ends, which token it picks.
#include "engine/model/channel_drive.h"

#include <cmath>

#include "gtest/gtest.h"
#include "test_model.h"

namespace undriven {
namespace {

ChannelPush Samples(std::vector<int> channels, std::vector<double> times,
                    std::vector<float> values) {
  ChannelPush p;
  p.channels = std::move(channels);
  p.times = std::move(times);
  p.values = std::move(values);
  return p;
}

DrivenTargets At(DrivenSamples& d, double t) {
  DrivenTargets out;
  d.At(t, &out);
  return out;
}

TEST(DrivenSamples, InterpolatesHoldsAndReleases) {
  DrivenSamples d;
  ChannelPush p = Samples({1, 3}, {1.0, 2.0}, {0.0f, 10.0f, 1.0f, 20.0f});
  p.hold_seconds = 1.5;
  ASSERT_TRUE(d.Push(p, 0).ok());
  EXPECT_TRUE(At(d, 0.5).empty());  // before the first sample: generated
  DrivenTargets t = At(d, 1.25);
  ASSERT_EQ(t.channels, (std::vector<int>{1, 3}));
  EXPECT_FLOAT_EQ(t.values[0], 0.25f);
  EXPECT_FLOAT_EQ(t.values[1], 12.5f);
  t = At(d, 3.0);  // past the last sample, within the hold: held
  ASSERT_FALSE(t.empty());
  EXPECT_FLOAT_EQ(t.values[0], 1.0f);
  EXPECT_FLOAT_EQ(t.values[1], 20.0f);
  EXPECT_TRUE(At(d, 3.6).empty());  // past the hold: released
  EXPECT_EQ(d.pending(), 0);
}

TEST(DrivenSamples, SamplesFurtherApartThanTheHoldAreNotInterpolated) {
  DrivenSamples d;
  ChannelPush p = Samples({0}, {0.0, 2.0}, {0.0f, 1.0f});
  p.hold_seconds = 0.5;
  ASSERT_TRUE(d.Push(p, 0).ok());
  EXPECT_FLOAT_EQ(At(d, 0.25).values[0], 0.0f);  // held, not 0.125
  EXPECT_TRUE(At(d, 1.0).empty());               // a gap: generated
  EXPECT_FLOAT_EQ(At(d, 2.0).values[0], 1.0f);   // the next sample drives again
}

TEST(DrivenSamples, ALateSampleIsHeldAndANowSampleGoesToTheNextFrame) {
  DrivenSamples d;
  ASSERT_TRUE(d.Push(Samples({2}, {}, {0.7f}), 5.0).ok());  // no time code: "now"
  EXPECT_TRUE(At(d, 4.9).empty());
  EXPECT_FLOAT_EQ(At(d, 5.0).values[0], 0.7f);
  // A sample for a frame already made applies from the next one.
  ASSERT_TRUE(d.Push(Samples({}, {5.01}, {0.9f}), 5.1).ok());
  EXPECT_FLOAT_EQ(At(d, 5.1).values[0], 0.9f);
}

TEST(DrivenSamples, BadPushesAreRefusedAndChangeNothing) {
  DrivenSamples d;
  ChannelPush first = Samples({0}, {1.0, 2.0}, {0.1f, 0.2f});
  first.hold_seconds = 1.5;  // samples 1 s apart are interpolated
  ASSERT_TRUE(d.Push(first, 0).ok());
  absl::Status back = d.Push(Samples({0}, {1.5}, {0.3f}), 0);
  EXPECT_EQ(back.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(back.message().find("backwards"), std::string::npos) << back;
  EXPECT_EQ(d.Push(Samples({}, {3.0}, {0.1f, 0.2f}), 0).code(),
            absl::StatusCode::kInvalidArgument);  // two values for one channel
  EXPECT_EQ(d.Push(Samples({}, {1e6}, {0.1f}), 0).code(), absl::StatusCode::kInvalidArgument);
  std::vector<double> many(DrivenSamples::kMaxPending, 0);
  for (size_t i = 0; i < many.size(); ++i) many[i] = 3.0 + static_cast<double>(i) / 30;
  EXPECT_EQ(d.Push(Samples({}, many, std::vector<float>(many.size(), 0.5f)), 0).code(),
            absl::StatusCode::kResourceExhausted);
  EXPECT_EQ(d.pending(), 2);
  EXPECT_FLOAT_EQ(At(d, 1.5).values[0], 0.15f);
  // Another set of channels replaces the old one.
  ASSERT_TRUE(d.Push(Samples({1, 2}, {0.5}, {0.4f, 0.6f}), 0).ok());
  EXPECT_EQ(d.channels(), (std::vector<int>{1, 2}));
  EXPECT_EQ(d.pending(), 1);
  ChannelPush release;
  release.release = true;
  ASSERT_TRUE(d.Push(release, 0).ok());
  EXPECT_TRUE(At(d, 2.0).empty());
}

class FollowerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    absl::StatusOr<std::shared_ptr<const MotionModel>> m =
        LoadMotionModel(testing_util::MakeTestModel(3, false, 8, 4), MotionModelOptions{});
    ASSERT_TRUE(m.ok()) << m.status();
    model_ = *m;
    follow_ = ChannelFollower(*model_);
  }
  DrivenTargets Target(int channel, float value) {
    DrivenTargets t;
    t.channels = {channel};
    t.values = Eigen::VectorXf::Constant(1, value);
    return t;
  }
  std::shared_ptr<const MotionModel> model_;
  ChannelFollower follow_;
};

TEST_F(FollowerTest, ADriveStartsWithoutAJumpThenIsExact) {
  // The test model: std 0.1, step bound 0.2 (normalised): a catch-up step of
  // 0.2 x 0.1 x 0.375 = 0.0075 a frame.
  Eigen::VectorXf prev = Eigen::VectorXf::Constant(4, 0.3f);
  Eigen::VectorXf window = Eigen::VectorXf::Zero(4);
  const float step = 0.0075f;
  float out = 0;
  int frames = 0;
  for (; frames < 100; ++frames) {
    follow_.SetTargets(Target(1, 0.4f));
    Eigen::VectorXf raw = prev;
    follow_.Apply(raw.data(), prev, window);
    EXPECT_LE(std::abs(raw[1] - prev[1]), step + 1e-6f) << "frame " << frames;
    EXPECT_FLOAT_EQ(window[1], (raw[1] - 0.3f) / 0.1f);  // the policy continues from it
    EXPECT_FLOAT_EQ(raw[0], 0.3f);                       // channels not driven untouched
    out = raw[1];
    prev = raw;
    if (out == 0.4f) break;
  }
  EXPECT_EQ(out, 0.4f);
  EXPECT_GE(frames, 12);  // 0.1 / 0.0075 = 13.3 frames
  EXPECT_LE(frames, 14);
  // Caught up: every value exact from here on, however far it moves.
  for (float v : {0.45f, 0.1f, 0.5f}) {
    follow_.SetTargets(Target(1, v));
    Eigen::VectorXf raw = prev;
    follow_.Apply(raw.data(), prev, window);
    EXPECT_EQ(raw[1], v);
    prev = raw;
  }
  // Released: back to what the policy makes by at most the step, then its own.
  follow_.SetTargets(DrivenTargets{});
  EXPECT_TRUE(follow_.active());
  int back = 0;
  for (; back < 100 && follow_.active(); ++back) {
    Eigen::VectorXf raw = prev;
    raw[1] = 0.3f;  // the policy's own value
    follow_.Apply(raw.data(), prev, window);
    EXPECT_LE(std::abs(raw[1] - prev[1]), step + 1e-6f);
    EXPECT_FLOAT_EQ(window[1], (raw[1] - 0.3f) / 0.1f);
    prev = raw;
  }
  EXPECT_EQ(prev[1], 0.3f);
  EXPECT_GE(back, 26);  // 0.2 / 0.0075
  // Started again: it catches up again.
  follow_.SetTargets(Target(1, 0.0f));
  Eigen::VectorXf raw = prev;
  follow_.Apply(raw.data(), prev, window);
  EXPECT_NEAR(raw[1], 0.3f - step, 1e-6f);
}

TEST_F(FollowerTest, ValuesAreClampedToTheModelsRange) {
  // No fitted output stats: the policy's range, -3..3 normalised = 0..0.6 raw.
  follow_.SetTargets(Target(2, 5.0f));
  Eigen::VectorXf prev = Eigen::VectorXf::Constant(4, 0.6f);
  Eigen::VectorXf raw = prev, window = Eigen::VectorXf::Zero(4);
  follow_.Apply(raw.data(), prev, window);
  EXPECT_NEAR(raw[2], 0.6f, 1e-5f);
}

TEST_F(FollowerTest, TheTokenFitsTheDrivenChannels) {
  const Eigen::MatrixXf& codes = model_->vqvae().code_frames();
  const int K = static_cast<int>(codes.cols());
  // Drive channel 1 to token 5's decoded value: token 5 (or one as close)
  // is chosen over a proposed token that is far from it.
  const int want = 5;
  const float v = codes(1, want) * 0.1f + 0.3f;
  int far = 0;
  for (int k = 0; k < K; ++k)
    if (std::abs(codes(1, k) - codes(1, want)) > std::abs(codes(1, far) - codes(1, want))) far = k;
  follow_.SetTargets(Target(1, v));
  const int got = follow_.ChooseToken(far);
  EXPECT_NEAR(codes(1, got), codes(1, want), 1e-4f);
  // A proposed token that fits as well is kept (the source's variety survives).
  DrivenTargets none;
  follow_.SetTargets(none);
  follow_.SetTargets(Target(1, v));
  EXPECT_EQ(follow_.ChooseToken(want), want);
  // Nothing driven: the source's token.
  follow_.SetTargets(none);
  EXPECT_EQ(follow_.ChooseToken(far), far);
}

}  // namespace
}  // namespace undriven
