#include "engine/data/livelink.h"

#include "gtest/gtest.h"
#include "test_util.h"

namespace undriven {
namespace {

using testing_util::LiveLinkCsv;

TEST(LiveLink, ParsesBothHeaderSpellings) {
  for (bool alt : {false, true}) {
    SCOPED_TRACE(alt);
    absl::StatusOr<LiveLinkTake> take = ParseLiveLinkCsv(LiveLinkCsv(90, 60, 60, alt), "t.csv");
    ASSERT_TRUE(take.ok()) << take.status();
    EXPECT_EQ(take->names,
              (std::vector<std::string>{"EyeBlinkLeft", "JawOpen", "MouthSmileLeft", "HeadYaw"}));
    EXPECT_EQ(take->num_frames(), 90);
    EXPECT_EQ(take->timecode_rate, 60);
    EXPECT_NEAR(take->capture_fps, 60, 0.5);
    EXPECT_NEAR(take->values(1, 10), 0.25, 1e-9);  // constant channel kept
    EXPECT_NEAR(take->times[60], 1.0, 1e-3);
  }
}

TEST(LiveLink, ThirtyFpsTakeWhoseTimecodeCountsSixty) {
  absl::StatusOr<LiveLinkTake> take = ParseLiveLinkCsv(LiveLinkCsv(100, 30, 60), "t.csv");
  ASSERT_TRUE(take.ok()) << take.status();
  EXPECT_EQ(take->timecode_rate, 60);
  EXPECT_NEAR(take->capture_fps, 30, 0.5);
  EXPECT_NEAR(take->times.back(), 99.0 / 30, 1e-3);
}

TEST(LiveLink, SkipsAndCountsRowsWhereTrackingWasLost) {
  absl::StatusOr<LiveLinkTake> take =
      ParseLiveLinkCsv(LiveLinkCsv(100, 60, 60, false, 10), "t.csv");
  ASSERT_TRUE(take.ok()) << take.status();
  EXPECT_EQ(take->lost_rows, 10);
  EXPECT_EQ(take->num_frames(), 90);
  // Times keep the gap: frames around a lost row are 2/60 s apart.
  EXPECT_NEAR(take->times[9] - take->times[8], 2.0 / 60, 1e-3);
}

TEST(LiveLink, WriteThenParseKeepsValuesAndRate) {
  Eigen::MatrixXd v(2, 45);
  for (int f = 0; f < 45; ++f) {
    v(0, f) = 0.01 * f;
    v(1, f) = 0.5;
  }
  std::string csv = WriteLiveLinkCsv({"JawOpen", "TongueOut"}, v, 30);
  absl::StatusOr<LiveLinkTake> take = ParseLiveLinkCsv(csv, "w.csv");
  ASSERT_TRUE(take.ok()) << take.status();
  EXPECT_EQ(take->num_frames(), 45);
  EXPECT_NEAR(take->capture_fps, 30, 1e-6);
  EXPECT_LT((take->values - v).cwiseAbs().maxCoeff(), 1e-9);
}

TEST(LiveLink, MalformedFilesNameFileLineAndProblem) {
  const std::string good = LiveLinkCsv(5, 60, 60);
  const std::string header = good.substr(0, good.find('\n') + 1);
  struct Case {
    const char* what;
    std::string text;
    const char* expect;
  };
  const std::vector<Case> cases = {
      {"empty", "", "empty file"},
      {"bad header", "Time,Count,A\n", "header must start"},
      {"bad timecode", header + "10:00:xx:01.000,4,0,0,0,0\n", "bad timecode"},
      {"short row", header + "10:00:00:01.000,4,0,0,0\n", "row has 5 columns, header has 6"},
      {"bad value", header + "10:00:00:01.000,4,0,abc,0,0\n", "bad value 'abc' for JawOpen"},
      {"no frames", header + "10:00:00:01.000,0\n", "no frames with tracking"},
      {"backwards", header + "10:00:00:05.000,4,0,0,0,0\n10:00:00:01.000,4,0,0,0,0\n",
       "not increasing"},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.what);
    absl::StatusOr<LiveLinkTake> take = ParseLiveLinkCsv(c.text, "bad.csv");
    ASSERT_FALSE(take.ok());
    EXPECT_EQ(take.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_NE(take.status().message().find("bad.csv"), std::string::npos) << take.status();
    EXPECT_NE(take.status().message().find(c.expect), std::string::npos) << take.status();
  }
  absl::StatusOr<LiveLinkTake> t =
      ParseLiveLinkCsv(header + "10:00:00:01.000,4,0,0,0\n", "bad.csv");
  EXPECT_NE(t.status().message().find("bad.csv:2:"), std::string::npos) << t.status();
}

}  // namespace
}  // namespace undriven
