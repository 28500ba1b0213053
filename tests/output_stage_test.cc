// The output stage (engine/model/output_stage.h): valid values always, feet
// that plant, blinks like a person; and the shipped models streamed for
// 20,000 frames per token source with no value outside the training range.
#include "engine/model/output_stage.h"

#include <cmath>
#include <limits>

#include "engine/data/body_kinematics.h"
#include "engine/metrics/blinks.h"
#include "engine/metrics/foot_contact.h"
#include "engine/model/motion_model.h"
#include "gtest/gtest.h"

namespace undriven {
namespace {

// A face spec with an eyelid pair, one blendshape and a constant channel.
FeatureSpec FaceSpec() {
  FeatureSpec s;
  s.kind = MotionKind::kFace;
  s.fps = 30;
  s.names = {"EyeBlinkLeft", "EyeBlinkRight", "JawOpen", "HeadYaw"};
  return s;
}

// Eyes open at 0.1 with a 3-frame blink (0.3, 0.9, 0.9, 0.9, 0.3) every
// `every` frames; the jaw wanders in [0, 0.6]; HeadYaw is 0 throughout.
MotionClip BlinkingClip(int frames, int every) {
  MotionClip c;
  c.source = "synthetic";
  c.frames.setZero(4, frames);
  for (int t = 0; t < frames; ++t) {
    const int k = t % every;
    const float lid = k == 10 || k == 14 ? 0.3f : (k >= 11 && k <= 13 ? 0.9f : 0.1f);
    c.frames(0, t) = c.frames(1, t) = lid;
    c.frames(2, t) = 0.3f + 0.3f * std::sin(0.05f * static_cast<float>(t));
  }
  return c;
}

TEST(OutputStats, FitFindsRangesBlinksAndTheirRhythm) {
  absl::StatusOr<OutputStats> s = FitOutputStats(FaceSpec(), {BlinkingClip(3000, 120)});
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_FLOAT_EQ(s->lo[0], 0.1f);
  EXPECT_FLOAT_EQ(s->hi[0], 0.9f);
  EXPECT_EQ(s->lo[3], 0.0f);
  EXPECT_EQ(s->hi[3], 0.0f);
  ASSERT_TRUE(s->has_blinks());
  EXPECT_EQ(s->blink_shapes.size(), 25u);
  for (float iv : s->blink_intervals) EXPECT_EQ(iv, 120.0f);
  EXPECT_FLOAT_EQ(s->eyelid_cap_left, 0.1f) << "open-eye level, blinks excluded";
}

// A channel that barely moves (a hinge's off-axis component: deviation
// 5e-5 here) is held at its mean when asked, and streamed there whatever the
// model makes of it; channels that move, and the constant one, are as before.
TEST(OutputStats, ChannelsBelowHoldAreStreamedAtTheirMean) {
  MotionClip c = BlinkingClip(3000, 120);
  for (int t = 0; t < c.frames.cols(); ++t) c.frames(3, t) = 0.2f + (t % 2 ? 5e-5f : -5e-5f);
  absl::StatusOr<OutputStats> off = FitOutputStats(FaceSpec(), {c});
  absl::StatusOr<OutputStats> held = FitOutputStats(FaceSpec(), {c}, 1e-3);
  ASSERT_TRUE(off.ok() && held.ok()) << off.status() << held.status();
  EXPECT_LT(off->lo[3], off->hi[3]) << "without a hold the range is the data's";
  EXPECT_EQ(held->lo[3], held->hi[3]);
  EXPECT_NEAR(held->lo[3], 0.2f, 1e-6f);
  for (int i = 0; i < 3; ++i) {
    EXPECT_EQ(held->lo[i], off->lo[i]) << i;
    EXPECT_EQ(held->hi[i], off->hi[i]) << i;
  }
  OutputStage stage(std::make_shared<OutputStats>(*held), nullptr, 30, 1);
  float frame[4] = {0.1f, 0.1f, 0.4f, 0.2003f};
  ASSERT_TRUE(stage.Apply(frame));
  EXPECT_NEAR(frame[3], 0.2f, 1e-6f);
  EXPECT_FLOAT_EQ(frame[2], 0.4f);
  EXPECT_FALSE(FitOutputStats(FaceSpec(), {c}, -1).ok());
}

// A stage whose first frame is mid-blink (a session resumed from a client's
// last frames) goes on down a blink instead of snapping the lids open to the
// cap in one frame.
TEST(OutputStage, AFirstFrameMidBlinkFinishesTheBlink) {
  absl::StatusOr<OutputStats> s = FitOutputStats(FaceSpec(), {BlinkingClip(3000, 120)});
  ASSERT_TRUE(s.ok()) << s.status();
  auto stats = std::make_shared<const OutputStats>(*s);
  OutputStage stage(stats, nullptr, 30, 1);
  float x[4] = {0.9f, 0.9f, 0.3f, 0.0f};  // lids closed, as in the shape's peak
  ASSERT_TRUE(stage.Apply(x));
  std::vector<float> lids = {x[0]};
  for (int t = 0; t < 4; ++t) {
    float y[4] = {0.9f, 0.9f, 0.3f, 0.0f};  // the policy, fed closed lids, keeps them so
    ASSERT_TRUE(stage.Apply(y));
    lids.push_back(y[0]);
  }
  EXPECT_FLOAT_EQ(lids[0], 0.9f);  // still closed: the blink's last closed frame
  EXPECT_FLOAT_EQ(lids[1], 0.3f);  // the shape's release (0.9, 0.3, 0.1)
  EXPECT_FLOAT_EQ(lids[2], 0.1f);  // then open
  EXPECT_FLOAT_EQ(lids[4], 0.1f);  // and the cap holds them so
  // Without a blink in progress, the first frame is capped as any other.
  OutputStage fresh(stats, nullptr, 30, 1);
  float z[4] = {0.12f, 0.1f, 0.3f, 0.0f};
  ASSERT_TRUE(fresh.Apply(z));
  EXPECT_FLOAT_EQ(z[0], 0.1f);
}

// The data's rare long closures match a closed lid as well as a blink does:
// a session caught closed goes on as a blink ends, not as a 2 s closure.
TEST(OutputStage, AFirstFrameMidBlinkEndsAsABlinkNotALongClosure) {
  MotionClip c = BlinkingClip(3000, 120);
  // A 2 s closure first (the first shape found), then blinks every 4 s.
  c.frames.block(0, 0, 2, 120).setConstant(0.1f);
  c.frames.block(0, 30, 2, 60).setConstant(0.9f);
  absl::StatusOr<OutputStats> s = FitOutputStats(FaceSpec(), {c});
  ASSERT_TRUE(s.ok()) << s.status();
  int longest = 0;
  for (const Eigen::Matrix2Xf& b : s->blink_shapes) longest = std::max<int>(longest, b.cols());
  ASSERT_GE(longest, 60) << "the closure is one of the blink shapes";
  OutputStage stage(std::make_shared<const OutputStats>(*s), nullptr, 30, 1);
  int closed = 0;
  for (int t = 0; t < 30; ++t) {
    float y[4] = {0.9f, 0.9f, 0.3f, 0.0f};
    ASSERT_TRUE(stage.Apply(y));
    closed += y[0] > kBlinkThreshold;
  }
  EXPECT_LE(closed, 3);
}

TEST(BlinkMeasures, P90ComesWithTheSpreadOfItsSample) {
  // 90 % of the blinks last 3 frames, 10 % are long closures of 10-100
  // frames: the 90th percentile sits on the edge of the tail, and resampling
  // the same blinks moves it far (what a p90 target must be read against).
  Eigen::MatrixXf x = Eigen::MatrixXf::Zero(1, 200 * 150);
  int t = 10;
  for (int i = 0; i < 200; ++i, t += 150) {
    const int len = i % 10 == 9 ? 10 + 10 * (i / 20) : 3;
    x.block(0, t, 1, len).setConstant(0.9f);
  }
  const BlinkMeasures m = MeasureBlinks({x}, 0, 30);
  ASSERT_EQ(m.blinks, 200);
  EXPECT_EQ(m.length_p90, 3);
  EXPECT_LE(m.length_p90_lo, m.length_p90);
  EXPECT_GE(m.length_p90_hi, 10) << "the tail is in reach of a resample";
  // All blinks alike: no spread.
  Eigen::MatrixXf y = Eigen::MatrixXf::Zero(1, 100 * 50);
  for (int i = 0; i < 100; ++i) y.block(0, 10 + 50 * i, 1, 4).setConstant(0.9f);
  const BlinkMeasures n = MeasureBlinks({y}, 0, 30);
  EXPECT_EQ(n.length_p90, 4);
  EXPECT_EQ(n.length_p90_lo, 4);
  EXPECT_EQ(n.length_p90_hi, 4);
}

TEST(OutputStats, RoundTripAndCorruptTensorsAreNamed) {
  absl::StatusOr<OutputStats> s = FitOutputStats(FaceSpec(), {BlinkingClip(1000, 100)});
  ASSERT_TRUE(s.ok());
  Checkpoint c;
  c.spec = FaceSpec();
  SaveOutputStats(*s, &c);
  absl::StatusOr<std::optional<OutputStats>> back = LoadOutputStats(c);
  ASSERT_TRUE(back.ok()) << back.status();
  ASSERT_TRUE(back->has_value());
  EXPECT_EQ((*back)->blink_shapes.size(), s->blink_shapes.size());
  EXPECT_EQ((*back)->lo, s->lo);
  Checkpoint bad = c;
  bad.tensors["output.blink_lengths"](0) = 1e6f;
  EXPECT_NE(LoadOutputStats(bad).status().message().find("blink lengths"), std::string::npos);
  bad = c;
  bad.tensors["output.range"](0, 0) = 2.0f;  // lo above hi
  EXPECT_EQ(LoadOutputStats(bad).status().code(), absl::StatusCode::kInvalidArgument);
  Checkpoint none;
  none.spec = FaceSpec();
  ASSERT_TRUE(LoadOutputStats(none).ok());
  EXPECT_FALSE(LoadOutputStats(none)->has_value());
}

TEST(OutputStage, ClampsKeepsConstantsExactAndRefusesNonFinite) {
  auto s = std::make_shared<OutputStats>(*FitOutputStats(FaceSpec(), {BlinkingClip(600, 100)}));
  s->blink_shapes.clear();  // values only
  OutputStage stage(s, nullptr, 30, 1);
  float f[4] = {-0.02f, 1.5f, 0.25f, 0.07f};
  ASSERT_TRUE(stage.Apply(f));
  EXPECT_EQ(f[0], s->lo[0]);
  EXPECT_EQ(f[1], s->hi[1]);
  EXPECT_FLOAT_EQ(f[2], 0.25f);
  EXPECT_EQ(f[3], 0.0f) << "a channel constant in training is emitted as exactly that";
  float nan[4] = {0.2f, std::numeric_limits<float>::quiet_NaN(), 0.1f, 0};
  EXPECT_FALSE(stage.Apply(nan));
  EXPECT_EQ(nan[0], 0.2f) << "a refused frame is left as it was";
  float inf[4] = {0.2f, 0.2f, std::numeric_limits<float>::infinity(), 0};
  EXPECT_FALSE(stage.Apply(inf));
}

TEST(OutputStage, BlinksAtTheDataRateWhateverThePolicyDoes) {
  auto s = std::make_shared<const OutputStats>(
      *FitOutputStats(FaceSpec(), {BlinkingClip(6000, 120)}));  // 15 blinks a minute
  OutputStage stage(s, nullptr, 30, 7);
  // A policy whose eyes stay shut (a held "closed" token): capped, then blinked.
  Eigen::MatrixXf out(4, 18000);
  for (int t = 0; t < out.cols(); ++t) {
    float f[4] = {0.8f, 0.8f, 0.3f, 0};
    ASSERT_TRUE(stage.Apply(f));
    for (int i = 0; i < 4; ++i) out(i, t) = f[i];
  }
  const BlinkMeasures m = MeasureBlinks({out}, 0, 30);
  EXPECT_NEAR(m.per_minute, 15.0, 1.0);
  EXPECT_EQ(m.length_median, 3) << "the data's blinks, not the policy's closed eyes";
  EXPECT_NEAR(m.eyelid_mean, 0.1 + 3.0 * 0.8 / 120 + 2 * 0.2 / 120, 0.02);
}

// The shipped models as the server streams them: the policy stepped, then
// denormalised and put through the model's output stage (Session::Deliver).
void StreamAndCheck(const std::string& kind) {
  const std::string path = std::string(UNDRIVEN_MODELS_DIR) + "/" + kind + "/1/model.ckpt";
  absl::StatusOr<std::shared_ptr<const MotionModel>> m = LoadMotionModel(path);
  ASSERT_TRUE(m.ok()) << m.status();
  const MotionModel& model = **m;
  ASSERT_TRUE(model.has_fitted_output()) << kind << ": shipped without fitted output stats";
  const OutputStats& st = *model.output_stats();
  for (TokenSourceKind source : model.SupportedTokenSources()) {
    TokenSourceOptions to;
    to.kind = source;
    to.seed = 3;
    std::unique_ptr<TokenSource> tokens = *model.MakeTokenSource(to);
    PolicyState state = model.policy()->NewState(5, 0, Eigen::MatrixXf());
    OutputStage stage = model.MakeOutputStage(9);
    LowLevelPolicy::Workspace ws;
    Eigen::MatrixXf out(model.dim(), 1);
    PolicyState* states[1] = {&state};
    int64_t outside = 0, refused = 0;
    for (int t = 0; t < 20000; ++t) {
      state.token = tokens->Next();
      model.policy()->Step(states, &ws, &out);
      Eigen::VectorXf raw = out.col(0).cwiseProduct(model.norm().std) + model.norm().mean;
      if (!stage.Apply(raw.data())) {
        ++refused;
        continue;
      }
      for (int i = 0; i < model.dim(); ++i) outside += raw[i] < st.lo[i] || raw[i] > st.hi[i];
      if (kind != "body") {  // ARKit weights live in [0, 1]
        for (int i = 0; i < 52; ++i) {
          const bool out_of_unit = raw[i] < 0.0f || raw[i] > 1.0f;
          outside += out_of_unit;
          if (out_of_unit && outside < 3)
            ADD_FAILURE() << model.spec().names[i] << " = " << raw[i] << " (training range "
                          << st.lo[i] << " .. " << st.hi[i] << ")";
        }
      }
    }
    EXPECT_EQ(outside, 0) << kind << " " << TokenSourceKindName(source);
    EXPECT_EQ(refused, 0) << kind << " " << TokenSourceKindName(source);
  }
}

TEST(ShippedModels, TwentyThousandFramesPerSourceStayInRange) {
  StreamAndCheck("face");
  StreamAndCheck("face-mit");
  StreamAndCheck("body");
}

TEST(ShippedModels, TheBodyStreamPlantsItsFeet) {
  absl::StatusOr<std::shared_ptr<const MotionModel>> m =
      LoadMotionModel(std::string(UNDRIVEN_MODELS_DIR) + "/body/1/model.ckpt");
  ASSERT_TRUE(m.ok()) << m.status();
  const MotionModel& model = **m;
  ASSERT_NE(model.kinematics(), nullptr) << "the shipped body has no feet to plant";
  std::unique_ptr<TokenSource> tokens = *model.MakeTokenSource({});
  PolicyState state = model.policy()->NewState(5, 0, Eigen::MatrixXf());
  OutputStage stage = model.MakeOutputStage(9);
  LowLevelPolicy::Workspace ws;
  Eigen::MatrixXf out(model.dim(), 1), bare(model.dim(), 3000), streamed(model.dim(), 3000);
  PolicyState* states[1] = {&state};
  for (int t = 0; t < 3000; ++t) {
    state.token = tokens->Next();
    model.policy()->Step(states, &ws, &out);
    bare.col(t) = out.col(0).cwiseProduct(model.norm().std) + model.norm().mean;
    streamed.col(t) = bare.col(t);
    ASSERT_TRUE(stage.Apply(streamed.col(t).data(), state.token));
  }
  const FootContactMeasures b = MeasureFootContact(*model.kinematics(), {bare}, 30);
  const FootContactMeasures s = MeasureFootContact(*model.kinematics(), {streamed}, 30);
  EXPECT_LT(s.planted_speed_median, 0.25 * b.planted_speed_median)
      << "bare " << b.planted_speed_median << " cm/s, streamed " << s.planted_speed_median;
  EXPECT_GT(s.planted_share, 0.85) << "a foot is down in most real frames";
}

// The root goes where the token says: a pose whose own root drifts at 30
// cm/s stands still on a standing token (the default, kTokensWhenStill, and
// kTokens), and with kTokens moves at a moving token's decoded velocity;
// without a token, or a moving one by default, the feet anchor it.
TEST(OutputStage, TheRootFollowsTheTokenNotThePosesDrift) {
  absl::StatusOr<std::shared_ptr<const MotionModel>> m =
      LoadMotionModel(std::string(UNDRIVEN_MODELS_DIR) + "/body/1/model.ckpt");
  ASSERT_TRUE(m.ok()) << m.status();
  const MotionModel& model = **m;
  // Each token's decoded planar root velocity, computed here.
  std::vector<int> all(static_cast<size_t>(model.codebook_size()));
  for (size_t k = 0; k < all.size(); ++k) all[k] = static_cast<int>(k);
  Eigen::MatrixXf decoded = model.vqvae().DecodeTokens(all);
  model.norm().Denormalize(&decoded);
  int still = -1, moving = -1;
  for (int k = 0; k < model.codebook_size(); ++k) {
    const float v = decoded.col(k).segment(1, 2).norm();
    if (still < 0 && v < 3) still = k;
    if (moving < 0 && v > 100) moving = k;
  }
  ASSERT_GE(still, 0) << "no standing token";
  ASSERT_GE(moving, 0) << "no token that moves at 1 m/s";
  // A generated pose, its root drifting sideways at 30 cm/s.
  std::unique_ptr<TokenSource> tokens = *model.MakeTokenSource({});
  PolicyState state = model.policy()->NewState(5, 0, Eigen::MatrixXf());
  LowLevelPolicy::Workspace ws;
  Eigen::MatrixXf out(model.dim(), 1);
  PolicyState* states[1] = {&state};
  for (int t = 0; t < 30; ++t) {
    state.token = tokens->Next();
    model.policy()->Step(states, &ws, &out);
  }
  Eigen::VectorXf x0 = out.col(0).cwiseProduct(model.norm().std) + model.norm().mean;
  x0[1] = 30;
  x0[2] = 0;
  x0[3] = 0;
  auto root_after = [&](int token, RootMotion mode) {
    OutputStage stage = model.MakeOutputStage(4);
    stage.set_root_motion(mode);
    Eigen::VectorXf x;
    for (int t = 0; t < 60; ++t) {
      x = x0;
      EXPECT_TRUE(stage.Apply(x.data(), token));
    }
    return Eigen::Vector2f(x[1], x[2]);
  };
  EXPECT_LT(root_after(still, RootMotion::kTokens).norm(), 3.0f) << "a standing token stands";
  EXPECT_LT(root_after(still, RootMotion::kTokensWhenStill).norm(), 3.0f);
  {
    OutputStage by_default = model.MakeOutputStage(4);
    EXPECT_EQ(by_default.root_motion(), RootMotion::kTokensWhenStill);
  }
  const Eigen::Vector2f v = root_after(moving, RootMotion::kTokens);
  EXPECT_LT((v - decoded.col(moving).segment(1, 2)).norm(), 1.0f)
      << v.transpose() << " vs the token's " << decoded.col(moving).segment(1, 2).transpose();
  // The same frames without a token, or with root motion from contacts: the
  // planted feet hold the root (the pose's feet do not move in its frame),
  // neither the token's velocity nor the pose's.
  const Eigen::Vector2f contacts = root_after(moving, RootMotion::kContacts);
  const Eigen::Vector2f none = root_after(-1, RootMotion::kTokens);
  EXPECT_LT((contacts - none).norm(), 1e-4f);
  EXPECT_LT((contacts - root_after(moving, RootMotion::kTokensWhenStill)).norm(), 1e-4f)
      << "a moving token leaves the root to the feet by default";
  EXPECT_GT((contacts - v).norm(), 50.0f) << contacts.transpose();
}

// A pose that slides one foot along the floor, 60 cm in two seconds, while
// the other stays: streamed, that foot steps after the pose (lifted, then
// pinned where it lands) instead of sliding with it.
TEST(OutputStage, AFootThePoseSlidesAwayStepsInsteadOfSkating) {
  absl::StatusOr<std::shared_ptr<const MotionModel>> m =
      LoadMotionModel(std::string(UNDRIVEN_MODELS_DIR) + "/body/1/model.ckpt");
  ASSERT_TRUE(m.ok()) << m.status();
  const MotionModel& model = **m;
  const BodyKinematics& kin = *model.kinematics();
  const OutputStats& stats = *model.output_stats();
  ASSERT_EQ(kin.feet().size(), 2u);
  // A generated pose with both feet on the training data's floor, from
  // which the leg can slide its foot outwards along the floor (a straight
  // leg cannot: the foot would rise off it, and nothing slides planted).
  std::unique_ptr<TokenSource> tokens = *model.MakeTokenSource({});
  PolicyState state = model.policy()->NewState(5, 0, Eigen::MatrixXf());
  LowLevelPolicy::Workspace ws;
  Eigen::MatrixXf out(model.dim(), 1);
  PolicyState* states[1] = {&state};
  std::vector<Eigen::Matrix3d> r;
  std::vector<Eigen::Vector3d> p;
  constexpr int kFrames = 60;
  const BodyKinematics::Leg& leg = kin.legs()[1];
  Eigen::VectorXf x0;
  Eigen::Vector3d ankle, side;
  Eigen::MatrixXf bare(model.dim(), kFrames + 30), streamed(model.dim(), kFrames + 30);
  // The pose's foot slides outwards 1 cm a frame, then holds.
  auto slide = [&](const Eigen::VectorXf& x, int t) {
    Eigen::VectorXf y = x;
    std::vector<Eigen::Matrix3d> r0 = r;
    std::vector<Eigen::Vector3d> p0 = p;
    SolveLeg(kin, leg, ankle + std::min(t, kFrames) * side, r0, p0, y.data());
    return y;
  };
  FootContactMeasures b;
  for (int t = 0; t < 20000 && x0.size() == 0; ++t) {
    state.token = tokens->Next();
    model.policy()->Step(states, &ws, &out);
    Eigen::VectorXf x = out.col(0).cwiseProduct(model.norm().std) + model.norm().mean;
    kin.Pose(x.data(), &r, &p);
    bool down = true;
    for (size_t f = 0; f < 2; ++f) down &= std::abs(p[kin.feet()[f]].y() - stats.foot_floor[f]) < 1;
    // The foot that stays is the lower: the root's motion from contacts
    // follows the lowest foot, and a sliding foot that anchors it carries
    // the body along instead of leaving its pin.
    if (!down || p[kin.feet()[1]].y() <= p[kin.feet()[0]].y()) continue;
    x.segment(1, 3).setZero();  // the root stands still: only the leg moves
    kin.Pose(x.data(), &r, &p);
    ankle = p[leg.ankle];
    side = Eigen::Vector3d(p[leg.ankle].x() - p[kin.legs()[0].ankle].x(), 0,
                           p[leg.ankle].z() - p[kin.legs()[0].ankle].z())
               .normalized();
    for (int k = 0; k < kFrames + 30; ++k) bare.col(k) = slide(x, k);
    b = MeasureFootContact(kin, {bare}, 30);
    // The leg reaches: 30 frames in, its foot has slid 25 cm along the
    // floor (a nearly straight leg lifts it instead).
    std::vector<Eigen::Matrix3d> r30;
    std::vector<Eigen::Vector3d> p0, p30;
    kin.Pose(bare.col(0).data(), &r30, &p0);
    kin.Pose(bare.col(30).data(), &r30, &p30);
    const Eigen::Vector3d moved = p30[kin.feet()[1]] - p0[kin.feet()[1]];
    if (b.planted_speed_mean > 5 && std::hypot(moved.x(), moved.z()) > 25 &&
        std::abs(moved.y()) < 2) {
      x0 = x;
    }
  }
  ASSERT_GT(x0.size(), 0) << "no generated frame with both feet down whose foot can slide";
  OutputStage stage = model.MakeOutputStage(3);
  double lifted = 0;
  for (int t = 0; t < kFrames + 30; ++t) {
    Eigen::VectorXf x = slide(x0, t);
    bare.col(t) = x;
    ASSERT_TRUE(stage.Apply(x.data()));
    streamed.col(t) = x;
    std::vector<Eigen::Matrix3d> rs, rb;
    std::vector<Eigen::Vector3d> ps, pb;
    kin.Pose(streamed.col(t).data(), &rs, &ps);
    kin.Pose(bare.col(t).data(), &rb, &pb);
    lifted = std::max(lifted, (ps[kin.feet()[1]].y() - ps[kin.feet()[0]].y()) -
                                  (pb[kin.feet()[1]].y() - pb[kin.feet()[0]].y()));
  }
  const FootContactMeasures s = MeasureFootContact(kin, {streamed}, 30);
  EXPECT_LT(s.planted_speed_mean, 0.5 * b.planted_speed_mean)
      << "bare " << b.planted_speed_mean << " cm/s, streamed " << s.planted_speed_mean;
  EXPECT_GT(lifted, 5) << "the foot never left the floor: it slid";
  // It ends where the pose put it, within a pin's reach.
  std::vector<Eigen::Matrix3d> rs, rb;
  std::vector<Eigen::Vector3d> ps, pb;
  kin.Pose(streamed.col(kFrames + 29).data(), &rs, &ps);
  kin.Pose(bare.col(kFrames + 29).data(), &rb, &pb);
  const Eigen::Vector3d gap =
      (ps[leg.ankle] - ps[kin.legs()[0].ankle]) - (pb[leg.ankle] - pb[kin.legs()[0].ankle]);
  EXPECT_LT(gap.norm(), 21) << "the foot was left behind";
}

TEST(BodyKinematics, TwoBoneIkPutsTheAnkleOnTheTargetAndKeepsTheFootsRotation) {
  absl::StatusOr<std::shared_ptr<const MotionModel>> m =
      LoadMotionModel(std::string(UNDRIVEN_MODELS_DIR) + "/body/1/model.ckpt");
  ASSERT_TRUE(m.ok()) << m.status();
  const BodyKinematics& kin = *(*m)->kinematics();
  ASSERT_EQ(kin.legs().size(), 2u);
  // A real pose: the policy's starting window's last frame.
  PolicyState state = (*m)->policy()->NewState(1, 0, Eigen::MatrixXf());
  Eigen::VectorXf x = state.window.col(state.window.cols() - 1);
  x = x.cwiseProduct((*m)->norm().std) + (*m)->norm().mean;
  for (const BodyKinematics::Leg& leg : kin.legs()) {
    ASSERT_GE(leg.hip, 0);
    std::vector<Eigen::Matrix3d> r, r2;
    std::vector<Eigen::Vector3d> p, p2;
    kin.Pose(x.data(), &r, &p);
    const Eigen::Vector3d target = p[leg.ankle] + Eigen::Vector3d(3, 1, -2);
    Eigen::VectorXf y = x;
    SolveLeg(kin, leg, target, r, p, y.data());
    kin.Pose(y.data(), &r2, &p2);
    EXPECT_LT((p2[leg.ankle] - target).norm(), 0.05) << "ankle misses the target";
    EXPECT_LT((r2[leg.ankle] - r[leg.ankle]).norm(), 1e-4) << "the foot turned";
    EXPECT_LT((p2[leg.hip] - p[leg.hip]).norm(), 1e-9) << "the hip moved";
  }
}

}  // namespace
}  // namespace undriven
