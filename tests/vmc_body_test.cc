// Body frames over VMC: the mapping file, and known poses of the shipped
// body in Unity's frame (client/vmc_body.h says how they are converted).
#include "client/vmc_body.h"

#include <cmath>
#include <fstream>
#include <map>
#include <sstream>

#include "Eigen/Geometry"
#include "engine/model/motion_model.h"
#include "gtest/gtest.h"

namespace undriven {
namespace {

std::string ReadFile(const std::string& path) {
  std::ifstream in(path);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

Eigen::Quaternionf Q(const std::array<float, 4>& q) { return {q[3], q[0], q[1], q[2]}; }

class ShippedBody : public ::testing::Test {
 protected:
  void SetUp() override {
    absl::StatusOr<std::shared_ptr<const MotionModel>> m =
        LoadMotionModel(std::string(UNDRIVEN_MODELS_DIR) + "/body/1/model.ckpt");
    ASSERT_TRUE(m.ok()) << m.status();
    model_ = *m;
    absl::StatusOr<VmcBodyMapping> map = VmcBodyMapping::Parse(
        ReadFile(std::string(UNDRIVEN_SOURCE_DIR) + "/client/vmc/bandai_humanoid.txt"), "bandai");
    ASSERT_TRUE(map.ok()) << map.status();
    mapping_ = *map;
    // The reference as a feature frame.
    const BodyRig& rig = model_->kinematics()->rig();
    BvhClip clip;
    clip.skeleton = rig.skeleton;
    clip.frame_time = 1.0 / 30;
    clip.values.resize(rig.skeleton.num_channels, 2);
    for (int c = 0; c < rig.skeleton.num_channels; ++c)
      clip.values(c, 0) = clip.values(c, 1) = mapping_.reference[c];
    absl::StatusOr<Eigen::MatrixXd> f = BodyFeatures(clip, rig, "reference");
    ASSERT_TRUE(f.ok()) << f.status();
    reference_ = f->col(0).cast<float>();
    // The reference's pose, and the character's left (left hip minus right,
    // level) and forward in the rig's frame.
    model_->kinematics()->Pose(reference_.data(), &ref_rot_, &ref_pos_);
    left_ = ref_pos_[rig.skeleton.FindJoint("UpperLeg_L")] -
            ref_pos_[rig.skeleton.FindJoint("UpperLeg_R")];
    left_.y() = 0;
    left_.normalize();
    forward_ = left_.cross(Eigen::Vector3d::UnitY());
  }
  std::map<std::string, VmcBodyMapper::Bone> BonesOf(const VmcBodyMapper& mapper,
                                                     const Eigen::VectorXf& x) {
    std::map<std::string, VmcBodyMapper::Bone> out;
    for (const VmcBodyMapper::Bone& b : mapper.Bones(x.data())) out[b.name] = b;
    return out;
  }
  std::shared_ptr<const MotionModel> model_;
  VmcBodyMapping mapping_;
  Eigen::VectorXf reference_;
  std::vector<Eigen::Matrix3d> ref_rot_;
  std::vector<Eigen::Vector3d> ref_pos_;
  Eigen::Vector3d left_, forward_;
};

// Standing as in the reference: the spine, head and legs are the avatar's
// rest (identity), the arms hang: Unity's T-pose arm directions (left arm
// -X, right arm +X) turned by shoulder and upper arm point down.
TEST_F(ShippedBody, TheReferencePoseIsStandingWithArmsDownInUnitysFrame) {
  absl::StatusOr<VmcBodyMapper> mapper =
      VmcBodyMapper::Create(model_->kinematics()->rig(), mapping_, 30);
  ASSERT_TRUE(mapper.ok()) << mapper.status();
  ASSERT_EQ(mapper->bones(), 21);
  auto bones = BonesOf(*mapper, reference_);
  for (const char* n : {"Hips", "Spine", "Chest", "Neck", "Head", "LeftUpperLeg", "LeftLowerLeg",
                        "LeftFoot", "RightUpperLeg", "RightFoot"}) {
    EXPECT_LT(Q(bones[n].rotation).angularDistance(Eigen::Quaternionf::Identity()), 1e-3) << n;
  }
  EXPECT_NEAR(bones["Hips"].position[1], reference_[0] * 0.01, 1e-4);  // root height, metres
  EXPECT_GT(bones["Hips"].position[1], 0.7);
  for (auto [side, tdir] : {std::pair{"Left", -1.0f}, std::pair{"Right", 1.0f}}) {
    const Eigen::Quaternionf world = Q(bones[std::string(side) + "Shoulder"].rotation) *
                                     Q(bones[std::string(side) + "UpperArm"].rotation);
    const Eigen::Vector3f arm = world * Eigen::Vector3f(tdir, 0, 0);
    EXPECT_LT(arm.y(), -0.8) << side << " upper arm points " << arm.transpose();
    EXPECT_GT(arm.x() * tdir, 0) << side << " arm stays on its side: " << arm.transpose();
    // The T-pose bone offsets: the upper arm hangs off the shoulder sideways.
    EXPECT_GT(bones[std::string(side) + "UpperArm"].position[0] * tdir, 0.02);
  }
  // Legs below the hips, on their own side (Unity +X is the character's right).
  EXPECT_LT(bones["LeftLowerLeg"].position[1], -0.3);
  EXPECT_LT(bones["LeftUpperLeg"].position[0], 0);
  EXPECT_GT(bones["RightUpperLeg"].position[0], 0);
}

// The head turned 30 degrees to the character's left about the up axis is
// Unity's Quaternion.Euler(0, -30, 0) on the Head bone: left-handed, +Y up,
// -X the character's left.
TEST_F(ShippedBody, AHeadTurnedLeftIsANegativeUnityYaw) {
  absl::StatusOr<VmcBodyMapper> mapper =
      VmcBodyMapper::Create(model_->kinematics()->rig(), mapping_, 30);
  ASSERT_TRUE(mapper.ok()) << mapper.status();
  const BodyKinematics& kin = *model_->kinematics();
  const int head = kin.rig().skeleton.FindJoint("Head");
  const int neck = kin.rig().skeleton.FindJoint("Neck");
  const std::vector<Eigen::Matrix3d>& g = ref_rot_;
  // A turn about +Y by +30 degrees takes forward toward left in the rig's
  // right-handed frame exactly when forward x up points left; check, then turn.
  const Eigen::Matrix3d turn =
      Eigen::AngleAxisd(30 * M_PI / 180, Eigen::Vector3d::UnitY()).toRotationMatrix();
  ASSERT_GT((turn * forward_).dot(left_), 0.4);
  Eigen::VectorXf x = reference_;
  const int f = kin.FeatureOf(head);
  double r6[6];
  for (int i = 0; i < 6; ++i) r6[i] = x[f + i];
  const Eigen::Matrix3d local = g[neck].transpose() * turn * g[neck] * RotationFrom6d(r6);
  RotationTo6d(local, r6);
  for (int i = 0; i < 6; ++i) x[f + i] = static_cast<float>(r6[i]);
  auto bones = BonesOf(*mapper, x);
  const Eigen::Quaternionf want(
      Eigen::AngleAxisf(static_cast<float>(-30 * M_PI / 180), Eigen::Vector3f::UnitY()));
  EXPECT_LT(Q(bones["Head"].rotation).angularDistance(want), 1e-3)
      << Q(bones["Head"].rotation).coeffs().transpose();
  EXPECT_LT(Q(bones["Neck"].rotation).angularDistance(Eigen::Quaternionf::Identity()), 1e-3);
}

// One frame: Root, every bone, OK, T; the root walks forward (+Z) at the
// frame's forward speed.
TEST_F(ShippedBody, FramesCarryRootBonesOkAndTimeAndTheRootWalks) {
  absl::StatusOr<VmcBodyMapper> mapper =
      VmcBodyMapper::Create(model_->kinematics()->rig(), mapping_, 30);
  ASSERT_TRUE(mapper.ok()) << mapper.status();
  Eigen::VectorXf x = reference_;
  x[1] = static_cast<float>(100 * forward_.x());  // 100 cm/s forward, in the heading frame
  x[2] = static_cast<float>(100 * forward_.z());
  x[3] = 0;
  std::vector<OscMessage> msgs;
  for (int t = 0; t < 31; ++t) msgs = mapper->Frame(x.data(), t / 30.0);
  ASSERT_EQ(msgs.size(), 1u + 21u + 2u);
  EXPECT_EQ(msgs.front().address(), "/VMC/Ext/Root/Pos");
  EXPECT_EQ(msgs[1].address(), "/VMC/Ext/Bone/Pos");
  EXPECT_EQ(msgs[msgs.size() - 2].address(), "/VMC/Ext/OK");
  EXPECT_EQ(msgs.back().address(), "/VMC/Ext/T");
  absl::StatusOr<std::vector<OscReceived>> root = DecodeOscPacket(msgs.front().Encode());
  ASSERT_TRUE(root.ok());
  const auto& a = (*root)[0].args;
  ASSERT_EQ(a.size(), 8u);
  EXPECT_EQ(a[0].s, "root");
  EXPECT_NEAR(a[1].f, 0, 1e-4);
  EXPECT_NEAR(a[3].f, 1.0, 1e-3);  // 30 steps of 1/30 s at 1 m/s
}

// What `undriven web` hands an avatar: the T-pose offsets (bone_rest) and
// each frame's local rotations rebuild the rig's own pose — every joint
// where the rig's forward kinematics puts it, in Unity's frame, metres —
// and Step() is what Frame() sends.
TEST_F(ShippedBody, RestOffsetsAndRotationsRebuildTheRigsPose) {
  absl::StatusOr<VmcBodyMapper> mapper =
      VmcBodyMapper::Create(model_->kinematics()->rig(), mapping_, 30);
  ASSERT_TRUE(mapper.ok()) << mapper.status();
  absl::StatusOr<VmcBodyMapper> twin =
      VmcBodyMapper::Create(model_->kinematics()->rig(), mapping_, 30);
  ASSERT_TRUE(twin.ok());
  const BodyKinematics& kin = *model_->kinematics();
  const BvhSkeleton& sk = kin.rig().skeleton;
  std::map<std::string, std::string> joint_of(mapping_.bones.begin(), mapping_.bones.end());
  EXPECT_NEAR(mapper->bone_rest(0)[1], reference_[0] * 0.01, 1e-5);  // Hips: its height
  // Frames of the shipped body: the model's own decoded tokens.
  const std::vector<int> tokens = {0, 17, 101, 200};
  Eigen::MatrixXf frames = model_->vqvae().DecodeTokens(tokens);
  model_->norm().Denormalize(&frames);
  for (int t = 0; t < frames.cols(); ++t) {
    const int token = tokens[t];
    const Eigen::VectorXf frame = frames.col(t);
    ASSERT_EQ(static_cast<int>(frame.size()), kin.rig().dim());
    std::vector<Eigen::Matrix3d> g;
    std::vector<Eigen::Vector3d> p;
    kin.Pose(frame.data(), &g, &p);
    const VmcBodyMapper::Pose pose = mapper->Step(frame.data());
    ASSERT_EQ(static_cast<int>(pose.bones.size()), mapper->bones());
    // Forward kinematics over the humanoid: world rotation and position per bone.
    std::vector<Eigen::Quaterniond> w(pose.bones.size());
    std::vector<Eigen::Vector3d> at(pose.bones.size());
    for (int b = 0; b < mapper->bones(); ++b) {
      const auto& q = pose.bones[b].rotation;
      const Eigen::Quaterniond local(q[3], q[0], q[1], q[2]);
      const auto& r = mapper->bone_rest(b);
      const Eigen::Vector3d rest(r[0], r[1], r[2]);
      const int up = mapper->bone_parent(b);
      ASSERT_LT(up, b) << "parents come first";
      w[b] = up < 0 ? local : w[up] * local;
      at[b] = up < 0 ? Eigen::Vector3d(0, pose.bones[b].position[1], 0) : at[up] + w[up] * rest;
    }
    // Against the rig: every distance between joints (a rigid motion of
    // the frame keeps them) and every height above the floor.
    for (int a = 0; a < mapper->bones(); ++a) {
      for (int b = a + 1; b < mapper->bones(); ++b) {
        const int ja = sk.FindJoint(joint_of[mapper->bone_name(a)]);
        const int jb = sk.FindJoint(joint_of[mapper->bone_name(b)]);
        EXPECT_NEAR((at[a] - at[b]).norm(), 0.01 * (p[ja] - p[jb]).norm(), 1e-4)
            << "token " << token << ": " << mapper->bone_name(a) << " - " << mapper->bone_name(b);
      }
      EXPECT_NEAR(at[a].y(), 0.01 * p[sk.FindJoint(joint_of[mapper->bone_name(a)])].y(), 1e-4)
          << "token " << token << ": " << mapper->bone_name(a) << "'s height above the floor";
    }
    // Step() is what Frame() sends.
    const std::vector<OscMessage> msgs = twin->Frame(frame.data(), 0);
    for (int b = 0; b < mapper->bones(); ++b) {
      absl::StatusOr<std::vector<OscReceived>> m = DecodeOscPacket(msgs[1 + b].Encode());
      ASSERT_TRUE(m.ok());
      const auto& args = (*m)[0].args;
      EXPECT_EQ(args[0].s, pose.bones[b].name);
      for (int k = 0; k < 4; ++k) EXPECT_EQ(args[4 + k].f, pose.bones[b].rotation[k]);
    }
  }
}

TEST(VmcBodyMapping, BadFilesNameTheLine) {
  struct Case {
    const char* text;
    const char* want;
  } cases[] = {
      {"bone Hips\nreference 0", "m.txt:1: want 'bone HUMANOID_NAME RIG_JOINT'"},
      {"scale -1\n", "m.txt:1: want 'scale"},
      {"bone Hips Hips\n\nreference 1 x 2\n", "m.txt:3: reference value 2 'x'"},
      {"bone Hips Hips\nwalk fast\n", "m.txt:2: unknown keyword 'walk'"},
      {"bone Hips Hips  # only a comment follows\n", "no 'reference' line"},
      {"# nothing\nreference 1\n", "no 'bone' lines"},
  };
  for (const Case& c : cases) {
    absl::StatusOr<VmcBodyMapping> m = VmcBodyMapping::Parse(c.text, "m.txt");
    ASSERT_FALSE(m.ok()) << c.text;
    EXPECT_NE(m.status().message().find(c.want), absl::string_view::npos) << m.status();
  }
}

TEST_F(ShippedBody, MappingsThatDoNotFitTheRigAreRefused) {
  const BodyRig& rig = model_->kinematics()->rig();
  VmcBodyMapping m = mapping_;
  m.bones.emplace_back("LeftEar", "Head");
  EXPECT_NE(VmcBodyMapper::Create(rig, m, 30).status().message().find("'LeftEar' is not"),
            std::string::npos);
  m = mapping_;
  m.bones[3].second = "Tail";
  EXPECT_NE(VmcBodyMapper::Create(rig, m, 30).status().message().find("no joint 'Tail'"),
            std::string::npos);
  m = mapping_;
  m.reference.pop_back();
  EXPECT_NE(VmcBodyMapper::Create(rig, m, 30).status().message().find("131 values"),
            std::string::npos);
  m = mapping_;
  m.bones.push_back(m.bones[1]);
  EXPECT_NE(VmcBodyMapper::Create(rig, m, 30).status().message().find("mapped twice"),
            std::string::npos);
}

}  // namespace
}  // namespace undriven
