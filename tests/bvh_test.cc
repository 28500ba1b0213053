#include "engine/data/bvh.h"

#include <cmath>

#include "Eigen/Geometry"
#include "gtest/gtest.h"
#include "test_util.h"

namespace undriven {
namespace {

using testing_util::SixChannelBvh;
using testing_util::ThreeChannelBvh;

Eigen::Matrix3d R(int axis, double deg) {
  return Eigen::AngleAxisd(deg * M_PI / 180, Eigen::Vector3d::Unit(axis)).toRotationMatrix();
}

TEST(Bvh, ParsesSixChannelsOnEveryJoint) {
  absl::StatusOr<BvhClip> clip = ParseBvh(SixChannelBvh(12, 30), "six.bvh");
  ASSERT_TRUE(clip.ok()) << clip.status();
  const BvhSkeleton& sk = clip->skeleton;
  ASSERT_EQ(sk.joints.size(), 4u);
  EXPECT_EQ(sk.joints[0].name, "joint_Root");
  EXPECT_EQ(sk.joints[1].name, "Hips");
  EXPECT_EQ(sk.joints[1].parent, 0);
  EXPECT_EQ(sk.joints[2].parent, 1);
  EXPECT_EQ(sk.joints[3].parent, 1);
  EXPECT_TRUE(sk.joints[3].has_end_site);
  EXPECT_EQ(sk.num_channels, 24);
  EXPECT_EQ(sk.joints[2].first_channel, 12);
  EXPECT_EQ(clip->num_frames(), 12);
  EXPECT_NEAR(clip->frame_time, 1.0 / 30, 1e-9);
  EXPECT_DOUBLE_EQ(clip->values(6 + 1, 0), 90.0);  // Hips Yposition, frame 0
  EXPECT_EQ(sk.FindJoint("Leg_L"), 3);
  EXPECT_EQ(sk.FindJoint("nope"), -1);
}

TEST(Bvh, ParsesThreeChannelJointsAndOtherOrdersAndRates) {
  for (double fps : {30.0, 60.0, 120.0}) {
    SCOPED_TRACE(fps);
    absl::StatusOr<BvhClip> clip = ParseBvh(ThreeChannelBvh(9, fps), "three.bvh");
    ASSERT_TRUE(clip.ok()) << clip.status();
    EXPECT_EQ(clip->skeleton.num_channels, 6 + 3 * 3);
    EXPECT_EQ(clip->skeleton.joints[3].name, "Thigh_R");
    EXPECT_EQ(clip->skeleton.joints[3].parent, 0);
    EXPECT_NEAR(1.0 / clip->frame_time, fps, 1e-4);  // frame time is written with 9 decimals
    EXPECT_EQ(clip->skeleton.joints[1].channels[0], BvhChannel::kZrotation);
  }
}

TEST(Bvh, RotationChannelsComposeInListedOrder) {
  BvhJoint zxy;
  zxy.channels = {BvhChannel::kZrotation, BvhChannel::kXrotation, BvhChannel::kYrotation};
  const double row[3] = {30, -45, 60};
  Eigen::Matrix3d want = R(2, 30) * R(0, -45) * R(1, 60);
  EXPECT_TRUE(JointLocalRotation(zxy, row).isApprox(want, 1e-12));
}

TEST(Bvh, SetRotationInvertsGetForEveryOrder) {
  const BvhChannel X = BvhChannel::kXrotation, Y = BvhChannel::kYrotation,
                   Z = BvhChannel::kZrotation;
  const std::vector<std::vector<BvhChannel>> orders = {{X, Y, Z}, {X, Z, Y}, {Y, X, Z},
                                                       {Y, Z, X}, {Z, X, Y}, {Z, Y, X}};
  Eigen::Matrix3d target = R(0, 20) * R(1, -70) * R(2, 135);
  for (const auto& order : orders) {
    BvhJoint j;
    j.channels = order;
    double row[3];
    SetJointLocalRotation(j, target, row);
    EXPECT_TRUE(JointLocalRotation(j, row).isApprox(target, 1e-9));
  }
}

TEST(Bvh, WriteThenParseGivesTheSameClip) {
  absl::StatusOr<BvhClip> a = ParseBvh(ThreeChannelBvh(5, 60), "a.bvh");
  ASSERT_TRUE(a.ok());
  absl::StatusOr<BvhClip> b = ParseBvh(WriteBvh(*a), "b.bvh");
  ASSERT_TRUE(b.ok()) << b.status();
  ASSERT_EQ(b->skeleton.joints.size(), a->skeleton.joints.size());
  for (size_t j = 0; j < a->skeleton.joints.size(); ++j) {
    EXPECT_EQ(b->skeleton.joints[j].name, a->skeleton.joints[j].name);
    EXPECT_EQ(b->skeleton.joints[j].channels, a->skeleton.joints[j].channels);
    EXPECT_TRUE(b->skeleton.joints[j].offset.isApprox(a->skeleton.joints[j].offset, 1e-6));
  }
  EXPECT_NEAR(b->frame_time, a->frame_time, 1e-9);
  EXPECT_LT((b->values - a->values).cwiseAbs().maxCoeff(), 1e-6);
}

// Values the parser accepts must come back from the writer: offsets too large
// for a 64-character %f, frame values at the ends of the double range, and
// frame times that print as 0 at 9 decimals (bvh_fuzzer findings).
TEST(Bvh, WriterRoundTripsExtremeValuesTheParserAccepts) {
  absl::StatusOr<BvhClip> a = ParseBvh(ThreeChannelBvh(2, 60), "a.bvh");
  ASSERT_TRUE(a.ok());
  a->skeleton.joints[0].offset = Eigen::Vector3d(1.49e63, -1e-7, 0);
  a->values(0, 0) = 1.7976931348623157e308;
  a->values(1, 0) = -1.7976931348623157e308;
  a->values(2, 1) = 4.9e-324;
  a->frame_time = 1e-10;
  absl::StatusOr<BvhClip> b = ParseBvh(WriteBvh(*a), "b.bvh");
  ASSERT_TRUE(b.ok()) << b.status();
  EXPECT_DOUBLE_EQ(b->skeleton.joints[0].offset.x(), 1.49e63);
  EXPECT_NEAR(b->skeleton.joints[0].offset.y(), -1e-7, 1e-6);
  EXPECT_NEAR(b->values(0, 0) / 1.7976931348623157e308, 1.0, 1e-8);
  EXPECT_NEAR(b->values(1, 0) / 1.7976931348623157e308, -1.0, 1e-8);
  EXPECT_GT(b->values(2, 1), 0);
  EXPECT_DOUBLE_EQ(b->frame_time, 1e-10);
}

TEST(Bvh, AcceptsJointNamesWithSpacesAndCrLf) {
  std::string text =
      "HIERARCHY\r\nROOT my root\r\n{\r\n OFFSET 0 0 0\r\n CHANNELS 3 Xposition Yposition "
      "Zposition\r\n"
      " End Site\r\n {\r\n OFFSET 0 1 0\r\n }\r\n}\r\nMOTION\r\nFrames: 2\r\nFrame Time: 0.5\r\n1 "
      "2 3\r\n4 5 6\r\n";
  absl::StatusOr<BvhClip> clip = ParseBvh(text, "crlf.bvh");
  ASSERT_TRUE(clip.ok()) << clip.status();
  EXPECT_EQ(clip->skeleton.joints[0].name, "my root");
  EXPECT_EQ(clip->values(2, 1), 6);
}

struct BadCase {
  const char* what;
  std::string text;
  const char* expect;  // substring of the message
};

TEST(Bvh, MalformedFilesGiveInvalidArgumentWithFileAndLine) {
  const std::string good = SixChannelBvh(3, 30);
  auto replace = [&](const std::string& from, const std::string& to) {
    std::string s = good;
    s.replace(s.find(from), from.size(), to);
    return s;
  };
  const std::vector<BadCase> cases = {
      {"empty", "", "expected 'HIERARCHY'"},
      {"no root", "HIERARCHY\nMOTION\n", "no ROOT joint"},
      {"missing brace", replace("JOINT Spine\n    {", "JOINT Spine\n    "), "expected '{'"},
      {"bad channel", replace("CHANNELS 6 Xposition", "CHANNELS 6 Wposition"),
       "unknown channel 'Wposition'"},
      {"bad count", replace("CHANNELS 6", "CHANNELS 9"), "bad CHANNELS count"},
      {"two rotations",
       "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 2 Xrotation Yrotation\n}\nMOTION\nFrames: "
       "0\nFrame Time: 0.1\n",
       "need 0 or 3"},
      {"bad offset", replace("OFFSET 0 10 0", "OFFSET 0 ten 0"), "bad OFFSET value 'ten'"},
      {"bad frame time", replace("Frame Time: 0.033333333", "Frame Time: -1"), "bad frame time"},
      {"bad frame count", replace("Frames: 3", "Frames: x"), "bad frame count"},
      {"truncated", good.substr(0, good.size() - 20), "file ends in frame 3"},
      {"bad number", replace("0 10 0 ", "0 1O 0 "), "bad number '1O'"},
      {"extra data", good + "1 2 3\n", "extra data after the 3 declared frames"},
      {"lying frame count", replace("Frames: 3", "Frames: 99999999"), "too short"},
  };
  for (const BadCase& c : cases) {
    SCOPED_TRACE(c.what);
    absl::StatusOr<BvhClip> clip = ParseBvh(c.text, "bad.bvh");
    ASSERT_FALSE(clip.ok());
    EXPECT_EQ(clip.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_NE(clip.status().message().find("bad.bvh:"), std::string::npos) << clip.status();
    EXPECT_NE(clip.status().message().find(c.expect), std::string::npos) << clip.status();
  }
}

TEST(Bvh, ErrorNamesTheLineOfTheProblem) {
  std::string text =
      "HIERARCHY\nROOT a\n{\n  OFFSET 0 0 0\n  CHANNELS 3 Xposition Yposition Qrotation\n}\n";
  absl::StatusOr<BvhClip> clip = ParseBvh(text, "f.bvh");
  ASSERT_FALSE(clip.ok());
  EXPECT_NE(clip.status().message().find("f.bvh:5:"), std::string::npos) << clip.status();
}

}  // namespace
}  // namespace undriven
