// Head motion for faces from body mocap (engine/data/head_pose.h).
#include "engine/data/head_pose.h"

#include <algorithm>
#include <cmath>

#include "Eigen/Geometry"
#include "engine/data/body_features.h"
#include "engine/data/bvh.h"
#include "engine/data/mirror.h"
#include "gtest/gtest.h"

namespace undriven {
namespace {

// A body spec with only the two rotations head motion reads.
FeatureSpec HeadSpec() {
  FeatureSpec s;
  s.kind = MotionKind::kBody;
  for (const char* j : {"Neck", "Head"})
    for (int i = 0; i < 6; ++i) s.names.push_back(std::string(j) + "_r6_" + std::to_string(i));
  return s;
}

void Put(const Eigen::Matrix3d& r, float* out) {
  double r6[6];
  RotationTo6d(r, r6);
  for (int i = 0; i < 6; ++i) out[i] = static_cast<float>(r6[i]);
}

Eigen::Matrix3d Yxz(double yaw, double pitch, double roll) {
  return (Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitY()) *
          Eigen::AngleAxisd(pitch, Eigen::Vector3d::UnitX()) *
          Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitZ()))
      .toRotationMatrix();
}

TEST(HeadPose, AnglesAreTheNeckTimesHeadEulerAngles) {
  MotionClip c;
  c.frames.setZero(12, 2);
  // Frame 0: the neck turns 0.2 and pitches 0.1, the head rolls 0.05 on top.
  Put(Yxz(0.2, 0.1, 0), c.frames.col(0).data());
  Put(Yxz(0, 0, 0.05), c.frames.col(0).data() + 6);
  // Frame 1: all in the head.
  Put(Eigen::Matrix3d::Identity(), c.frames.col(1).data());
  Put(Yxz(-0.3, 0.25, -0.1), c.frames.col(1).data() + 6);
  absl::StatusOr<Eigen::MatrixXf> a = HeadAnglesFromBody(HeadSpec(), c);
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_NEAR((*a)(0, 0), 0.2, 1e-5);
  EXPECT_NEAR((*a)(1, 0), 0.1, 1e-5);
  EXPECT_NEAR((*a)(2, 0), 0.05, 1e-5);
  EXPECT_NEAR((*a)(0, 1), -0.3, 1e-5);
  EXPECT_NEAR((*a)(1, 1), 0.25, 1e-5);
  EXPECT_NEAR((*a)(2, 1), -0.1, 1e-5);
  FeatureSpec no_head = HeadSpec();
  no_head.names[6] = "Spine_r6_0";
  EXPECT_EQ(HeadAnglesFromBody(no_head, c).status().code(), absl::StatusCode::kNotFound);
}

// A rig in the Bandai convention: joint orients baked into the offsets, so
// the chest's own X runs up the spine, its Z to the left shoulder and its Y
// forward.
FeatureSpec OrientedBodySpec() {
  const std::string six =
      "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n";
  const std::string text =
      "HIERARCHY\nROOT Hips\n{\nOFFSET 0 90 0\n" + six + "JOINT Chest\n{\nOFFSET 15 0 0\n" + six +
      "JOINT Neck\n{\nOFFSET 16 0 0\n" + six + "JOINT Head\n{\nOFFSET 6 0 0\n" + six +
      "End Site\n{\nOFFSET 10 0 0\n}\n}\n}\n" + "JOINT Shoulder_L\n{\nOFFSET 13 -0.2 5\n" + six +
      "End Site\n{\nOFFSET 5 0 0\n}\n}\n" + "JOINT Shoulder_R\n{\nOFFSET 13 -0.2 -5\n" + six +
      "End Site\n{\nOFFSET -5 0 0\n}\n}\n}\n}\nMOTION\nFrames: 1\nFrame Time: 0.0333333\n";
  std::string motion;
  for (int i = 0; i < 36; ++i) motion += "0 ";
  absl::StatusOr<BvhClip> clip = ParseBvh(text + motion + "\n", "rig.bvh");
  EXPECT_TRUE(clip.ok()) << clip.status();
  absl::StatusOr<BodyRig> rig = MakeBodyRig(*clip, "Hips");
  EXPECT_TRUE(rig.ok()) << rig.status();
  return BodySpecFromRig(*rig, 30);
}

// A frame of OrientedBodySpec with every joint at rest but the neck.
MotionClip NeckTurn(const FeatureSpec& spec, const Eigen::Matrix3d& neck) {
  MotionClip c;
  c.frames.setZero(spec.dim(), 1);
  for (int k = 4; k < spec.dim(); k += 6) Put(Eigen::Matrix3d::Identity(), c.frames.data() + k);
  const int at = static_cast<int>(std::find(spec.names.begin(), spec.names.end(), "Neck_r6_0") -
                                  spec.names.begin());
  Put(neck, c.frames.data() + at);
  return c;
}

// Angles are anatomical whatever the rig's own axes: a turn about the spine
// is yaw, about the shoulders' line pitch, about the chest's forward axis roll.
TEST(HeadPose, AnglesFollowTheChestsAnatomicalAxesNotTheRigsRawAxes) {
  const FeatureSpec spec = OrientedBodySpec();
  struct Case {
    Eigen::Vector3d axis;  // in the chest's own frame
    int channel;           // yaw, pitch, roll
    double sign;
  };
  // Up = +X, left = +Z, forward = left x up = +Y. Pitch about +left tilts
  // the face (forward) down; roll about +forward.
  for (const Case& c : {Case{Eigen::Vector3d::UnitX(), 0, 1}, Case{Eigen::Vector3d::UnitZ(), 1, 1},
                        Case{Eigen::Vector3d::UnitY(), 2, 1}}) {
    SCOPED_TRACE(c.channel);
    absl::StatusOr<Eigen::MatrixXf> a =
        HeadAnglesFromBody(spec, NeckTurn(spec, Eigen::AngleAxisd(0.3, c.axis).toRotationMatrix()));
    ASSERT_TRUE(a.ok()) << a.status();
    for (int i = 0; i < 3; ++i) EXPECT_NEAR((*a)(i, 0), i == c.channel ? 0.3 * c.sign : 0.0, 1e-5);
  }
}

// The body's mirror image (mirror.h) turns the head the other way and rolls
// it the other way; the nod stays.
TEST(HeadPose, AMirroredBodyTurnsAndRollsItsHeadTheOtherWay) {
  const FeatureSpec spec = OrientedBodySpec();
  const Eigen::Matrix3d neck = (Eigen::AngleAxisd(0.3, Eigen::Vector3d::UnitX()) *
                                Eigen::AngleAxisd(0.2, Eigen::Vector3d::UnitZ()) *
                                Eigen::AngleAxisd(0.1, Eigen::Vector3d::UnitY()))
                                   .toRotationMatrix();
  const MotionClip body = NeckTurn(spec, neck);
  absl::StatusOr<MotionMirror> m = MotionMirror::ForClips(spec, {body});
  ASSERT_TRUE(m.ok()) << m.status();
  const MotionClip image{"image", m->Apply(body.frames), "", ""};
  absl::StatusOr<Eigen::MatrixXf> a = HeadAnglesFromBody(spec, body);
  absl::StatusOr<Eigen::MatrixXf> b = HeadAnglesFromBody(spec, image);
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_NEAR((*b)(0, 0), -(*a)(0, 0), 1e-4);
  EXPECT_NEAR((*b)(1, 0), (*a)(1, 0), 1e-4);
  EXPECT_NEAR((*b)(2, 0), -(*a)(2, 0), 1e-4);
  EXPECT_GT(std::abs((*a)(0, 0)), 0.2);
}

TEST(HeadPose, PairingReplacesOnlyTheHeadAndDrawsFacesByLength) {
  FeatureSpec face;
  face.kind = MotionKind::kFace;
  face.names = {"JawOpen", "HeadYaw", "HeadPitch", "HeadRoll"};
  MotionClip shortc, longc;
  shortc.source = "short";
  shortc.frames = Eigen::MatrixXf::Constant(4, 50, 0.1f);
  longc.source = "long";
  longc.frames = Eigen::MatrixXf::Constant(4, 950, 0.7f);
  std::vector<MotionClip> heads;
  for (int i = 0; i < 400; ++i) {
    MotionClip h;
    h.source = "body" + std::to_string(i);
    h.frames = Eigen::MatrixXf::Constant(3, 40, 0.5f);
    heads.push_back(h);
  }
  absl::StatusOr<std::vector<MotionClip>> p =
      PairHeadWithFace(face, {shortc, longc}, heads, Eigen::Vector3f(0.1f, 0.2f, 0.3f), 1);
  ASSERT_TRUE(p.ok()) << p.status();
  ASSERT_EQ(p->size(), 400u);
  int from_long = 0;
  for (const MotionClip& c : *p) {
    ASSERT_EQ(c.num_frames(), 40);
    EXPECT_FLOAT_EQ(c.frames(1, 0), 0.4f);
    EXPECT_FLOAT_EQ(c.frames(2, 0), 0.3f);
    EXPECT_FLOAT_EQ(c.frames(3, 0), 0.2f);
    from_long += c.frames(0, 0) == 0.7f;
  }
  // 95 % of the frames are in the long take; uniform over clips would give 50 %.
  EXPECT_GT(from_long, 340);
  face.names[2] = "Other";
  EXPECT_EQ(PairHeadWithFace(face, {longc}, heads, Eigen::Vector3f::Zero(), 1).status().code(),
            absl::StatusCode::kNotFound);
}

TEST(HeadPose, KeepHeadChannelsKeepsYawPitchRollInOrder) {
  FeatureSpec face;
  face.kind = MotionKind::kFace;
  face.fps = 30;
  face.names = {"HeadRoll", "JawOpen", "HeadYaw", "EyeBlinkLeft", "HeadPitch"};
  MotionClip c;
  c.source = "take";
  c.frames.resize(5, 7);
  for (int r = 0; r < 5; ++r)
    for (int t = 0; t < 7; ++t) c.frames(r, t) = static_cast<float>(10 * r + t);
  std::vector<MotionClip> clips = {c, c};
  absl::StatusOr<FeatureSpec> head = KeepHeadChannels(face, &clips);
  ASSERT_TRUE(head.ok()) << head.status();
  EXPECT_EQ(head->names, (std::vector<std::string>{"HeadYaw", "HeadPitch", "HeadRoll"}));
  EXPECT_EQ(head->kind, MotionKind::kFace);
  EXPECT_EQ(head->fps, 30);
  ASSERT_EQ(clips.size(), 2u);
  for (const MotionClip& k : clips) {
    ASSERT_EQ(k.frames.rows(), 3);
    ASSERT_EQ(k.num_frames(), 7);
    for (int t = 0; t < 7; ++t) {
      EXPECT_EQ(k.frames(0, t), 20 + t);  // yaw was row 2
      EXPECT_EQ(k.frames(1, t), 40 + t);  // pitch was row 4
      EXPECT_EQ(k.frames(2, t), 0 + t);   // roll was row 0
    }
  }
  // A clip that does not match the spec is refused, naming the clip, and no
  // clip is changed.
  std::vector<MotionClip> bad = {c, c};
  bad[1].source = "short take";
  bad[1].frames.conservativeResize(4, 7);
  absl::Status s = KeepHeadChannels(face, &bad).status();
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(s.message().find("short take"), std::string::npos) << s;
  EXPECT_EQ(bad[0].frames.rows(), 5);
  // A spec without a head channel is NotFound, naming the channel.
  face.names[4] = "Other";
  s = KeepHeadChannels(face, &clips).status();
  EXPECT_EQ(s.code(), absl::StatusCode::kNotFound);
  EXPECT_NE(s.message().find("HeadPitch"), std::string::npos) << s;
}

}  // namespace
}  // namespace undriven
