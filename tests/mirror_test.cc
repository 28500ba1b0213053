#include "engine/data/mirror.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include "Eigen/Geometry"
#include "absl/strings/str_format.h"
#include "engine/data/bvh.h"
#include "engine/data/dataset.h"
#include "engine/tools/load_data.h"
#include "engine/util/file.h"
#include "gtest/gtest.h"
#include "test_util.h"

namespace undriven {
namespace {

constexpr char kSix[] = "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation";

// A rig in the shared body data's convention, joint orients baked into the
// offsets: the hips' X axis points up the spine, the left leg's bones run
// along +X and the right leg's along -X. `asymmetry` moves the right knee.
std::string OrientedRig(double asymmetry = 0) {
  return absl::StrFormat(
      "HIERARCHY\nROOT joint_Root\n{\n OFFSET 0 0 0\n %s\n"
      " JOINT Hips\n {\n  OFFSET 0 90 0\n  %s\n"
      "  JOINT Spine\n  {\n   OFFSET 15 0 0\n   %s\n"
      "   End Site\n   {\n    OFFSET 20 0 0\n   }\n  }\n"
      "  JOINT UpperLeg_L\n  {\n   OFFSET -2 -6 0\n   %s\n"
      "   JOINT LowerLeg_L\n   {\n    OFFSET 40 0 0\n    %s\n"
      "    End Site\n    {\n     OFFSET 12 0 0\n    }\n   }\n  }\n"
      "  JOINT UpperLeg_R\n  {\n   OFFSET -2 6 0\n   %s\n"
      "   JOINT LowerLeg_R\n   {\n    OFFSET %g 0 0\n    %s\n"
      "    End Site\n    {\n     OFFSET -12 0 0\n    }\n   }\n  }\n }\n}\n",
      kSix, kSix, kSix, kSix, kSix, kSix, -40 - asymmetry, kSix);
}

// Frames of OrientedRig: the hips stand up (Z rotation 90 puts their X axis
// up), walk and turn; every other joint swings about all three axes.
std::string OrientedClip(int frames, double asymmetry = 0) {
  std::string m = absl::StrFormat("MOTION\nFrames: %d\nFrame Time: %.9f\n", frames, 1.0 / 30);
  for (int f = 0; f < frames; ++f) {
    const double t = f / 30.0;
    absl::StrAppendFormat(&m, "0 0 0 0 0 0 %.6f %.6f %.6f %.6f %.6f %.6f", 30 * std::sin(0.4 * t),
                          90 + 3 * std::sin(4 * t), 70 * t, 90 + 5 * std::sin(2 * t),
                          8 * std::cos(1.5 * t), 25 * t + 30 * std::sin(0.6 * t));
    const double offsets[5][3] = {
        {15, 0, 0}, {-2, -6, 0}, {40, 0, 0}, {-2, 6, 0}, {-40 - asymmetry, 0, 0}};
    for (int j = 0; j < 5; ++j) {
      absl::StrAppendFormat(&m, " %g %g %g %.6f %.6f %.6f", offsets[j][0], offsets[j][1],
                            offsets[j][2], 20 * std::sin((2 + j) * t + j),
                            15 * std::cos((1 + 0.5 * j) * t), 10 * std::sin(3 * t - j) + 5 * j);
    }
    m += "\n";
  }
  return OrientedRig(asymmetry) + m;
}

BvhClip MustParse(const std::string& text) {
  absl::StatusOr<BvhClip> c = ParseBvh(text, "fixture.bvh");
  EXPECT_TRUE(c.ok()) << c.status();
  return *c;
}

// World position of every joint in frame t.
std::vector<Eigen::Vector3d> WorldPositions(const BvhClip& clip, int t) {
  const BvhSkeleton& sk = clip.skeleton;
  std::vector<Eigen::Matrix3d> r(sk.joints.size());
  std::vector<Eigen::Vector3d> p(sk.joints.size());
  const double* row = clip.values.col(t).data();
  for (size_t j = 0; j < sk.joints.size(); ++j) {
    const BvhJoint& joint = sk.joints[j];
    const Eigen::Vector3d local = JointLocalTranslation(joint, row);
    if (joint.parent < 0) {
      p[j] = local;
      r[j] = JointLocalRotation(joint, row);
    } else {
      p[j] = p[joint.parent] + r[joint.parent] * local;
      r[j] = r[joint.parent] * JointLocalRotation(joint, row);
    }
  }
  return p;
}

struct Body {
  BodyRig rig;
  FeatureSpec spec;
  MotionClip clip;
};

Body MakeBody(const BvhClip& bvh) {
  Body b;
  absl::StatusOr<BodyRig> rig = MakeBodyRig(bvh, "");
  EXPECT_TRUE(rig.ok()) << rig.status();
  b.rig = *rig;
  b.spec = BodySpecFromRig(b.rig, 30);
  absl::StatusOr<MotionClip> c = BodyClipFromBvh(bvh, b.rig, "walk.bvh", 30);
  EXPECT_TRUE(c.ok()) << c.status();
  b.clip = *c;
  return b;
}

TEST(MirroredName, SwapsTheSideMarkers) {
  EXPECT_EQ(MirroredName("Foot_L"), "Foot_R");
  EXPECT_EQ(MirroredName("Foot_R"), "Foot_L");
  EXPECT_EQ(MirroredName("hand.l"), "hand.r");
  EXPECT_EQ(MirroredName("L_Thigh"), "R_Thigh");
  EXPECT_EQ(MirroredName("EyeBlinkLeft"), "EyeBlinkRight");
  EXPECT_EQ(MirroredName("RightEyeYaw"), "LeftEyeYaw");
  EXPECT_EQ(MirroredName("LeftUpLeg"), "RightUpLeg");
  EXPECT_EQ(MirroredName("Hips"), "Hips");
  EXPECT_EQ(MirroredName("JawOpen"), "JawOpen");
}

TEST(FaceMirror, SwapsSidesAndNegatesYawAndRoll) {
  FeatureSpec spec;
  spec.kind = MotionKind::kFace;
  spec.names = {"EyeBlinkLeft", "EyeBlinkRight", "JawOpen",       "MouthLeft",  "MouthRight",
                "HeadYaw",      "HeadPitch",     "HeadRoll",      "LeftEyeYaw", "LeftEyePitch",
                "RightEyeYaw",  "RightEyePitch", "MouthRollLower"};
  absl::StatusOr<MotionMirror> m = MotionMirror::ForClips(spec, {});
  ASSERT_TRUE(m.ok()) << m.status();
  Eigen::MatrixXf x(13, 1);
  x << 0.9f, 0.1f, 0.5f, 0.3f, 0.0f, 0.2f, -0.1f, 0.05f, 0.4f, 0.15f, 0.35f, 0.12f, 0.6f;
  Eigen::MatrixXf y = m->Apply(x);
  Eigen::MatrixXf want(13, 1);
  want << 0.1f, 0.9f, 0.5f, 0.0f, 0.3f, -0.2f, -0.1f, -0.05f, -0.35f, 0.12f, -0.4f, 0.15f, 0.6f;
  EXPECT_TRUE(y.isApprox(want)) << y.transpose();
  EXPECT_TRUE(m->Apply(y).isApprox(x));
}

TEST(FaceMirror, RefusesAChannelWithoutItsPartnerNamingIt) {
  FeatureSpec spec;
  spec.kind = MotionKind::kFace;
  spec.names = {"EyeBlinkLeft", "JawOpen"};
  absl::StatusOr<MotionMirror> m = MotionMirror::ForClips(spec, {});
  ASSERT_FALSE(m.ok());
  EXPECT_NE(m.status().message().find("EyeBlinkLeft has no partner EyeBlinkRight"),
            std::string::npos)
      << m.status();
}

// The defining property: every joint of the image stands where its partner
// stood, reflected through X = 0 — on a rig whose left and right frames are
// not mirrors of each other.
TEST(BodyMirror, PutsEveryJointWhereItsPartnerStoodReflected) {
  const BvhClip bvh = MustParse(OrientedClip(60));
  Body b = MakeBody(bvh);
  absl::StatusOr<MotionMirror> m = MotionMirror::ForClips(b.spec, {b.clip});
  ASSERT_TRUE(m.ok()) << m.status();
  const BvhSkeleton& sk = bvh.skeleton;
  EXPECT_EQ(sk.joints[m->partner(sk.FindJoint("UpperLeg_L"))].name, "UpperLeg_R");
  EXPECT_EQ(m->partner(sk.FindJoint("Spine")), sk.FindJoint("Spine"));
  const BvhClip image = m->ApplyToBvh(bvh);
  const Eigen::Vector3d flip(-1, 1, 1);
  double worst = 0;
  for (int t = 0; t < bvh.num_frames(); t += 7) {
    const std::vector<Eigen::Vector3d> p = WorldPositions(bvh, t), q = WorldPositions(image, t);
    for (size_t j = 0; j < p.size(); ++j) {
      worst = std::max(worst, (q[m->partner(j)] - flip.cwiseProduct(p[j])).norm());
    }
  }
  EXPECT_LT(worst, 1e-6);
  // And the motion really changed sides: the left foot's path is not the right's.
  const std::vector<Eigen::Vector3d> p = WorldPositions(bvh, 30), q = WorldPositions(image, 30);
  EXPECT_GT((q[sk.FindJoint("LowerLeg_L")] - p[sk.FindJoint("LowerLeg_L")]).norm(), 1.0);
}

TEST(BodyMirror, FeaturesMirrorBackAndKeepHeightAndSpeed) {
  Body b = MakeBody(MustParse(OrientedClip(90)));
  absl::StatusOr<MotionMirror> m = MotionMirror::ForClips(b.spec, {b.clip});
  ASSERT_TRUE(m.ok()) << m.status();
  const Eigen::MatrixXf& x = b.clip.frames;
  const Eigen::MatrixXf y = m->Apply(x);
  ASSERT_EQ(y.rows(), x.rows());
  ASSERT_EQ(y.cols(), x.cols());
  EXPECT_GT((y - x).cwiseAbs().maxCoeff(), 0.1f);  // not the same motion
  EXPECT_LT((m->Apply(y) - x).cwiseAbs().maxCoeff(), 1e-3f);
  for (int t = 0; t < x.cols(); ++t) {
    EXPECT_NEAR(y(0, t), x(0, t), 1e-3) << "root height, frame " << t;
    EXPECT_NEAR(std::hypot(y(1, t), y(2, t)), std::hypot(x(1, t), x(2, t)), 1e-2)
        << "planar speed, frame " << t;
  }
}

TEST(BodyMirror, RefusesAnAsymmetricRigNamingTheJoint) {
  Body b = MakeBody(MustParse(OrientedClip(20, /*asymmetry=*/15)));
  absl::StatusOr<MotionMirror> m = MotionMirror::ForClips(b.spec, {b.clip});
  ASSERT_FALSE(m.ok());
  EXPECT_NE(m.status().message().find("UpperLeg_L"), std::string::npos) << m.status();
  EXPECT_NE(m.status().message().find("not left/right symmetric"), std::string::npos) << m.status();
}

TEST(BodyMirror, RefusesAJointWithoutItsPartner) {
  // The fixture rig has a left leg only.
  const BvhClip bvh = MustParse(testing_util::SixChannelBvh(20, 30));
  Body b = MakeBody(bvh);
  absl::StatusOr<MotionMirror> m = MotionMirror::ForClips(b.spec, {b.clip});
  ASSERT_FALSE(m.ok());
  EXPECT_NE(m.status().message().find("Leg_L has no partner Leg_R"), std::string::npos)
      << m.status();
}

TEST(LoadAndSplit, MirrorAddsAnImageOfEveryTrainingClipAndNoneOfTheTest) {
  testing_util::TempDir dir;
  for (int i = 0; i < 5; ++i) {
    testing_util::WriteText(absl::StrFormat("%s/body/take%d.bvh", dir.path(), i),
                            OrientedClip(40 + 10 * i));
  }
  DataSplitOptions o;
  o.kind = MotionKind::kBody;
  o.data_root = dir.path();
  absl::StatusOr<LoadedSplit> plain = LoadAndSplit(o);
  ASSERT_TRUE(plain.ok()) << plain.status();
  o.mirror = true;
  absl::StatusOr<LoadedSplit> mirrored = LoadAndSplit(o);
  ASSERT_TRUE(mirrored.ok()) << mirrored.status();
  const size_t n = plain->split.train.size();
  ASSERT_EQ(mirrored->split.train.size(), 2 * n);
  ASSERT_EQ(mirrored->split.test.size(), plain->split.test.size());
  for (size_t i = 0; i < plain->split.test.size(); ++i) {
    EXPECT_EQ(mirrored->split.test[i].source, plain->split.test[i].source);
    EXPECT_TRUE(mirrored->split.test[i].frames.isApprox(plain->split.test[i].frames));
  }
  for (size_t i = 0; i < n; ++i) {
    const MotionClip& image = mirrored->split.train[n + i];
    EXPECT_EQ(image.source, plain->split.train[i].source + kMirroredMarker);
    EXPECT_EQ(TakeOfSource(image.source), TakeOfSource(plain->split.train[i].source));
    EXPECT_EQ(image.num_frames(), plain->split.train[i].num_frames());
  }
  // A take and its image stay on one side of a split of the training clips.
  const Split inner = SplitByFile(mirrored->split.train, 0.3, 7);
  for (const MotionClip& c : inner.test) {
    for (const MotionClip& d : inner.train)
      EXPECT_NE(TakeOfSource(c.source), TakeOfSource(d.source));
  }
}

// The shared body data's rig (skips without it): the mirror fits, and the
// image of a real take puts every joint where its partner stood.
TEST(BodyMirror, FitsTheSharedBodyRig) {
  const char* env = std::getenv("UNDRIVEN_DATA");
  const std::string root = std::string(env && *env ? env : UNDRIVEN_SHARED_DATA) + "/body";
  if (!std::filesystem::exists(root)) GTEST_SKIP() << "no body data at " << root;
  std::vector<std::string> files;
  for (const auto& e : std::filesystem::recursive_directory_iterator(root)) {
    if (e.path().extension() == ".bvh") files.push_back(e.path().string());
  }
  std::sort(files.begin(), files.end());
  ASSERT_FALSE(files.empty());
  absl::StatusOr<std::string> text = ReadFile(files[0]);
  ASSERT_TRUE(text.ok());
  const BvhClip bvh = MustParse(*text);
  Body b = MakeBody(bvh);
  absl::StatusOr<MotionMirror> m = MotionMirror::ForClips(b.spec, {b.clip});
  ASSERT_TRUE(m.ok()) << m.status();
  const BvhClip image = m->ApplyToBvh(bvh);
  const Eigen::Vector3d flip(-1, 1, 1);
  double worst = 0, scale = 0;
  for (int t = 0; t < bvh.num_frames(); t += 17) {
    const std::vector<Eigen::Vector3d> p = WorldPositions(bvh, t), q = WorldPositions(image, t);
    for (size_t j = 0; j < p.size(); ++j) {
      worst = std::max(worst, (q[m->partner(j)] - flip.cwiseProduct(p[j])).norm());
      scale = std::max(scale, (p[j] - p[0]).norm());
    }
  }
  // The rig's own left/right offsets differ by up to 0.04 cm.
  EXPECT_LT(worst, 0.01 * scale) << files[0];
}

}  // namespace
}  // namespace undriven
