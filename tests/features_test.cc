#include <cmath>

#include "Eigen/Geometry"
#include "engine/data/body_features.h"
#include "engine/data/bvh.h"
#include "engine/data/face_features.h"
#include "engine/data/livelink.h"
#include "gtest/gtest.h"
#include "test_util.h"

namespace undriven {
namespace {

BvhClip MustParse(const std::string& text) {
  absl::StatusOr<BvhClip> c = ParseBvh(text, "fixture.bvh");
  EXPECT_TRUE(c.ok()) << c.status();
  return *c;
}

TEST(Rotation6d, RoundTripsRotations) {
  Eigen::Matrix3d r =
      (Eigen::AngleAxisd(1.1, Eigen::Vector3d(1, 2, 3).normalized())).toRotationMatrix();
  double six[6];
  RotationTo6d(r, six);
  EXPECT_TRUE(RotationFrom6d(six).isApprox(r, 1e-12));
  // A perturbed 6-D vector still decodes to a proper rotation.
  six[0] += 0.1;
  six[4] -= 0.2;
  Eigen::Matrix3d q = RotationFrom6d(six);
  EXPECT_TRUE((q.transpose() * q).isIdentity(1e-12));
  EXPECT_NEAR(q.determinant(), 1.0, 1e-12);
}

TEST(BodyFeatures, PicksTheMovingJointAsMotionRoot) {
  BvhClip clip = MustParse(testing_util::SixChannelBvh(30, 30));
  EXPECT_EQ(clip.skeleton.joints[ChooseMotionRoot(clip)].name, "Hips");
  BvhClip three = MustParse(testing_util::ThreeChannelBvh(30, 30));
  EXPECT_EQ(ChooseMotionRoot(three), 0);
}

TEST(BodyFeatures, LayoutAndNames) {
  BvhClip clip = MustParse(testing_util::SixChannelBvh(30, 30));
  absl::StatusOr<BodyRig> rig = MakeBodyRig(clip, "");
  ASSERT_TRUE(rig.ok());
  EXPECT_EQ(rig->dim(), 4 + 6 * 4);
  std::vector<std::string> names = rig->FeatureNames();
  EXPECT_EQ(names[0], "root_height");
  EXPECT_EQ(names[3], "root_yaw_rate");
  EXPECT_EQ(names[4], "joint_Root_r6_0");
  absl::StatusOr<Eigen::MatrixXd> f = BodyFeatures(clip, *rig, "x");
  ASSERT_TRUE(f.ok());
  EXPECT_NEAR((*f)(0, 0), 90.0, 1e-9);  // Hips height at frame 0
  // Forward speed of the fixture is 80 cm/s along Z plus a sway in X: planar speed ~80.
  EXPECT_NEAR(std::hypot((*f)(1, 10), (*f)(2, 10)), 80.0, 30.0);
}

// Features -> BVH -> features is the identity, for both rig conventions.
TEST(BodyFeatures, ExportReimportsToTheSameFeatures) {
  for (bool six : {true, false}) {
    SCOPED_TRACE(six);
    BvhClip clip = MustParse(six ? testing_util::SixChannelBvh(90, 30)
                                 : testing_util::ThreeChannelBvh(90, 30));
    absl::StatusOr<BodyRig> rig = MakeBodyRig(clip, "");
    ASSERT_TRUE(rig.ok());
    absl::StatusOr<Eigen::MatrixXd> f = BodyFeatures(clip, *rig, "x");
    ASSERT_TRUE(f.ok());
    BvhClip exported = BodyFramesToBvh(*rig, *f, 30);
    // Through text, as a user would open it.
    BvhClip reread = MustParse(WriteBvh(exported));
    absl::StatusOr<Eigen::MatrixXd> g = BodyFeatures(reread, *rig, "y");
    ASSERT_TRUE(g.ok());
    ASSERT_EQ(g->cols(), f->cols());
    EXPECT_LT((*g - *f).cwiseAbs().maxCoeff(), 2e-4) << "max feature error after round trip";
  }
}

// Moving or turning the whole clip leaves the features unchanged.
TEST(BodyFeatures, InvariantToWhereTheCharacterStandsAndFaces) {
  BvhClip clip = MustParse(testing_util::ThreeChannelBvh(40, 30));
  absl::StatusOr<BodyRig> rig = MakeBodyRig(clip, "");
  ASSERT_TRUE(rig.ok());
  BvhClip moved = clip;
  const BvhJoint& root = clip.skeleton.joints[0];
  const Eigen::Matrix3d yaw = Eigen::AngleAxisd(0.9, Eigen::Vector3d::UnitY()).toRotationMatrix();
  for (int t = 0; t < clip.num_frames(); ++t) {
    double* row = moved.values.col(t).data();
    Eigen::Vector3d p(row[0], row[1], row[2]);
    p = yaw * p + Eigen::Vector3d(300, 0, -120);
    row[0] = p.x();
    row[1] = p.y();
    row[2] = p.z();
    SetJointLocalRotation(root, yaw * JointLocalRotation(root, clip.values.col(t).data()), row);
  }
  absl::StatusOr<Eigen::MatrixXd> a = BodyFeatures(clip, *rig, "a");
  absl::StatusOr<Eigen::MatrixXd> b = BodyFeatures(moved, *rig, "b");
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_LT((*a - *b).cwiseAbs().maxCoeff(), 1e-6);
}

TEST(BodyFeatures, RejectsAClipOfAnotherRig) {
  BvhClip six = MustParse(testing_util::SixChannelBvh(10, 30));
  BvhClip three = MustParse(testing_util::ThreeChannelBvh(10, 30));
  absl::StatusOr<BodyRig> rig = MakeBodyRig(six, "");
  ASSERT_TRUE(rig.ok());
  absl::StatusOr<Eigen::MatrixXd> f = BodyFeatures(three, *rig, "other.bvh");
  EXPECT_EQ(f.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(f.status().message().find("other.bvh"), std::string::npos);
  EXPECT_FALSE(MakeBodyRig(six, "NoSuchJoint").ok());
}

TEST(BodyFeatures, RigSurvivesTheFeatureSpec) {
  BvhClip clip = MustParse(testing_util::SixChannelBvh(10, 30));
  absl::StatusOr<BodyRig> rig = MakeBodyRig(clip, "");
  ASSERT_TRUE(rig.ok());
  FeatureSpec spec = BodySpecFromRig(*rig, 30);
  absl::StatusOr<BodyRig> back = BodyRigFromSpec(spec);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->motion_root, rig->motion_root);
  EXPECT_EQ(back->FeatureNames(), rig->FeatureNames());
}

TEST(BodyFeatures, ResamplesToTheTargetRate) {
  BvhClip clip = MustParse(testing_util::SixChannelBvh(121, 120));
  absl::StatusOr<BodyRig> rig = MakeBodyRig(clip, "");
  ASSERT_TRUE(rig.ok());
  absl::StatusOr<MotionClip> m = BodyClipFromBvh(clip, *rig, "c", 30);
  ASSERT_TRUE(m.ok());
  EXPECT_EQ(m->num_frames(), 31);  // 1 s at 30 fps, both ends included
  absl::StatusOr<Eigen::MatrixXd> f = BodyFeatures(clip, *rig, "c");
  EXPECT_NEAR(m->frames(0, 10), (*f)(0, 40), 1e-4);  // frame 10 at 30 fps = frame 40 at 120
}

TEST(FaceFeatures, ExportReimportsToTheSameFeatures) {
  absl::StatusOr<LiveLinkTake> take =
      ParseLiveLinkCsv(testing_util::LiveLinkCsv(120, 60, 60), "f.csv");
  ASSERT_TRUE(take.ok());
  FeatureSpec spec;
  spec.kind = MotionKind::kFace;
  spec.fps = 30;
  absl::StatusOr<MotionClip> clip = FaceClipFromTake(*take, "f.csv", &spec);
  ASSERT_TRUE(clip.ok());
  EXPECT_EQ(clip->num_frames(), 60);
  EXPECT_EQ(spec.dim(), 4);
  absl::StatusOr<LiveLinkTake> back =
      ParseLiveLinkCsv(FaceFramesToCsv(spec, clip->frames), "g.csv");
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_NEAR(back->capture_fps, 30, 1e-6);
  FeatureSpec spec2 = spec;
  absl::StatusOr<MotionClip> again = FaceClipFromTake(*back, "g.csv", &spec2);
  ASSERT_TRUE(again.ok());
  EXPECT_LT((again->frames - clip->frames).cwiseAbs().maxCoeff(), 1e-6);
}

TEST(FaceFeatures, RejectsATakeWithOtherChannels) {
  absl::StatusOr<LiveLinkTake> take =
      ParseLiveLinkCsv(testing_util::LiveLinkCsv(10, 60, 60), "f.csv");
  ASSERT_TRUE(take.ok());
  FeatureSpec spec;
  spec.kind = MotionKind::kFace;
  spec.names = {"JawOpen"};
  EXPECT_EQ(FaceClipFromTake(*take, "f.csv", &spec).status().code(),
            absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace undriven
