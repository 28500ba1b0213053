// The engine with a fake clock and manual ticks: pacing, tokens, fallback,
// resume, hot reload, named sessions, limits. No gRPC, no sleeps.
#include <cmath>
#include <filesystem>
#include <functional>
#include <map>
#include <string>

#include "absl/strings/str_cat.h"
#include "engine/checkpoint/model_dir.h"
#include "engine/policy/heldout_score.h"
#include "engine/util/file.h"
#include "gtest/gtest.h"
#include "prometheus/registry.h"
#include "server/frame_outbox.h"
#include "server/motion_engine.h"
#include "server/request_validation.h"
#include "test_model.h"
#include "test_util.h"

namespace undriven {
namespace {

struct Taken {
  std::vector<uint64_t> seq;
  std::vector<double> time;
  std::vector<int> token;
  std::vector<int64_t> version;
  std::vector<Eigen::VectorXf> values;
};

// Drains a session's outbox like a stream reactor would.
Taken Take(Session& s) {
  Taken t;
  absl::MutexLock l(&s.mu());
  undriven::v1::FrameChunk ch;
  while (s.HasFramesLocked()) {
    ch.Clear();
    int n = s.TakeFramesLocked(1000, &ch);
    const int d = static_cast<int>(ch.values_size() / std::max(1, n));
    for (int i = 0; i < n; ++i) {
      t.seq.push_back(ch.first_sequence() + i);
      t.time.push_back(ch.time_codes(i));
      t.token.push_back(ch.tokens(i));
      t.version.push_back(ch.model_version());
      t.values.push_back(Eigen::Map<const Eigen::VectorXf>(ch.values().data() + i * d, d));
    }
  }
  return t;
}

class EngineTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_TRUE(PublishVersion(dir_.path(), "face", 1, testing_util::MakeTestModel(1, true)).ok());
    metrics_ = std::make_unique<ServerMetrics>(&registry_);
    models_ =
        std::make_unique<ModelManager>(ModelManagerOptions{dir_.path(), {"face"}}, metrics_.get());
    models_->LoadNow();
    EngineOptions o;
    o.max_sessions = 3;
    o.outbox_frames = 16;
    o.max_queued_token_frames = 100;
    engine_ = std::make_unique<MotionEngine>(models_.get(), &clock_, metrics_.get(), o);
  }
  std::shared_ptr<Session> Create(SessionOptions o) {
    absl::StatusOr<std::shared_ptr<Session>> s = engine_->CreateSession(o);
    EXPECT_TRUE(s.ok()) << s.status();
    return s.ok() ? *s : nullptr;
  }
  // Ticks `frames` frame periods of `fps`, draining `s` after each.
  Taken Run(Session& s, int frames, double fps = 30) {
    Taken all;
    for (int i = 0; i < frames; ++i) {
      engine_->Tick();
      Taken t = Take(s);
      for (size_t k = 0; k < t.seq.size(); ++k) {
        all.seq.push_back(t.seq[k]);
        all.time.push_back(t.time[k]);
        all.token.push_back(t.token[k]);
        all.version.push_back(t.version[k]);
        all.values.push_back(t.values[k]);
      }
      // Whole nanoseconds, rounded up, so frame n is due after n advances.
      clock_.Advance(absl::Nanoseconds(std::ceil(1e9 / fps)));
    }
    return all;
  }
  // The frames an unpaced session with `seed` makes in `ticks` ticks of an
  // engine of its own on `models` (for comparing how managers load a model).
  Taken UnpacedFrames(ModelManager* models, uint64_t seed, int ticks) {
    MotionEngine e(models, &clock_, nullptr, {});
    SessionOptions o;
    o.seed = seed;
    o.unpaced = true;
    absl::StatusOr<std::shared_ptr<Session>> s = e.CreateSession(o);
    EXPECT_TRUE(s.ok()) << s.status();
    if (!s.ok()) return {};
    for (int t = 0; t < ticks; ++t) e.Tick();
    return Take(**s);
  }
  // The largest difference of two runs' values, frame for frame.
  static double MaxDiff(const Taken& a, const Taken& b) {
    EXPECT_EQ(a.values.size(), b.values.size());
    double diff = 0;
    for (size_t i = 0; i < std::min(a.values.size(), b.values.size()); ++i)
      diff = std::max(diff, double((a.values[i] - b.values[i]).cwiseAbs().maxCoeff()));
    return diff;
  }

  testing_util::TempDir dir_;
  FakeClock clock_;
  prometheus::Registry registry_;
  std::unique_ptr<ServerMetrics> metrics_;
  std::unique_ptr<ModelManager> models_;
  std::unique_ptr<MotionEngine> engine_;
};

TEST_F(EngineTest, PacedSessionMakesOneFrameEachPeriod) {
  auto s = Create({});
  EXPECT_EQ(engine_->Tick(), 1);  // frame 0 is due at once
  EXPECT_EQ(engine_->Tick(), 0);  // frame 1 is not due yet
  clock_.Advance(absl::Milliseconds(20));
  EXPECT_EQ(engine_->Tick(), 0);
  clock_.Advance(absl::Milliseconds(14));  // 34 ms > 1/30 s
  EXPECT_EQ(engine_->Tick(), 1);
  Take(*s);
  // A late engine catches up frame by frame; lateness is recorded, nothing skipped.
  clock_.Advance(absl::Milliseconds(100));
  int n = 0;
  while (engine_->Tick() > 0) ++n;
  EXPECT_EQ(n, 3);
  Taken t = Take(*s);
  EXPECT_EQ(t.seq, (std::vector<uint64_t>{2, 3, 4}));
  EXPECT_NEAR(t.time[0], 2.0 / 30, 1e-12);
  EXPECT_GE(metrics_->frames_late().Value(), 1.0);
}

TEST_F(EngineTest, FramesPerMessageGeneratesAheadAndSendsWholeGroups) {
  SessionOptions o;
  o.frames_per_message = 3;
  auto s = Create(o);
  // Frames 0..2 are due at once (two ahead of their time), one per tick.
  int made = 0;
  for (int i = 0; i < 5; ++i) made += engine_->Tick();
  EXPECT_EQ(made, 3);
  {
    absl::MutexLock l(&s->mu());
    EXPECT_TRUE(s->ReadyToSendLocked());
  }
  Taken first = Take(*s);
  EXPECT_EQ(first.seq, (std::vector<uint64_t>{0, 1, 2}));
  EXPECT_NEAR(first.time[2], 2.0 / 30, 1e-12);  // time codes stay each frame's own
  // Then one frame per period, but a message only once a group of 3 is ready:
  // frame n is made at (n - 2) / fps, so each frame is ready before its time.
  for (int period = 1; period <= 3; ++period) {
    clock_.Advance(absl::Nanoseconds(33333334));
    EXPECT_EQ(engine_->Tick(), 1);
    absl::MutexLock l(&s->mu());
    EXPECT_EQ(s->ReadyToSendLocked(), period == 3) << "period " << period;
  }
  Taken group = Take(*s);
  EXPECT_EQ(group.seq, (std::vector<uint64_t>{3, 4, 5}));
  // Frame 3 was made at 1/30 s, two periods before its time code (3/30 s).
  // A closed session sends what is left, whole group or not.
  clock_.Advance(absl::Nanoseconds(33333334));
  EXPECT_EQ(engine_->Tick(), 1);
  s->Close(absl::OkStatus());
  absl::MutexLock l(&s->mu());
  EXPECT_TRUE(s->ReadyToSendLocked());
}

TEST_F(EngineTest, UnpacedSessionIsBoundedByItsOutbox) {
  SessionOptions o;
  o.unpaced = true;
  auto s = Create(o);
  int total = 0;
  for (int i = 0; i < 40; ++i) total += engine_->Tick();
  EXPECT_EQ(total, 16);  // the outbox size
  Taken t = Take(*s);
  EXPECT_EQ(t.seq.size(), 16u);
  for (int i = 0; i < 40; ++i) total += engine_->Tick();
  EXPECT_EQ(total, 32);
}

TEST_F(EngineTest, TokenModeHonoursPushedTokensThenFallsBack) {
  SessionOptions o;
  o.client_tokens = true;
  o.clip_frames = 7;
  auto s = Create(o);
  int64_t queued = 0;
  ASSERT_TRUE(s->PushTokens({{3, 5}, {6, 4}}, false, 100, &queued).ok());
  EXPECT_EQ(queued, 9);
  Taken t = Run(*s, 30);
  ASSERT_EQ(t.token.size(), 30u);
  for (int i = 0; i < 5; ++i) EXPECT_EQ(t.token[i], 3);
  for (int i = 5; i < 9; ++i) EXPECT_EQ(t.token[i], 6);
  // Then the random fallback: tokens keep coming, changing every 7 frames.
  for (int i = 9; i + 1 < 16; ++i) EXPECT_EQ(t.token[i], t.token[i + 1]);
  for (size_t i = 1; i < t.seq.size(); ++i) EXPECT_EQ(t.seq[i], t.seq[i - 1] + 1) << "sequence gap";
  // Replace drops what is queued.
  ASSERT_TRUE(s->PushTokens({{1, 50}}, false, 100, &queued).ok());
  ASSERT_TRUE(s->PushTokens({{2, 3}}, true, 100, &queued).ok());
  EXPECT_EQ(queued, 3);
}

// Serves `face` version `version` with the test labels (test_model.h:
// bow/tired 1 then 2, wave/happy 5 then 6, wave/tired 7), or `takes`.
void ServeLabelled(
    ModelManager* models, const std::string& dir, int version,
    const std::vector<testing_util::TestTake>& takes = testing_util::DefaultTestTakes()) {
  Checkpoint c = testing_util::MakeTestModel(1, true);
  testing_util::AddTestLabels(&c, takes);
  ASSERT_TRUE(PublishVersion(dir, "face", version, c).ok());
  models->LoadNow();
  ASSERT_EQ(models->Get("face")->version, version);
}

TEST_F(EngineTest, ANamedSessionPlaysItsLabelsTakesAndUnknownLabelsAreRefused) {
  // A model without labels cannot play one, and says how to add them.
  SessionOptions bow;
  bow.source = TokenSourceChoice::kClips;
  bow.action = "bow";
  absl::StatusOr<std::shared_ptr<Session>> none = engine_->CreateSession(bow);
  ASSERT_FALSE(none.ok());
  EXPECT_EQ(none.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_NE(none.status().message().find("undriven-train labels"), std::string::npos);

  ServeLabelled(models_.get(), dir_.path(), 2);
  auto s = Create(bow);
  ASSERT_NE(s, nullptr);
  EXPECT_EQ(s->header().mode(), undriven::v1::MODE_AUTO_CLIPS);
  Taken t = Run(*s, 40);
  ASSERT_EQ(t.token.size(), 40u);
  for (int k : t.token) EXPECT_TRUE(k == 1 || k == 2) << k;
  SessionOptions happy;
  happy.source = TokenSourceChoice::kClips;
  happy.style = "happy";
  auto h = Create(happy);
  Taken th = Run(*h, 40);
  for (int k : th.token) EXPECT_TRUE(k == 5 || k == 6) << k;

  SessionOptions kick = bow;
  kick.action = "kick";
  absl::StatusOr<std::shared_ptr<Session>> bad = engine_->CreateSession(kick);
  ASSERT_FALSE(bad.ok());
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(bad.status().message().find("this model's actions: bow, wave"), std::string::npos)
      << bad.status();
  EXPECT_EQ(s->PushAction("kick", "", 0).status().code(), absl::StatusCode::kInvalidArgument);
  // The sessions that were playing go on.
  EXPECT_GE(Run(*s, 5).token.size(), 5u);
}

TEST_F(EngineTest, APushedActionPlaysMidTokenThenTheQueueGoesOn) {
  ServeLabelled(models_.get(), dir_.path(), 2);
  SessionOptions o;
  o.client_tokens = true;
  o.source = TokenSourceChoice::kHold;  // hold: what follows is only the queue
  auto s = Create(o);
  ASSERT_NE(s, nullptr);
  int64_t queued = 0;
  ASSERT_TRUE(s->PushTokens({{3, 60}}, false, 100, &queued).ok());
  Taken before = Run(*s, 5);  // 5 frames into a 60-frame token
  for (int k : before.token) EXPECT_EQ(k, 3);
  absl::StatusOr<int64_t> n = s->PushAction("wave", "tired", 0);  // once: the 7 x 10 take
  ASSERT_TRUE(n.ok()) << n.status();
  EXPECT_EQ(*n, 10);
  Taken after = Run(*s, 60);
  // A way in (at most 3 bridge tokens of 4 frames), the take's 7s, then the
  // queue's 3s again, without a gap.
  int first7 = -1, last7 = -1;
  for (int i = 0; i < static_cast<int>(after.token.size()); ++i) {
    if (after.token[i] == 7) {
      if (first7 < 0) first7 = i;
      last7 = i;
    }
  }
  ASSERT_GE(first7, 0) << "the action never played";
  EXPECT_LE(first7, 12);
  const int played = last7 - first7 + 1;
  EXPECT_GE(played, 9);  // 10 frames at a speed within +-10 %
  EXPECT_LE(played, 12);
  for (int i = first7; i <= last7; ++i) EXPECT_EQ(after.token[i], 7) << i;
  for (size_t i = last7 + 1; i < after.token.size(); ++i) EXPECT_EQ(after.token[i], 3) << i;
  std::vector<uint64_t> seq = before.seq;
  seq.insert(seq.end(), after.seq.begin(), after.seq.end());
  for (size_t i = 1; i < seq.size(); ++i) ASSERT_EQ(seq[i], seq[i - 1] + 1) << "gap at " << i;

  // For a time instead: exactly that many frames of the label's tokens.
  ASSERT_TRUE(s->PushAction("bow", "", 20).ok());
  Taken timed = Run(*s, 50);
  int bow = 0;
  for (int k : timed.token) bow += k == 1 || k == 2;
  EXPECT_GE(bow, 20);
  EXPECT_LE(bow, 20 + 12);  // bridge tokens may be 1s or 2s too
  EXPECT_EQ(timed.token.back(), 3);
}

TEST_F(EngineTest, LabelsSurviveAHotReload) {
  ServeLabelled(models_.get(), dir_.path(), 2);
  SessionOptions happy;
  happy.source = TokenSourceChoice::kClips;
  happy.style = "happy";
  auto s = Create(happy);
  ASSERT_NE(s, nullptr);
  Taken before = Run(*s, 20);
  for (int k : before.token) EXPECT_TRUE(k == 5 || k == 6) << k;
  // Version 3's happy takes play 0 then 4.
  ServeLabelled(models_.get(), dir_.path(), 3,
                {{"wave", "happy", {{0, 8}, {4, 8}}}, {"bow", "tired", {{1, 6}}}});
  Taken after = Run(*s, 60);
  std::vector<uint64_t> seq = before.seq;
  seq.insert(seq.end(), after.seq.begin(), after.seq.end());
  for (size_t i = 1; i < seq.size(); ++i) ASSERT_EQ(seq[i], seq[i - 1] + 1) << "gap at " << i;
  ASSERT_EQ(after.version.back(), 3);
  // Once on version 3 (from a token boundary on), its happy takes.
  size_t moved = 0;
  while (moved < after.version.size() && after.version[moved] != 3) ++moved;
  for (size_t i = moved; i < after.token.size(); ++i)
    EXPECT_TRUE(after.token[i] == 0 || after.token[i] == 4) << i << ": " << after.token[i];
}

TEST_F(EngineTest, HoldFallbackKeepsTheLastToken) {
  SessionOptions o;
  o.client_tokens = true;
  o.source = TokenSourceChoice::kHold;
  auto s = Create(o);
  int64_t q;
  ASSERT_TRUE(s->PushTokens({{5, 2}}, false, 100, &q).ok());
  Taken t = Run(*s, 12);
  for (int tok : t.token) EXPECT_EQ(tok, 5);
}

// A request's mode, fallback_mode and token draw are one token-source
// choice: what plays (the client's tokens or a source), made concrete
// against the model's default source as MotionEngine does.
TEST(TokenSource, ModeFallbackAndDrawAreOneChoice) {
  namespace v1 = undriven::v1;
  using C = TokenSourceChoice;
  using K = TokenSourceKind;
  struct Case {
    v1::Mode mode, fallback;
    v1::TokenDraw draw;
    bool data_frequency;
    K model_default;
    bool client_tokens;
    C resolved;
    const char* header_mode;
  };
  const Case cases[] = {
      {v1::MODE_UNSPECIFIED, v1::MODE_UNSPECIFIED, v1::TOKEN_DRAW_UNSPECIFIED, false,
       K::kAutoregressive, false, C::kAutoregressive, "auto_autoregressive"},
      {v1::MODE_UNSPECIFIED, v1::MODE_UNSPECIFIED, v1::TOKEN_DRAW_UNSPECIFIED, false, K::kClips,
       false, C::kClips, "auto_clips"},
      {v1::MODE_UNSPECIFIED, v1::MODE_UNSPECIFIED, v1::TOKEN_DRAW_UNSPECIFIED, false,
       K::kDataFrequency, false, C::kDataFrequency, "auto_random"},
      // The model's source is random: the request's draw still decides how.
      {v1::MODE_UNSPECIFIED, v1::MODE_UNSPECIFIED, v1::TOKEN_DRAW_UNIFORM, false, K::kDataFrequency,
       false, C::kUniform, "auto_random"},
      {v1::MODE_AUTO_RANDOM, v1::MODE_UNSPECIFIED, v1::TOKEN_DRAW_UNSPECIFIED, true, K::kUniform,
       false, C::kDataFrequency, "auto_random"},
      {v1::MODE_AUTO_RANDOM, v1::MODE_UNSPECIFIED, v1::TOKEN_DRAW_UNSPECIFIED, false,
       K::kAutoregressive, false, C::kUniform, "auto_random"},
      // The draw does not touch other sources.
      {v1::MODE_AUTO_AUTOREGRESSIVE, v1::MODE_TOKENS, v1::TOKEN_DRAW_DATA_FREQUENCY, false,
       K::kUniform, false, C::kAutoregressive, "auto_autoregressive"},
      // Token sessions: the fallback is the source between the client's tokens.
      {v1::MODE_TOKENS, v1::MODE_UNSPECIFIED, v1::TOKEN_DRAW_UNSPECIFIED, false, K::kClips, true,
       C::kClips, "tokens"},
      {v1::MODE_TOKENS, v1::MODE_TOKENS, v1::TOKEN_DRAW_UNSPECIFIED, false, K::kClips, true,
       C::kHold, "tokens"},
      {v1::MODE_TOKENS, v1::MODE_AUTO_RANDOM, v1::TOKEN_DRAW_DATA_FREQUENCY, false, K::kUniform,
       true, C::kDataFrequency, "tokens"},
  };
  const ModelShape shape{.dim = 3, .window = 4};
  for (const Case& c : cases) {
    v1::CreateSessionRequest req;
    req.set_model("face");
    req.set_mode(c.mode);
    req.set_fallback_mode(c.fallback);
    req.set_token_draw(c.draw);
    req.set_data_frequency_tokens(c.data_frequency);
    absl::StatusOr<SessionOptions> o = ToSessionOptions(req, shape, RequestLimits{});
    ASSERT_TRUE(o.ok()) << o.status();
    const std::string what = absl::StrCat(v1::Mode_Name(c.mode), " / ", v1::Mode_Name(c.fallback),
                                          " / ", v1::TokenDraw_Name(c.draw));
    EXPECT_EQ(o->client_tokens, c.client_tokens) << what;
    o->source = ResolveTokenSource(o->source, o->draw, c.model_default);
    EXPECT_EQ(o->source, c.resolved) << what;
    EXPECT_STREQ(kSessionModeNames[SessionModeIndex(*o)], c.header_mode) << what;
  }
  // A label plays its takes where the request left the source open, and
  // cannot be asked of random or autoregressive tokens.
  v1::CreateSessionRequest labelled;
  labelled.set_action("bow");
  labelled.set_mode(v1::MODE_TOKENS);
  absl::StatusOr<SessionOptions> o = ToSessionOptions(labelled, shape, RequestLimits{});
  ASSERT_TRUE(o.ok()) << o.status();
  EXPECT_TRUE(o->client_tokens);
  EXPECT_EQ(o->source, C::kClips);
  labelled.set_mode(v1::MODE_AUTO_AUTOREGRESSIVE);
  EXPECT_EQ(ToSessionOptions(labelled, shape, RequestLimits{}).status().code(),
            absl::StatusCode::kInvalidArgument);
  labelled.set_mode(v1::MODE_TOKENS);
  labelled.set_fallback_mode(static_cast<v1::Mode>(42));
  EXPECT_NE(std::string(ToSessionOptions(labelled, shape, RequestLimits{}).status().message())
                .find("fallback_mode: unknown mode 42"),
            std::string::npos);
}

// One set of session limits: a request the service refuses, the engine
// refuses from an in-process caller with the same words, and what one
// takes the other takes.
TEST(SessionLimits, TheServiceAndTheEngineRefuseTheSameNumbersAlike) {
  testing_util::TempDir dir;
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 1, testing_util::MakeTestModel(1, true)).ok());
  prometheus::Registry registry;
  ServerMetrics metrics(&registry);
  ModelManager models(ModelManagerOptions{dir.path(), {"face"}}, &metrics);
  models.LoadNow();
  FakeClock clock;
  RequestLimits limits;
  limits.session.max_fps = 60;
  limits.session.max_clip_frames = 500;
  limits.session.max_top_k = 6;
  limits.session.max_temperature = 4;
  EngineOptions eo;
  eo.session_limits = limits.session;
  MotionEngine engine(&models, &clock, &metrics, eo);
  const ModelShape shape{.dim = 3, .window = 4};
  struct Case {
    const char* what;
    std::function<void(undriven::v1::CreateSessionRequest*)> set;
    bool ok;
  };
  const std::vector<Case> cases = {
      {"fps 60", [](auto* r) { r->set_fps(60); }, true},
      {"fps 90", [](auto* r) { r->set_fps(90); }, false},
      {"fps 0.5", [](auto* r) { r->set_fps(0.5); }, false},
      {"fps NaN", [](auto* r) { r->set_fps(std::nan("")); }, false},
      {"clip 500", [](auto* r) { r->set_clip_frames(500); }, true},
      {"clip 501", [](auto* r) { r->set_clip_frames(501); }, false},
      {"clip -3", [](auto* r) { r->set_clip_frames(-3); }, false},
      {"top_k 6", [](auto* r) { r->set_top_k(6); }, true},
      {"top_k 7", [](auto* r) { r->set_top_k(7); }, false},
      {"temperature 4", [](auto* r) { r->set_temperature(4); }, true},
      {"temperature 4.5", [](auto* r) { r->set_temperature(4.5); }, false},
      {"temperature -1", [](auto* r) { r->set_temperature(-1); }, false},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.what);
    undriven::v1::CreateSessionRequest req;
    req.set_model("face");
    req.set_mode(undriven::v1::MODE_AUTO_RANDOM);
    c.set(&req);
    absl::StatusOr<SessionOptions> o = ToSessionOptions(req, shape, limits);
    // The same options past the service's checks, as an in-process caller has them.
    SessionOptions direct;
    direct.model = "face";
    direct.fps = req.fps();
    direct.clip_frames = req.clip_frames() == 0 ? 20 : req.clip_frames();
    direct.top_k = req.top_k();
    direct.temperature = req.temperature();
    absl::StatusOr<std::shared_ptr<Session>> s = engine.CreateSession(direct);
    EXPECT_EQ(o.ok(), c.ok) << o.status();
    EXPECT_EQ(s.ok(), c.ok) << s.status();
    if (!c.ok && !o.ok() && !s.ok()) {
      EXPECT_EQ(o.status().code(), absl::StatusCode::kInvalidArgument);
      EXPECT_EQ(s.status(), o.status());
    }
    if (s.ok()) {
      ASSERT_TRUE(engine.CloseSession((*s)->id()).ok());
    }
  }
}

// Channel driving through a session: the driven channel carries the pushed
// values (after a catch-up no larger than the step limit), the others stay
// generated, and the channel goes back to generation, from where it was,
// after its hold.
TEST_F(EngineTest, DrivenChannelsCarryTheirValuesThenGoBackToGeneration) {
  SessionOptions o;
  o.seed = 7;
  auto s = Create(o);
  ASSERT_NE(s, nullptr);
  Taken before = Run(*s, 10);
  ASSERT_EQ(before.values.size(), 10u);
  // JawOpen (channel 1) follows a ramp over frames 10..69 (seconds at 30 fps).
  ChannelPush p;
  p.channels = {1};
  p.hold_seconds = 0.2;
  for (int f = 10; f < 70; ++f) {
    p.times.push_back(f / 30.0);
    p.values.push_back(0.1f + 0.005f * static_cast<float>(f - 10));
  }
  absl::StatusOr<int> pending = s->PushChannels(p);
  ASSERT_TRUE(pending.ok()) << pending.status();
  EXPECT_EQ(*pending, 60);
  Taken t = Run(*s, 90);
  ASSERT_EQ(t.values.size(), 90u);
  const float step = 0.2f * 0.1f * 0.375f + 1e-6f;  // the test model's catch-up step
  Eigen::VectorXf prev = before.values.back();
  int exact = 0, first_exact = -1;
  for (int i = 0; i < 60; ++i) {
    const float want = 0.1f + 0.005f * static_cast<float>(i);
    const float got = t.values[static_cast<size_t>(i)][1];
    EXPECT_LE(std::abs(got - prev[1]), std::max(step, 0.005f + 1e-6f)) << "frame " << 10 + i;
    if (got == want) {
      ++exact;
      if (first_exact < 0) first_exact = i;
    } else {
      EXPECT_LT(first_exact, 0) << "frame " << 10 + i << " is not exact after catching up";
    }
    prev = t.values[static_cast<size_t>(i)];
  }
  EXPECT_GE(exact, 20);
  // Held for 0.2 s (6 frames) at the last value, then generated again,
  // continuing from it.
  for (int i = 60; i < 66; ++i) EXPECT_EQ(t.values[static_cast<size_t>(i)][1], 0.1f + 0.005f * 59);
  bool moved = false;
  for (int i = 66; i < 90; ++i) {
    const float d =
        std::abs(t.values[static_cast<size_t>(i)][1] - t.values[static_cast<size_t>(i - 1)][1]);
    EXPECT_LE(d, 4 * 0.2f * 0.1f + 1e-5f) << "frame " << 10 + i;  // within the policy's bound
    moved |= d > 0;
  }
  EXPECT_TRUE(moved) << "the released channel stayed still";
  // The undriven channels were generated throughout (not frozen).
  double undriven_motion = 0;
  for (int i = 1; i < 60; ++i)
    undriven_motion +=
        std::abs(t.values[static_cast<size_t>(i)][3] - t.values[static_cast<size_t>(i - 1)][3]);
  EXPECT_GT(undriven_motion, 0);
  // Bad pushes: refused with their reason, the session goes on.
  ChannelPush back;
  back.channels = {1};
  back.times = {0.5};
  back.values = {0.2f};
  ChannelPush later = back;
  later.times = {10.0};
  ASSERT_TRUE(s->PushChannels(later).ok());
  EXPECT_EQ(s->PushChannels(back).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(Run(*s, 5).values.size(), 5u);
  EXPECT_FALSE(s->closed());
}

// A drive given at creation plays from frame 0.
TEST_F(EngineTest, InitialChannelsDriveTheFirstFrame) {
  SessionOptions o;
  o.seed = 3;
  o.initial_channels.channels = {2};
  for (int f = 0; f < 20; ++f) {
    o.initial_channels.times.push_back(f / 30.0);
    o.initial_channels.values.push_back(0.3f);
  }
  auto s = Create(o);
  ASSERT_NE(s, nullptr);
  Taken t = Run(*s, 20);
  ASSERT_EQ(t.values.size(), 20u);
  // From where the character starts, by at most the catch-up step a frame,
  // then exact: every frame of the drive is driven.
  const float step = 0.2f * 0.1f * 0.375f + 1e-6f;
  int exact = 0;
  for (size_t i = 0; i < t.values.size(); ++i) {
    if (i > 0) {
      EXPECT_LE(std::abs(t.values[i][2] - t.values[i - 1][2]), step) << "frame " << i;
    }
    if (t.values[i][2] == 0.3f) {
      ++exact;
    } else {
      EXPECT_EQ(exact, 0) << "frame " << i << " left the driven value";
    }
  }
  EXPECT_GE(exact, 15);
}

TEST_F(EngineTest, BadRequestsGetTheirCodesAndLeaveOthersRunning) {
  SessionOptions tokens;
  tokens.client_tokens = true;
  auto good = Create(tokens);
  int64_t q;
  EXPECT_EQ(good->PushTokens({{8, 5}}, false, 100, &q).code(),
            absl::StatusCode::kInvalidArgument);  // K = 8
  EXPECT_EQ(good->PushTokens({{-1, 5}}, false, 100, &q).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(good->PushTokens({{1, 0}}, false, 100, &q).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(good->PushTokens({{1, 60}, {2, 60}}, false, 100, &q).code(),
            absl::StatusCode::kResourceExhausted);
  SessionOptions bad_fps;
  bad_fps.fps = 500;
  EXPECT_EQ(engine_->CreateSession(bad_fps).status().code(), absl::StatusCode::kInvalidArgument);
  SessionOptions bad_frames;
  bad_frames.initial_frames = Eigen::MatrixXf::Zero(3, 2);
  EXPECT_EQ(engine_->CreateSession(bad_frames).status().code(), absl::StatusCode::kInvalidArgument);
  SessionOptions bad_model;
  bad_model.model = "nope";
  EXPECT_EQ(engine_->CreateSession(bad_model).status().code(), absl::StatusCode::kNotFound);
  Create({});
  Create({});
  EXPECT_EQ(engine_->CreateSession({}).status().code(),
            absl::StatusCode::kResourceExhausted);  // max 3
  EXPECT_EQ(engine_->CloseSession("nope").status().code(), absl::StatusCode::kNotFound);
  Taken t = Run(*good, 5);
  EXPECT_EQ(t.seq.size(), 5u) << "a rejected request must not disturb a running session";
  EXPECT_GE(metrics_->Rejected("max_sessions").Value(), 1.0);
}

TEST_F(EngineTest, SessionGaugesCountSessionsByMode) {
  auto gauge = [&](const char* mode) { return metrics_->SessionsActive(mode).Value(); };
  std::shared_ptr<Session> a = Create({});
  SessionOptions tokens;
  tokens.client_tokens = true;
  std::shared_ptr<Session> b = Create(tokens);
  ASSERT_TRUE(a && b);
  EXPECT_EQ(gauge("auto_random"), 1);
  EXPECT_EQ(gauge("tokens"), 1);
  ASSERT_TRUE(engine_->CloseSession(a->id()).ok());
  EXPECT_EQ(gauge("auto_random"), 0);
  EXPECT_EQ(engine_->CloseSession(a->id()).status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(gauge("auto_random"), 0) << "a second close must not count twice";
  EXPECT_EQ(gauge("tokens"), 1);
}

TEST_F(EngineTest, AutoregressiveNeedsAPrior) {
  ASSERT_TRUE(
      PublishVersion(dir_.path(), "noprior", 1, testing_util::MakeTestModel(2, false)).ok());
  ModelManager m(ModelManagerOptions{dir_.path(), {"noprior"}}, nullptr);
  m.LoadNow();
  MotionEngine e(&m, &clock_, nullptr, {});
  SessionOptions o;
  o.source = TokenSourceChoice::kAutoregressive;
  EXPECT_EQ(e.CreateSession(o).status().code(), absl::StatusCode::kFailedPrecondition);
  auto s = Create(o);  // the default model has one
  Taken t = Run(*s, 40);
  EXPECT_EQ(t.seq.size(), 40u);
}

TEST_F(EngineTest, Bf16WeightsServeFramesCloseToFp32) {
  // --weights=bf16: the manager loads every version with bfloat16 step weights
  // (AVX-512 CPUs); sessions with the same seed make nearly the same first frames.
  ModelManager fp32(ModelManagerOptions{dir_.path(), {"face"}}, nullptr);
  ModelManager bf16(ModelManagerOptions{dir_.path(), {"face"}, PackedMlp::Precision::kBf16},
                    nullptr);
  fp32.LoadNow();
  bf16.LoadNow();
  ASSERT_TRUE(fp32.Get("face") && bf16.Get("face"));
  EXPECT_EQ(fp32.Get("face")->model->policy()->precision(), PackedMlp::Precision::kFp32);
  EXPECT_EQ(bf16.Get("face")->model->policy()->precision(),
            PackedMlp::CpuHasAvx512() ? PackedMlp::Precision::kBf16 : PackedMlp::Precision::kFp32);
  const Taken a = UnpacedFrames(&fp32, 7, 1), b = UnpacedFrames(&bf16, 7, 1);
  ASSERT_EQ(a.values.size(), 1u);
  const double diff = MaxDiff(a, b);
  EXPECT_LT(diff, 0.05) << "one step with bf16 weights stays near the fp32 step";
}

TEST_F(EngineTest, Int16ServesFramesCloseToFp32) {
  // --weights=int16: every version loads with the fixed-point step (AVX2
  // CPUs); sessions with the same seed make nearly the same frames.
  ModelManager fp32(ModelManagerOptions{dir_.path(), {"face"}}, nullptr);
  ModelManager q(ModelManagerOptions{dir_.path(), {"face"}, PackedMlp::Precision::kInt16}, nullptr);
  fp32.LoadNow();
  q.LoadNow();
  ASSERT_TRUE(fp32.Get("face") && q.Get("face"));
  EXPECT_EQ(q.Get("face")->model->policy()->precision(),
            PackedMlp::CpuHasAvx2() ? PackedMlp::Precision::kInt16 : PackedMlp::Precision::kFp32);
  const Taken a = UnpacedFrames(&fp32, 7, 30), b = UnpacedFrames(&q, 7, 30);
  ASSERT_EQ(a.values.size(), 30u);
  ASSERT_EQ(b.values.size(), 30u);
  EXPECT_LT(MaxDiff(a, b), 0.05) << "30 int16 steps stay near the fp32 ones";
}

TEST_F(EngineTest, TheKernelOptionPicksTheStepsKernelWithTheSameFrames) {
  // --kernel: every version loads with the asked kernel; sessions with the
  // same seed make the same frames (up to float summation order).
  ModelManagerOptions eo{dir_.path(), {"face"}};
  eo.kernel = PackedMlp::Kernel::kEigen;
  ModelManager eigen(eo, nullptr), fast(ModelManagerOptions{dir_.path(), {"face"}}, nullptr);
  eigen.LoadNow();
  fast.LoadNow();
  ASSERT_TRUE(eigen.Get("face") && fast.Get("face"));
  EXPECT_EQ(eigen.Get("face")->model->policy()->kernel(), PackedMlp::Kernel::kEigen);
  EXPECT_EQ(fast.Get("face")->model->policy()->kernel(),
            PackedMlp::CpuHasAvx512() ? PackedMlp::Kernel::kAvx512
            : PackedMlp::CpuHasAvx2() ? PackedMlp::Kernel::kAvx2
                                      : PackedMlp::Kernel::kEigen);
  const Taken a = UnpacedFrames(&eigen, 9, 4), b = UnpacedFrames(&fast, 9, 4);
  ASSERT_GT(a.values.size(), 1u);
  const double diff = MaxDiff(a, b);
  double moved = 0;
  for (size_t i = 1; i < a.values.size(); ++i)
    moved += (a.values[i] - a.values[i - 1]).cwiseAbs().sum();
  EXPECT_LT(diff, 1e-4) << "the same frames from either kernel";
  EXPECT_GT(moved, 0) << "frames that change, so the comparison means something";
}

TEST_F(EngineTest, AWindowRankLoadsEveryVersionLowRankOrFailsNamingTheRange) {
  // --window_rank=face:6: the manager loads that model with a low-rank
  // window (the others exact) and its sessions stream frames; a rank a model
  // cannot use fails its load with the error naming the range (the test
  // model: 16 window inputs, 16 hidden units, so ranks 1..7), and nothing is
  // served from it.
  ASSERT_TRUE(PublishVersion(dir_.path(), "other", 1, testing_util::MakeTestModel(2, true)).ok());
  ModelManagerOptions lo{dir_.path(), {"face", "other"}};
  lo.low_rank["face"].window = 6;
  ModelManager low(lo, nullptr);
  low.LoadNow();
  ASSERT_TRUE(low.Get("face") && low.Get("other"));
  EXPECT_EQ(low.Get("face")->model->policy()->window_rank(), 6);
  EXPECT_EQ(low.Get("other")->model->policy()->window_rank(), 0) << "a model not named is exact";
  EXPECT_GT(low.Get("face")->model->policy()->window_residual(), 0.0);
  const Taken a = UnpacedFrames(models_.get(), 9, 4), b = UnpacedFrames(&low, 9, 4);
  ASSERT_EQ(a.values.size(), b.values.size());
  ASSERT_GT(b.values.size(), 1u);
  for (const Eigen::VectorXf& v : b.values) EXPECT_TRUE(v.allFinite());
  EXPECT_GT(MaxDiff(a, b), 0) << "an approximation of the window term, not the exact step";

  ModelManagerOptions bad{dir_.path(), {"face"}};
  bad.low_rank[""].window = 8;
  ModelManager refused(bad, nullptr);
  const std::vector<ReloadResult> r = refused.LoadNow();
  ASSERT_EQ(r.size(), 1u);
  EXPECT_EQ(r[0].outcome, ReloadOutcome::kFailed);
  EXPECT_NE(r[0].Describe().find("window rank 8 is out of range: 0 (exact) or 1..7"),
            std::string::npos)
      << r[0].Describe();
  EXPECT_EQ(refused.Get("face"), nullptr);
}

TEST(ParseLowRanks, BareRanksApplyToTheModelsAFlagDoesNotName) {
  absl::StatusOr<std::map<std::string, PolicyLowRank>> r = ParseLowRanks("face:64,body:128", "96");
  ASSERT_TRUE(r.ok()) << r.status();
  ModelManagerOptions o;
  o.low_rank = *r;
  EXPECT_EQ(o.LowRankFor("face").window, 64);
  EXPECT_EQ(o.LowRankFor("face").hidden, 96) << "the bare hidden rank reaches a model named only "
                                                "by --window_rank";
  EXPECT_EQ(o.LowRankFor("body").window, 128);
  EXPECT_EQ(o.LowRankFor("body").hidden, 96);
  EXPECT_EQ(o.LowRankFor("head").window, 0);
  EXPECT_EQ(o.LowRankFor("head").hidden, 96);
  r = ParseLowRanks("32,face:64", "face:0");
  ASSERT_TRUE(r.ok()) << r.status();
  o.low_rank = *r;
  EXPECT_EQ(o.LowRankFor("face").window, 64);
  EXPECT_EQ(o.LowRankFor("face").hidden, 0);
  EXPECT_EQ(o.LowRankFor("body").window, 32);
  r = ParseLowRanks("0", "0");
  ASSERT_TRUE(r.ok());
  o.low_rank = *r;
  EXPECT_EQ(o.LowRankFor("face").window, 0);
  EXPECT_EQ(o.LowRankFor("face").hidden, 0);
  for (const char* bad : {"face:", "x", "-1", ":3", "face:1.5"}) {
    r = ParseLowRanks(bad, "0");
    ASSERT_FALSE(r.ok()) << bad;
    EXPECT_NE(r.status().message().find(absl::StrCat("--window_rank=", bad, ": '")),
              std::string::npos)
        << r.status();
  }
  r = ParseLowRanks("0", "body:-2");
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("--hidden_rank=body:-2: 'body:-2' is not R or MODEL:R"),
            std::string::npos)
      << r.status();
}

// A face with a head model: the stream's head channels come from it, batched
// with the other sessions' heads; the face channels are the face policy's,
// frame for frame the same as without one. A reload onto a version with a
// head model gives a running session head motion at its next token.
TEST_F(EngineTest, AFaceWithAHeadModelStreamsTheHeadModelsMotion) {
  const Checkpoint head = testing_util::MakeTestHeadModel(5);
  ASSERT_TRUE(
      PublishVersion(dir_.path(), "plain", 1, testing_util::MakeTestFaceWithHead(1, nullptr)).ok());
  ASSERT_TRUE(
      PublishVersion(dir_.path(), "headed", 1, testing_util::MakeTestFaceWithHead(1, &head)).ok());
  ModelManager models(ModelManagerOptions{dir_.path(), {"plain", "headed"}}, nullptr);
  models.LoadNow();
  ASSERT_NE(models.Get("headed")->model->head(), nullptr);
  MotionEngine e(&models, &clock_, nullptr, {});
  SessionOptions o;
  o.seed = 11;
  o.unpaced = true;
  o.model = "plain";
  std::shared_ptr<Session> plain = *e.CreateSession(o);
  o.model = "headed";
  std::shared_ptr<Session> headed = *e.CreateSession(o), other = *e.CreateSession(o);
  o.seed = 12;
  std::shared_ptr<Session> third = *e.CreateSession(o);
  Taken a, b;
  for (int i = 0; i < 80; ++i) {
    e.Tick();
    Taken ta = Take(*plain), tb = Take(*headed);
    a.values.insert(a.values.end(), ta.values.begin(), ta.values.end());
    b.values.insert(b.values.end(), tb.values.begin(), tb.values.end());
    Take(*other);
    Take(*third);
  }
  ASSERT_GE(a.values.size(), 60u);
  ASSERT_EQ(a.values.size(), b.values.size());
  const OutputStats& hs = *models.Get("headed")->model->head()->output_stats();
  double head_moved = 0, head_differs = 0;
  for (size_t t = 0; t < a.values.size(); ++t) {
    // (Batches of 1 and 3 may round differently in the last bits.)
    EXPECT_LT((a.values[t].head(4) - b.values[t].head(4)).cwiseAbs().maxCoeff(), 1e-5)
        << "face channels, frame " << t;
    head_differs += (a.values[t].tail(3) - b.values[t].tail(3)).norm();
    if (t > 0) head_moved += (b.values[t].tail(3) - b.values[t - 1].tail(3)).norm();
    for (int i = 0; i < 3; ++i) {
      EXPECT_GE(b.values[t][4 + i], hs.lo[i]);
      EXPECT_LE(b.values[t][4 + i], hs.hi[i]);
    }
  }
  EXPECT_GT(head_differs, 0) << "the head channels are the head model's";
  EXPECT_GT(head_moved, 0);
  // Hot reload: "plain" v2 carries a head model; the running session moves
  // to it at a token boundary and its head channels follow the head model.
  ASSERT_TRUE(
      PublishVersion(dir_.path(), "plain", 2, testing_util::MakeTestFaceWithHead(1, &head)).ok());
  models.LoadNow();
  ASSERT_NE(models.Get("plain")->model->head(), nullptr);
  Taken after;
  for (int i = 0; i < 60; ++i) {
    e.Tick();
    Taken t = Take(*plain);
    for (size_t k = 0; k < t.values.size(); ++k) {
      after.values.push_back(t.values[k]);
      after.version.push_back(t.version[k]);
      after.seq.push_back(t.seq[k]);
    }
    Take(*headed);
    Take(*other);
    Take(*third);
  }
  ASSERT_FALSE(after.version.empty());
  EXPECT_EQ(after.version.back(), 2);
  for (size_t i = 1; i < after.seq.size(); ++i) ASSERT_EQ(after.seq[i], after.seq[i - 1] + 1);
  size_t first_v2 = 0;
  while (after.version[first_v2] != 2) ++first_v2;
  double moved_v2 = 0;
  for (size_t t = first_v2 + 1; t < after.values.size(); ++t)
    moved_v2 += (after.values[t].tail(3) - after.values[t - 1].tail(3)).norm();
  EXPECT_GT(moved_v2, 0) << "head motion after the switch";
}

TEST_F(EngineTest, SameSeedFramesAndTokensGiveTheSameFrames) {
  SessionOptions o;
  o.seed = 42;
  auto a = Create(o);
  auto b = Create(o);
  Taken ta = Run(*a, 1), tb;
  // a and b are stepped in the same ticks; take b's frame too.
  tb = Take(*b);
  for (int i = 0; i < 30; ++i) {
    engine_->Tick();
    clock_.Advance(absl::Nanoseconds(33333334));
  }
  Taken ra = Take(*a), rb = Take(*b);
  ASSERT_EQ(ra.values.size(), rb.values.size());
  for (size_t i = 0; i < ra.values.size(); ++i) EXPECT_EQ(ra.values[i], rb.values[i]);
  EXPECT_EQ(ra.token, rb.token);
}

TEST_F(EngineTest, ResumeFromInitialFramesContinuesWithoutAJump) {
  SessionOptions o;
  o.seed = 7;
  auto a = Create(o);
  Taken ta = Run(*a, 60);
  // The client moves: a new session from the last frames it received.
  SessionOptions r = o;
  const int W = 4;
  r.initial_frames.resize(4, W);
  for (int i = 0; i < W; ++i) r.initial_frames.col(i) = ta.values[ta.values.size() - W + i];
  r.first_sequence = ta.seq.back() + 1;
  auto b = Create(r);
  Taken tb = Take(*b);
  engine_->CloseSession(a->id()).IgnoreError();
  tb = Run(*b, 3);
  ASSERT_FALSE(tb.seq.empty());
  EXPECT_EQ(tb.seq.front(), ta.seq.back() + 1);
  EXPECT_NEAR(tb.time.front(), ta.time.back() + 1.0 / 30, 1e-9);
  // The first resumed frame is one bounded step (0.2 normalised x std 0.1 = 0.02 raw per channel)
  // away.
  const float jump = (tb.values.front() - ta.values.back()).cwiseAbs().maxCoeff();
  EXPECT_LE(jump, 0.02f + 1e-5f);
}

TEST_F(EngineTest, HotReloadMovesSessionsAtATokenBoundaryWithoutGaps) {
  SessionOptions o;
  o.clip_frames = 10;
  auto s = Create(o);
  SessionOptions pinned = o;
  pinned.pin_version = true;
  auto p = Create(pinned);
  Taken before = Run(*s, 15);
  Take(*p);
  ASSERT_TRUE(PublishVersion(dir_.path(), "face", 2, testing_util::MakeTestModel(9, true)).ok());
  auto results = models_->LoadNow();
  ASSERT_EQ(results[0].outcome, ReloadOutcome::kLoaded);
  EXPECT_EQ(models_->Get("face")->version, 2);
  Taken after = Run(*s, 20);
  std::vector<uint64_t> seq = before.seq;
  seq.insert(seq.end(), after.seq.begin(), after.seq.end());
  for (size_t i = 1; i < seq.size(); ++i) ASSERT_EQ(seq[i], seq[i - 1] + 1) << "gap at " << i;
  // Frames 15..19 finish the current token on v1; frame 20 starts a token on v2.
  std::vector<int64_t> v = after.version;
  EXPECT_EQ(v[0], 1);
  EXPECT_EQ(v[4], 1);
  EXPECT_EQ(v[5], 2);
  EXPECT_EQ(v.back(), 2);
  Taken pt = Take(*p);
  for (int64_t ver : pt.version) EXPECT_EQ(ver, 1) << "a pinned session stays on its version";
}

TEST_F(EngineTest, CorruptVersionIsRejectedAndTheNextGoodOneLoads) {
  auto s = Create({});
  Run(*s, 3);
  ASSERT_TRUE(PublishVersion(dir_.path(), "face", 2, testing_util::MakeTestModel(3)).ok());
  const std::string p2 = VersionPath(dir_.path(), "face", 2) + "/model.ckpt";
  absl::StatusOr<std::string> bytes = ReadFile(p2);
  ASSERT_TRUE(WriteFileSynced(p2, bytes->substr(0, bytes->size() - 10)).ok());
  auto r = models_->LoadNow();
  EXPECT_EQ(r[0].outcome, ReloadOutcome::kFailed);
  EXPECT_NE(r[0].status.message().find("truncated"), std::string::npos) << r[0].status;
  EXPECT_EQ(models_->Get("face")->version, 1);
  EXPECT_EQ(metrics_->Reloads("face", "failed").Value(), 1.0);
  EXPECT_EQ(models_->LoadNow()[0].outcome, ReloadOutcome::kUnchanged)
      << "a failed version is not retried";
  Taken t = Run(*s, 3);
  EXPECT_EQ(t.seq.size(), 3u);
  // A checkpoint without a policy (a VQ-VAE stage) is refused too.
  Checkpoint vq_only = testing_util::MakeTestModel(4);
  for (auto it = vq_only.config.begin(); it != vq_only.config.end();) {
    it = it->first.rfind("policy.", 0) == 0 ? vq_only.config.erase(it) : std::next(it);
  }
  ASSERT_TRUE(PublishVersion(dir_.path(), "face", 3, vq_only).ok());
  EXPECT_NE(models_->LoadNow()[0].Describe().find("no low-level policy"), std::string::npos);
  ASSERT_TRUE(PublishVersion(dir_.path(), "face", 4, testing_util::MakeTestModel(5)).ok());
  EXPECT_EQ(models_->LoadNow()[0].outcome, ReloadOutcome::kLoaded);
  EXPECT_EQ(models_->Get("face")->version, 4);
}

TEST_F(EngineTest, SessionsOfModelsWithDifferentShapesShareATick) {
  // Regression: one inference workspace shared by a 4- and a 9-channel model
  // corrupted memory (the server crashed streaming body after face).
  ASSERT_TRUE(
      PublishVersion(dir_.path(), "wide", 1, testing_util::MakeTestModel(3, false, 8, 9)).ok());
  ModelManager m(ModelManagerOptions{dir_.path(), {"face", "wide"}}, nullptr);
  m.LoadNow();
  MotionEngine e(&m, &clock_, nullptr, {});
  SessionOptions a, b;
  a.model = "face";
  b.model = "wide";
  auto sa = *e.CreateSession(a);
  auto sb = *e.CreateSession(b);
  for (int i = 0; i < 20; ++i) {
    EXPECT_EQ(e.Tick(), 2);
    Taken ta = Take(*sa), tb = Take(*sb);
    ASSERT_EQ(ta.values.size(), 1u);
    ASSERT_EQ(tb.values.size(), 1u);
    EXPECT_EQ(ta.values[0].size(), 4);
    EXPECT_EQ(tb.values[0].size(), 9);
    EXPECT_TRUE(ta.values[0].allFinite() && tb.values[0].allFinite());
    clock_.Advance(absl::Nanoseconds(33333334));
  }
}

TEST_F(EngineTest, IdleAndSlowSessionsAreClosed) {
  auto idle = Create({});
  clock_.Advance(absl::Seconds(31));
  engine_->Reap();
  EXPECT_EQ(engine_->Find(idle->id()), nullptr);
  EXPECT_TRUE(idle->closed());
  // A subscribed session whose reader never drains: the outbox fills and
  // after 7 s it is closed as a slow client.
  struct NullSink : FrameSink {
    void OnSessionReady(Session*) override {}
    void OnReplaced(Session*) override {}
  } sink;
  auto slow = Create({});
  ASSERT_TRUE(slow->Attach(&sink, clock_.Now()));
  for (int i = 0; i < 30 * 9; ++i) {
    engine_->Tick();
    engine_->Reap();
    clock_.Advance(absl::Nanoseconds(33333334));
  }
  EXPECT_EQ(engine_->Find(slow->id()), nullptr);
  absl::Status st;
  {
    absl::MutexLock l(&slow->mu());
    while (slow->HasFramesLocked()) {
      undriven::v1::FrameChunk ch;
      slow->TakeFramesLocked(100, &ch);
    }
    ASSERT_TRUE(slow->DrainedLocked(&st));
  }
  EXPECT_EQ(st.code(), absl::StatusCode::kResourceExhausted) << st;
  slow->Detach(&sink, clock_.Now());
  EXPECT_EQ(engine_->num_sessions(), 0);
}

// A session nobody subscribes to fills its outbox and waits: it is idle, not
// a slow reader, so it lasts the idle timeout (30 s), not the stall timeout
// (7 s; it closed after 7-9 s before).
TEST_F(EngineTest, AnUnsubscribedSessionLastsTheIdleTimeoutNotTheStallTimeout) {
  auto s = Create({});
  for (int i = 0; i < 30 * 20; ++i) {  // 20 s of ticks: the 16-frame outbox fills at once
    engine_->Tick();
    engine_->Reap();
    clock_.Advance(absl::Nanoseconds(33333334));
  }
  EXPECT_NE(engine_->Find(s->id()), nullptr) << "closed before its idle timeout";
  EXPECT_FALSE(s->closed());
  for (int i = 0; i < 30 * 11; ++i) {
    engine_->Tick();
    engine_->Reap();
    clock_.Advance(absl::Nanoseconds(33333334));
  }
  EXPECT_EQ(engine_->Find(s->id()), nullptr);
  absl::Status st;
  {
    absl::MutexLock l(&s->mu());
    while (s->HasFramesLocked()) {
      undriven::v1::FrameChunk ch;
      s->TakeFramesLocked(100, &ch);
    }
    ASSERT_TRUE(s->DrainedLocked(&st));
  }
  EXPECT_EQ(st.code(), absl::StatusCode::kDeadlineExceeded) << st;
  EXPECT_NE(st.message().find("idle without a subscriber"), std::string::npos) << st;
}

}  // namespace
}  // namespace undriven
