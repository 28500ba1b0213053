// Crowds: many characters over one stream. The engine with a fake clock
// (per-character continuity, same frames as a lone session, tokens by index,
// resume of one character, reload at each character's own token boundary,
// limits, closing, stalls, two stepping threads), then the service over
// loopback with the client library (packed and 16-bit streams, pushes by
// index, bad requests, a subscriber that vanishes).
#include <chrono>
#include <cmath>
#include <thread>

#include "client/client.h"
#include "engine/checkpoint/model_dir.h"
#include "gtest/gtest.h"
#include "prometheus/registry.h"
#include "server/motion_engine.h"
#include "server/server.h"
#include "test_model.h"
#include "test_server.h"
#include "test_util.h"

namespace undriven {
namespace {

// One tick as a stream reactor would send it, decoded.
struct Tick {
  uint64_t tick = 0;
  std::vector<Eigen::VectorXf> values;  // per character
  std::vector<int> tokens;
  std::vector<int64_t> versions;
};

// Drains every committed tick of `c`, checking each message continues the
// last (character order, whole ticks).
std::vector<Tick> Drain(Crowd& c) {
  std::vector<Tick> out;
  absl::MutexLock l(&c.mu());
  v1::CrowdFrames f;
  while (c.HasFramesLocked()) {
    Tick t;
    bool done = false;
    uint32_t next = 0;
    while (!done) {
      f.Clear();
      done = c.TakeLocked(&f);
      EXPECT_EQ(f.first_character(), next);
      next += f.characters();
      t.tick = f.tick();
      const int d = c.dim();
      for (uint32_t i = 0; i < f.characters(); ++i) {
        t.values.push_back(Eigen::Map<const Eigen::VectorXf>(f.values().data() + i * d, d));
        t.tokens.push_back(f.tokens(static_cast<int>(i)));
        t.versions.push_back(f.model_versions(static_cast<int>(i)));
      }
    }
    EXPECT_EQ(static_cast<int>(t.values.size()), c.count());
    out.push_back(std::move(t));
  }
  return out;
}

class CrowdEngineTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_TRUE(PublishVersion(dir_.path(), "face", 1, testing_util::MakeTestModel(1, true)).ok());
    metrics_ = std::make_unique<ServerMetrics>(&registry_);
    models_ =
        std::make_unique<ModelManager>(ModelManagerOptions{dir_.path(), {"face"}}, metrics_.get());
    models_->LoadNow();
    engine_ = MakeEngine(1);
  }
  std::unique_ptr<MotionEngine> MakeEngine(int step_threads, int max_crowd_characters = 64) {
    EngineOptions o;
    o.max_sessions = 4;
    o.max_crowd_characters = max_crowd_characters;
    o.crowd_ring_ticks = 4;
    o.step_threads = step_threads;
    o.parallel_min_batch = 2;
    return std::make_unique<MotionEngine>(models_.get(), &clock_, metrics_.get(), o);
  }
  std::shared_ptr<Crowd> MakeCrowd(CrowdOptions o, MotionEngine* engine = nullptr) {
    absl::StatusOr<std::shared_ptr<Crowd>> c = (engine ? engine : engine_.get())->CreateCrowd(o);
    EXPECT_TRUE(c.ok()) << c.status();
    return c.ok() ? *c : nullptr;
  }
  // `frames` frame periods at 30 fps; drains `c` after each.
  std::vector<Tick> Run(Crowd& c, int frames, MotionEngine* engine = nullptr,
                        Session* single = nullptr,
                        std::vector<Eigen::VectorXf>* single_out = nullptr) {
    std::vector<Tick> all;
    for (int i = 0; i < frames; ++i) {
      (engine ? engine : engine_.get())->Tick();
      for (Tick& t : Drain(c)) all.push_back(std::move(t));
      if (single) {
        absl::MutexLock l(&single->mu());
        v1::FrameChunk ch;
        while (single->HasFramesLocked()) {
          ch.Clear();
          const int n = single->TakeFramesLocked(100, &ch);
          const int d = ch.values_size() / n;
          for (int k = 0; k < n; ++k)
            single_out->push_back(Eigen::Map<const Eigen::VectorXf>(ch.values().data() + k * d, d));
        }
      }
      clock_.Advance(absl::Nanoseconds(std::ceil(1e9 / 30)));
    }
    return all;
  }

  testing_util::TempDir dir_;
  FakeClock clock_;
  prometheus::Registry registry_;
  std::unique_ptr<ServerMetrics> metrics_;
  std::unique_ptr<ModelManager> models_;
  std::unique_ptr<MotionEngine> engine_;
};

TEST_F(CrowdEngineTest, EveryCharacterOncePerTickTicksWithoutGaps) {
  CrowdOptions o;
  o.count = 5;
  o.defaults.seed = 11;
  o.max_characters_per_message = 2;  // three messages a tick
  CrowdCharacterOptions resumed;
  resumed.index = 2;
  resumed.first_sequence = 100;
  o.characters.push_back(resumed);
  auto c = MakeCrowd(o);
  ASSERT_TRUE(c);
  EXPECT_EQ(engine_->num_crowd_characters(), 5);
  EXPECT_EQ(c->header().count(), 5u);
  EXPECT_EQ(c->header().first_sequences(2), 100u);
  EXPECT_EQ(c->header().first_sequences(1), 0u);
  EXPECT_EQ(c->header().stream().dim(), c->dim());
  std::vector<Tick> ticks = Run(*c, 12);
  ASSERT_EQ(ticks.size(), 12u);
  for (size_t t = 0; t < ticks.size(); ++t) EXPECT_EQ(ticks[t].tick, t);
  // Characters are seeded apart: their motions differ.
  EXPECT_GT((ticks[11].values[0] - ticks[11].values[1]).norm(), 1e-4);
  EXPECT_EQ(c->frames_generated(), 60u);
}

TEST_F(CrowdEngineTest, ACharacterMakesTheFramesOfASessionWithItsSettings) {
  // Each character is a session inside: same seed and options, same frames.
  CrowdOptions o;
  o.count = 3;
  CrowdCharacterOptions own;
  own.index = 1;
  own.seed = 77;
  o.characters.push_back(own);
  SessionOptions so;
  so.seed = 77;
  auto single = engine_->CreateSession(so);
  ASSERT_TRUE(single.ok());
  auto c = MakeCrowd(o);
  std::vector<Eigen::VectorXf> lone;
  std::vector<Tick> ticks = Run(*c, 30, nullptr, single->get(), &lone);
  ASSERT_EQ(lone.size(), ticks.size());
  for (size_t t = 0; t < ticks.size(); ++t)
    ASSERT_TRUE(ticks[t].values[1].isApprox(lone[t], 1e-6f)) << "tick " << t;
}

TEST_F(CrowdEngineTest, TokensAreAddressedByIndex) {
  CrowdOptions o;
  o.count = 3;
  o.defaults.client_tokens = true;
  auto c = MakeCrowd(o);
  int64_t queued = 0;
  ASSERT_TRUE(c->member(1)->PushTokens({{5, 8}, {2, 4}}, false, 100, &queued).ok());
  EXPECT_EQ(queued, 12);
  std::vector<Tick> ticks = Run(*c, 14);
  for (int t = 0; t < 8; ++t) EXPECT_EQ(ticks[t].tokens[1], 5) << t;
  for (int t = 8; t < 12; ++t) EXPECT_EQ(ticks[t].tokens[1], 2) << t;
  // The others were pushed nothing: their random fallback, not character 1's tokens.
  int same = 0;
  for (int t = 0; t < 12; ++t) same += ticks[t].tokens[0] == ticks[t].tokens[1];
  EXPECT_LT(same, 12);
}

TEST_F(CrowdEngineTest, EachCharacterPlaysItsOwnLabel) {
  Checkpoint c = testing_util::MakeTestModel(1, true);
  testing_util::AddTestLabels(&c);
  ASSERT_TRUE(PublishVersion(dir_.path(), "face", 2, c).ok());
  models_->LoadNow();
  CrowdOptions o;
  o.count = 3;
  o.defaults.source = TokenSourceChoice::kClips;
  o.defaults.style = "tired";  // the crowd's: bow/tired (1, 2) and wave/tired (7)
  CrowdCharacterOptions bow;
  bow.index = 0;
  bow.action = "bow";
  bow.style = "tired";
  CrowdCharacterOptions happy;
  happy.index = 1;
  happy.style = "happy";
  o.characters = {bow, happy};
  auto crowd = MakeCrowd(o);
  ASSERT_NE(crowd, nullptr);
  std::vector<Tick> ticks = Run(*crowd, 40);
  ASSERT_EQ(ticks.size(), 40u);
  for (const Tick& t : ticks) {
    EXPECT_TRUE(t.tokens[0] == 1 || t.tokens[0] == 2) << t.tokens[0];
    EXPECT_TRUE(t.tokens[1] == 5 || t.tokens[1] == 6) << t.tokens[1];
    EXPECT_TRUE(t.tokens[2] == 1 || t.tokens[2] == 2 || t.tokens[2] == 7) << t.tokens[2];
  }
  // An unknown label on one character is refused naming it.
  CrowdCharacterOptions kick;
  kick.index = 2;
  kick.action = "kick";
  o.characters = {kick};
  absl::StatusOr<std::shared_ptr<Crowd>> bad = engine_->CreateCrowd(o);
  ASSERT_FALSE(bad.ok());
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(bad.status().message().find("character 2"), std::string::npos) << bad.status();
}

TEST_F(CrowdEngineTest, OneCharacterResumesFromItsLastFrames) {
  SessionOptions so;
  so.seed = 5;
  auto a = engine_->CreateSession(so);
  ASSERT_TRUE(a.ok());
  std::vector<Eigen::VectorXf> before;
  CrowdOptions none;
  none.count = 1;
  auto warm = MakeCrowd(none);
  Run(*warm, 40, nullptr, a->get(), &before);
  ASSERT_EQ(before.size(), 40u);
  ASSERT_TRUE(engine_->CloseCrowd(warm->id()).ok());
  // Character 3 of a new crowd takes over where the session stopped.
  CrowdOptions o;
  o.count = 4;
  CrowdCharacterOptions r;
  r.index = 3;
  r.seed = 5;
  r.first_sequence = 40;
  r.initial_frames.resize(before[0].size(), 4);
  for (int i = 0; i < 4; ++i) r.initial_frames.col(i) = before[before.size() - 4 + i];
  o.characters.push_back(r);
  auto c = MakeCrowd(o);
  EXPECT_EQ(c->header().first_sequences(3), 40u);
  std::vector<Tick> ticks = Run(*c, 3);
  ASSERT_FALSE(ticks.empty());
  // One bounded step from the last frame it had (test model: 0.02 raw per channel).
  EXPECT_LE((ticks[0].values[3] - before.back()).cwiseAbs().maxCoeff(), 0.02f + 1e-5f);
}

TEST_F(CrowdEngineTest, AReloadMovesEachCharacterAtItsOwnTokenBoundary) {
  CrowdOptions o;
  o.count = 2;
  o.defaults.client_tokens = true;
  auto c = MakeCrowd(o);
  int64_t q;
  ASSERT_TRUE(c->member(0)->PushTokens({{1, 10}, {2, 10}, {3, 10}}, false, 100, &q).ok());
  ASSERT_TRUE(c->member(1)->PushTokens({{1, 7}, {2, 7}, {3, 7}, {4, 7}}, false, 100, &q).ok());
  std::vector<Tick> ticks = Run(*c, 12);
  ASSERT_TRUE(PublishVersion(dir_.path(), "face", 2, testing_util::MakeTestModel(9, true)).ok());
  ASSERT_EQ(models_->LoadNow()[0].outcome, ReloadOutcome::kLoaded);
  for (Tick& t : Run(*c, 18)) ticks.push_back(std::move(t));
  ASSERT_EQ(ticks.size(), 30u);
  for (size_t t = 0; t < ticks.size(); ++t) ASSERT_EQ(ticks[t].tick, t) << "gap";
  // Character 0's tokens change at 10, 20; character 1's at 7, 14, 21.
  EXPECT_EQ(ticks[19].versions[0], 1);
  EXPECT_EQ(ticks[20].versions[0], 2);
  EXPECT_EQ(ticks[13].versions[1], 1);
  EXPECT_EQ(ticks[14].versions[1], 2);
}

TEST_F(CrowdEngineTest, LimitsAndBadOverridesAreRefusedNamingTheProblem) {
  CrowdOptions big;
  big.count = 65;
  absl::StatusOr<std::shared_ptr<Crowd>> c = engine_->CreateCrowd(big);
  EXPECT_EQ(c.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(c.status().message().find("--max_crowd_characters"), std::string::npos);
  CrowdOptions half;
  half.count = 40;
  auto first = MakeCrowd(half);
  c = engine_->CreateCrowd(half);
  EXPECT_EQ(c.status().code(), absl::StatusCode::kResourceExhausted) << c.status();
  CrowdOptions twice;
  twice.count = 3;
  twice.characters.resize(2);
  twice.characters[0].index = 1;
  twice.characters[1].index = 1;
  c = engine_->CreateCrowd(twice);
  EXPECT_EQ(c.status().code(), absl::StatusCode::kInvalidArgument);
  CrowdOptions ar;
  ar.count = 2;
  ar.characters.resize(1);
  ar.characters[0].index = 1;
  ar.characters[0].initial_frames = Eigen::MatrixXf::Constant(3, 1, 0.5f);  // dim is 4
  c = engine_->CreateCrowd(ar);
  EXPECT_EQ(c.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(c.status().message().find("character 1"), std::string::npos) << c.status();
  // What was working still works; closing frees every character.
  EXPECT_EQ(engine_->num_crowd_characters(), 40);
  Run(*first, 2);
  ASSERT_TRUE(engine_->CloseCrowd(first->id()).ok());
  EXPECT_EQ(engine_->num_crowd_characters(), 0);
  EXPECT_EQ(engine_->FindCrowd(first->id()), nullptr);
  EXPECT_TRUE(first->closed());
  EXPECT_TRUE(first->member(0)->closed());
  EXPECT_EQ(engine_->CloseCrowd(first->id()).status().code(), absl::StatusCode::kNotFound);
}

TEST_F(CrowdEngineTest, CrowdsOnTheirOwnPhasesStepInOneTickAPeriod) {
  // Crowd b is made 18 ms after a: each ticks on its own phase. From b's
  // first tick on, a tick that steps one steps both (one batch a period, not
  // one per crowd), a's frames made at most one period early, both gap-free.
  const absl::Duration period = absl::Nanoseconds(std::ceil(1e9 / 30));
  CrowdOptions o;
  o.count = 3;
  auto a = MakeCrowd(o);
  ASSERT_TRUE(a);
  const absl::Time start = clock_.Now();
  EXPECT_EQ(engine_->Tick(), 3);  // a's frame 0
  clock_.Advance(absl::Milliseconds(18));
  o.defaults.seed = 2;
  auto b = MakeCrowd(o);
  ASSERT_TRUE(b);
  std::vector<Tick> ta, tb;
  for (int i = 0; i < 40; ++i) {
    const int made = engine_->Tick();
    EXPECT_TRUE(made == 0 || made == 6) << "tick " << i << " stepped " << made << " characters";
    for (Tick& t : Drain(*a)) ta.push_back(std::move(t));
    for (Tick& t : Drain(*b)) tb.push_back(std::move(t));
    // a's frame k is due at start + k periods: made no more than one early.
    const double periods = absl::FDivDuration(clock_.Now() - start, period);
    EXPECT_LE(static_cast<double>(ta.size()), std::floor(periods) + 2.0) << "tick " << i;
    clock_.Advance(absl::Milliseconds(5));
  }
  // The last tick at 213 ms: every frame due by then is made (a's at 0, 33,
  // ... 200 ms; b's at 18, 51, ... 185 ms).
  EXPECT_GE(ta.size(), 7u);
  EXPECT_GE(tb.size(), 6u);
  for (size_t t = 0; t < ta.size(); ++t) EXPECT_EQ(ta[t].tick, t);
  for (size_t t = 0; t < tb.size(); ++t) EXPECT_EQ(tb[t].tick, t);
}

TEST_F(CrowdEngineTest, AReaderThatStopsStallsTheCrowdUntilItIsClosed) {
  CrowdOptions o;
  o.count = 2;
  auto c = MakeCrowd(o);
  struct NullSink : CrowdSink {
    void OnCrowdReady(Crowd*) override {}
    void OnReplaced(Crowd*) override {}
  } sink;
  ASSERT_TRUE(c->Attach(&sink, clock_.Now(), 0, 2));
  // The subscriber does not drain: the ring (4 ticks) fills, then the crowd is not stepped.
  for (int i = 0; i < 10; ++i) {
    engine_->Tick();
    clock_.Advance(absl::Nanoseconds(std::ceil(1e9 / 30)));
  }
  EXPECT_EQ(c->frames_generated(), 8u);
  clock_.Advance(absl::Seconds(10));
  engine_->Tick();
  engine_->Reap();
  EXPECT_TRUE(c->closed());
  EXPECT_EQ(engine_->FindCrowd(c->id()), nullptr);
  // What was buffered is still delivered, then the status names the stall.
  EXPECT_EQ(Drain(*c).size(), 4u);
  c->Detach(&sink, clock_.Now());
  absl::Status st;
  absl::MutexLock l(&c->mu());
  ASSERT_TRUE(c->DrainedLocked(&st));
  EXPECT_EQ(st.code(), absl::StatusCode::kResourceExhausted);
}

// With no subscriber at all a full ring is idleness: the crowd lasts the idle
// timeout (30 s), not the stall timeout.
TEST_F(CrowdEngineTest, AnUnsubscribedCrowdLastsTheIdleTimeout) {
  CrowdOptions o;
  o.count = 2;
  auto c = MakeCrowd(o);
  for (int i = 0; i < 30 * 20; ++i) {
    engine_->Tick();
    engine_->Reap();
    clock_.Advance(absl::Nanoseconds(std::ceil(1e9 / 30)));
  }
  EXPECT_FALSE(c->closed()) << "closed before its idle timeout";
  clock_.Advance(absl::Seconds(11));
  engine_->Tick();
  engine_->Reap();
  EXPECT_TRUE(c->closed());
  Drain(*c);
  absl::Status st;
  absl::MutexLock l(&c->mu());
  ASSERT_TRUE(c->DrainedLocked(&st));
  EXPECT_EQ(st.code(), absl::StatusCode::kDeadlineExceeded) << st;
}

TEST_F(CrowdEngineTest, TwoSteppingThreadsMakeTheSameFramesAsOne) {
  // The two threads claim the batch's chunks as they get to them: whichever
  // steps a character, its frames are the one-thread engine's. Ticks go on
  // until each thread has stepped some (the helper claims what the engine
  // thread has not reached when it wakes, and on a busy machine either may
  // get every chunk of a tick; 2,048 characters are 16 chunks).
  constexpr int kCount = 2048;
  std::unique_ptr<MotionEngine> one = MakeEngine(1, kCount), two = MakeEngine(2, kCount);
  CrowdOptions o;
  o.count = kCount;
  o.defaults.seed = 3;
  auto a = MakeCrowd(o, one.get());
  auto b = MakeCrowd(o, two.get());
  ASSERT_TRUE(a && b);
  int t = 0;
  auto both_stepped = [&] {
    const double helped = metrics_->helper_frames().Value();
    return helped > 0 && helped < static_cast<double>(t) * kCount;
  };
  for (; t < 20 || (!both_stepped() && t < 400); ++t) {
    ASSERT_EQ(one->Tick(), kCount);
    ASSERT_EQ(two->Tick(), kCount);
    std::vector<Tick> ta = Drain(*a), tb = Drain(*b);
    ASSERT_EQ(ta.size(), 1u);
    ASSERT_EQ(tb.size(), 1u);
    ASSERT_EQ(ta[0].tick, static_cast<uint64_t>(t));
    ASSERT_EQ(tb[0].tick, static_cast<uint64_t>(t));
    for (int i = 0; i < kCount; ++i)
      ASSERT_TRUE(ta[0].values[i].isApprox(tb[0].values[i])) << "tick " << t << " character " << i;
    clock_.Advance(absl::Nanoseconds(std::ceil(1e9 / 30)));
  }
  const double helped = metrics_->helper_frames().Value();
  EXPECT_GT(helped, 0) << "the helper thread stepped nothing in " << t << " ticks";
  EXPECT_LT(helped, static_cast<double>(t) * kCount)
      << "the engine thread stepped nothing in " << t << " ticks";
}

TEST(CrowdQuantization, CodesStayWithinHalfAStep) {
  const float lo = -0.25f, scale = 1.5f / 65535;
  for (float v : {-0.25f, 0.0f, 0.1234567f, 1.2499f, 1.25f, -3.0f, 7.0f}) {
    const float back = DequantizeValue(QuantizeValue(v, lo, scale), lo, scale);
    const float clamped = std::min(std::max(v, lo), lo + 65535 * scale);
    EXPECT_LE(std::abs(back - clamped), scale / 2 + 1e-7f) << v;
  }
  EXPECT_EQ(QuantizeValue(0.7f, 0.7f, 0.0f), 0);  // a constant channel
  EXPECT_EQ(DequantizeValue(0, 0.7f, 0.0f), 0.7f);
}

class CrowdServiceTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_TRUE(PublishVersion(dir_.path(), "face", 1, testing_util::MakeTestModel(1, true)).ok());
    ServerOptions o = testing_util::LoopbackServerOptions(dir_.path());
    o.engine.max_crowd_characters = 2000;
    o.service.limits.max_crowd_characters = 2000;
    o.engine.step_threads = 2;
    server_ = std::make_unique<UndrivenServer>(o);
    absl::StatusOr<int> port = server_->Start();
    ASSERT_TRUE(port.ok()) << port.status();
    client_ = std::make_unique<MotionClient>(
        grpc::CreateChannel(absl::StrCat("127.0.0.1:", *port), grpc::InsecureChannelCredentials()));
  }
  void TearDown() override { server_->Shutdown(absl::ZeroDuration()); }

  v1::CreateCrowdRequest Request(int count, v1::Mode mode = v1::MODE_AUTO_RANDOM) {
    v1::CreateCrowdRequest r;
    r.set_count(static_cast<uint32_t>(count));
    r.mutable_defaults()->set_mode(mode);
    r.mutable_defaults()->set_fps(60);
    r.mutable_defaults()->set_seed(4);
    return r;
  }

  struct Received {
    v1::CrowdHeader header;
    int ticks = 0;
    uint64_t first_tick = 0;
    std::vector<std::vector<float>> last;  // per tick: every character's values
    std::vector<std::vector<int>> tokens;
    absl::Status status, decode = absl::OkStatus();
    bool in_order = true;
  };
  // Reads `ticks` whole ticks of characters [from, from + characters)
  // (characters 0: to the last), or of `set` when it is not empty.
  Received Read(const std::string& id, int ticks, uint32_t from = 0, uint32_t characters = 0,
                const std::vector<uint32_t>& set = {}) {
    Received r;
    uint64_t tick = 0;
    bool first = true;
    std::vector<uint32_t> expect = set;  // a tick's characters, in order
    size_t pos = 0;
    std::vector<float> values, all;
    std::vector<int> toks;
    r.status = client_->SubscribeCrowd(
        id,
        [&](const v1::CrowdHeader& h) {
          r.header = h;
          const uint32_t end = characters ? from + characters : h.count();
          for (uint32_t c = from; set.empty() && c < end; ++c) expect.push_back(c);
        },
        [&](const v1::CrowdFrames& f) {
          absl::Status s = DecodeCrowdFrames(r.header, f, &values);
          if (!s.ok()) r.decode = s;
          if (first) r.first_tick = tick = f.tick();  // a later subscriber starts where it is
          first = false;
          // A range's messages name no characters; a set's name each one.
          const int named = set.empty() ? 0 : static_cast<int>(f.characters());
          r.in_order &= f.tick() == tick && f.character_indices_size() == named;
          for (uint32_t i = 0; i < f.characters(); ++i) {
            const uint32_t c =
                named ? f.character_indices(static_cast<int>(i)) : f.first_character() + i;
            r.in_order &= pos + i < expect.size() && c == expect[pos + i];
          }
          all.insert(all.end(), values.begin(), values.end());
          toks.insert(toks.end(), f.tokens().begin(), f.tokens().end());
          pos += f.characters();
          if (pos >= expect.size()) {
            r.last.push_back(all);
            r.tokens.push_back(toks);
            all.clear();
            toks.clear();
            pos = 0;
            ++tick;
            ++r.ticks;
          }
          return r.ticks < ticks;
        },
        from, characters, set);
    return r;
  }

  testing_util::TempDir dir_;
  std::unique_ptr<UndrivenServer> server_;
  std::unique_ptr<MotionClient> client_;
};

TEST_F(CrowdServiceTest, APackedStreamCarriesEveryCharacterEveryTick) {
  v1::CreateCrowdRequest req = Request(1000);
  req.set_max_characters_per_message(300);
  absl::StatusOr<v1::CreateCrowdResponse> c = client_->CreateCrowd(req);
  ASSERT_TRUE(c.ok()) << c.status();
  Received r = Read(c->crowd_id(), 20);
  EXPECT_EQ(r.status.code(), absl::StatusCode::kCancelled);  // we stopped reading
  ASSERT_TRUE(r.decode.ok()) << r.decode;
  EXPECT_TRUE(r.in_order);
  EXPECT_EQ(r.ticks, 20);
  EXPECT_EQ(r.header.count(), 1000u);
  EXPECT_EQ(r.last[0].size(), 1000u * r.header.stream().dim());
  // A new subscriber picks the crowd up where it is (ticks go on, no restart).
  Received again = Read(c->crowd_id(), 3);
  EXPECT_TRUE(again.in_order);  // from a tick's first character, whole ticks
  EXPECT_EQ(again.ticks, 3);
  absl::StatusOr<uint64_t> n = client_->CloseCrowd(c->crowd_id());
  ASSERT_TRUE(n.ok());
  EXPECT_GE(*n, 23000u);
  EXPECT_EQ(client_->CloseCrowd(c->crowd_id()).status().code(), absl::StatusCode::kNotFound);
}

// A subscriber that needs some of the characters (those in view) gets just
// those, every tick, in order; another range is a new subscription.
TEST_F(CrowdServiceTest, ASubscriberGetsJustTheCharactersItAsksFor) {
  v1::CreateCrowdRequest req = Request(100, v1::MODE_TOKENS);
  req.set_max_characters_per_message(16);
  absl::StatusOr<v1::CreateCrowdResponse> c = client_->CreateCrowd(req);
  ASSERT_TRUE(c.ok()) << c.status();
  v1::PushCrowdTokensRequest push;
  push.set_crowd_id(c->crowd_id());
  for (int i : {40, 75}) {
    v1::CharacterTokens* p = push.add_pushes();
    p->set_character(static_cast<uint32_t>(i));
    v1::TokenSegment* s = p->add_segments();
    s->set_token(i == 40 ? 3 : 5);
    s->set_frames(10000);
  }
  ASSERT_TRUE(client_->PushCrowdTokens(push).ok());
  const int d = c->header().stream().dim();
  Received r = Read(c->crowd_id(), 6, 40, 36);  // characters 40..75, three messages a tick
  ASSERT_TRUE(r.decode.ok()) << r.decode;
  EXPECT_TRUE(r.in_order);
  ASSERT_EQ(r.ticks, 6);
  for (size_t t = 0; t < r.last.size(); ++t) {
    EXPECT_EQ(r.last[t].size(), 36u * d);
    ASSERT_EQ(r.tokens[t].size(), 36u);
  }
  // The pushed tokens play once the token in progress (<= 20 frames) ends.
  Received later = Read(c->crowd_id(), 30, 40, 36);
  ASSERT_EQ(later.ticks, 30);
  EXPECT_EQ(later.tokens.back().front(), 3);  // character 40
  EXPECT_EQ(later.tokens.back().back(), 5);   // character 75
  // To the last character when no count is given; then all of them again.
  Received tail = Read(c->crowd_id(), 3, 90);
  EXPECT_TRUE(tail.in_order);
  EXPECT_EQ(tail.ticks, 3);
  EXPECT_EQ(tail.last[0].size(), 10u * d);
  Received all = Read(c->crowd_id(), 2);
  EXPECT_TRUE(all.in_order);
  EXPECT_EQ(all.last[0].size(), 100u * d);
  // A range outside the crowd is refused, naming it.
  Received past = Read(c->crowd_id(), 1, 100);
  EXPECT_EQ(past.status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(past.status.message().find("first_character 100 is past the crowd's 100 characters"),
            std::string::npos)
      << past.status;
  Received over = Read(c->crowd_id(), 1, 95, 10);
  EXPECT_EQ(over.status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(over.status.message().find("first_character + characters = 105"), std::string::npos)
      << over.status;
  EXPECT_TRUE(client_->CloseCrowd(c->crowd_id()).ok());
}

// Characters wherever their indices fall (the ones in view): each tick
// carries exactly those, named, with the values a whole-crowd subscriber
// gets for them; a bad set is refused naming the problem and leaves the
// crowd streaming.
TEST_F(CrowdServiceTest, ASubscriberNamesTheCharactersItShows) {
  for (v1::CrowdEncoding enc : {v1::CROWD_ENCODING_FLOAT, v1::CROWD_ENCODING_UINT16}) {
    SCOPED_TRACE(enc);
    // Two crowds alike (same seed; tokens held: deterministic).
    v1::CreateCrowdRequest req = Request(100, v1::MODE_TOKENS);
    req.mutable_defaults()->set_fallback_mode(v1::MODE_TOKENS);
    req.set_encoding(enc);
    req.set_max_characters_per_message(2);  // a set spans messages
    absl::StatusOr<v1::CreateCrowdResponse> whole = client_->CreateCrowd(req);
    absl::StatusOr<v1::CreateCrowdResponse> some = client_->CreateCrowd(req);
    ASSERT_TRUE(whole.ok() && some.ok());
    const std::vector<uint32_t> set = {3, 40, 41, 57, 99};
    Received a = Read(whole->crowd_id(), 4);
    Received b = Read(some->crowd_id(), 4, 0, 0, set);
    ASSERT_TRUE(b.decode.ok()) << b.decode;
    EXPECT_TRUE(b.in_order);
    ASSERT_EQ(b.ticks, 4);
    ASSERT_EQ(a.first_tick, b.first_tick);  // both from their buffered start
    const size_t d = static_cast<size_t>(a.header.stream().dim());
    for (size_t t = 0; t < b.last.size(); ++t) {
      ASSERT_EQ(b.last[t].size(), set.size() * d);
      for (size_t k = 0; k < set.size(); ++k) {
        for (size_t j = 0; j < d; ++j) {
          ASSERT_EQ(b.last[t][k * d + j], a.last[t][set[k] * d + j]) << t << " " << k;
        }
      }
    }
    // Out of order, repeated, past the crowd, mixed with a range: refused.
    struct Bad {
      std::vector<uint32_t> set;
      uint32_t from;
      const char* says;
    };
    for (const Bad& bad : {Bad{{40, 3}, 0, "character_indices[1] = 3 after 40"},
                           Bad{{3, 3}, 0, "strictly ascending"},
                           Bad{{3, 100}, 0, "character_indices[1] = 100 is past the crowd's 100"},
                           Bad{{3}, 5, "exclusive"}}) {
      Received r = Read(some->crowd_id(), 1, bad.from, 0, bad.set);
      EXPECT_EQ(r.status.code(), absl::StatusCode::kInvalidArgument) << bad.says;
      EXPECT_NE(r.status.message().find(bad.says), std::string::npos) << r.status;
    }
    // The crowd streams on for the next subscriber.
    Received again = Read(some->crowd_id(), 2, 0, 0, {0, 99});
    EXPECT_TRUE(again.in_order);
    EXPECT_EQ(again.ticks, 2);
    EXPECT_TRUE(client_->CloseCrowd(whole->crowd_id()).ok());
    EXPECT_TRUE(client_->CloseCrowd(some->crowd_id()).ok());
  }
}

TEST_F(CrowdServiceTest, SixteenBitValuesDecodeWithinTheStatedBound) {
  // Two crowds with the same seed: one float, one uint16; same motion.
  v1::CreateCrowdRequest req = Request(50, v1::MODE_TOKENS);
  req.mutable_defaults()->set_fallback_mode(v1::MODE_TOKENS);  // hold: deterministic
  absl::StatusOr<v1::CreateCrowdResponse> exact = client_->CreateCrowd(req);
  req.set_encoding(v1::CROWD_ENCODING_UINT16);
  absl::StatusOr<v1::CreateCrowdResponse> packed = client_->CreateCrowd(req);
  ASSERT_TRUE(exact.ok() && packed.ok());
  const v1::CrowdHeader& h = packed->header();
  ASSERT_EQ(h.quant_scale_size(), h.stream().dim());
  Received a = Read(exact->crowd_id(), 5), b = Read(packed->crowd_id(), 5);
  ASSERT_TRUE(b.decode.ok()) << b.decode;
  ASSERT_EQ(a.last.size(), b.last.size());
  const int d = h.stream().dim();
  double worst = 0;
  for (size_t t = 0; t < a.last.size(); ++t) {
    for (size_t i = 0; i < a.last[t].size(); ++i) {
      const double err = std::abs(a.last[t][i] - b.last[t][i]);
      EXPECT_LE(err, h.quant_scale(static_cast<int>(i % d)) / 2 + 1e-6) << t << " " << i;
      worst = std::max(worst, err);
    }
  }
  EXPECT_GT(worst, 0);  // it is quantised
}

TEST_F(CrowdServiceTest, PushesByIndexAreCheckedWhole) {
  v1::CreateCrowdRequest req = Request(4, v1::MODE_TOKENS);
  v1::CrowdCharacter* own = req.add_characters();
  own->set_index(3);
  own->set_mode(v1::MODE_AUTO_RANDOM);
  absl::StatusOr<v1::CreateCrowdResponse> c = client_->CreateCrowd(req);
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ(c->header().modes(3), v1::MODE_AUTO_RANDOM);
  EXPECT_EQ(c->header().modes(0), v1::MODE_TOKENS);
  auto push = [&](uint32_t character, int token, int frames) {
    v1::PushCrowdTokensRequest p;
    p.set_crowd_id(c->crowd_id());
    v1::CharacterTokens* ok = p.add_pushes();
    ok->set_character(0);
    auto* s0 = ok->add_segments();
    s0->set_token(6);
    s0->set_frames(500);
    v1::CharacterTokens* t = p.add_pushes();
    t->set_character(character);
    auto* s = t->add_segments();
    s->set_token(token);
    s->set_frames(frames);
    return client_->PushCrowdTokens(p);
  };
  absl::StatusOr<std::vector<int64_t>> r = push(9, 1, 10);
  EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(r.status().message().find("character 9"), std::string::npos) << r.status();
  r = push(1, 99, 10);
  EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
  r = push(3, 1, 10);
  EXPECT_EQ(r.status().code(), absl::StatusCode::kFailedPrecondition) << r.status();
  // None of those queued anything for character 0; a good push does.
  r = push(1, 2, 500);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(*r, (std::vector<int64_t>{500, 500}));
  Received got = Read(c->crowd_id(), 10);
  ASSERT_EQ(got.ticks, 10);
  EXPECT_EQ(got.tokens[9][0], 6);
  EXPECT_EQ(got.tokens[9][1], 2);
  v1::PushCrowdTokensRequest unknown;
  unknown.set_crowd_id("0123456789abcdef0123456789abcdef");
  EXPECT_EQ(client_->PushCrowdTokens(unknown).status().code(), absl::StatusCode::kNotFound);
}

TEST_F(CrowdServiceTest, BadCrowdRequestsNameTheField) {
  v1::CreateCrowdRequest r = Request(0);
  EXPECT_EQ(client_->CreateCrowd(r).status().code(), absl::StatusCode::kInvalidArgument);
  r = Request(3000);
  EXPECT_EQ(client_->CreateCrowd(r).status().code(), absl::StatusCode::kInvalidArgument);
  r = Request(3);
  r.mutable_defaults()->set_unpaced(true);
  absl::Status s = client_->CreateCrowd(r).status();
  EXPECT_NE(s.message().find("unpaced"), std::string::npos) << s;
  r = Request(3);
  r.mutable_defaults()->set_fps(1000);
  s = client_->CreateCrowd(r).status();
  EXPECT_NE(s.message().find("defaults: fps"), std::string::npos) << s;
  r = Request(3);
  r.add_characters()->set_index(3);
  s = client_->CreateCrowd(r).status();
  EXPECT_NE(s.message().find("outside the crowd"), std::string::npos) << s;
  r = Request(3);
  r.add_characters()->add_initial_frames(1.0f);  // not a whole frame
  s = client_->CreateCrowd(r).status();
  EXPECT_NE(s.message().find("characters[0]"), std::string::npos) << s;
  r = Request(3);
  r.set_encoding(static_cast<v1::CrowdEncoding>(7));
  EXPECT_EQ(client_->CreateCrowd(r).status().code(), absl::StatusCode::kInvalidArgument);
  Received nobody = Read("nosuchcrowd", 1);
  EXPECT_EQ(nobody.status.code(), absl::StatusCode::kNotFound);
  // The server still makes crowds.
  EXPECT_TRUE(client_->CreateCrowd(Request(3)).ok());
}

}  // namespace
}  // namespace undriven
