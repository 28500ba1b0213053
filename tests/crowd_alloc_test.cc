// A crowd's tick allocates nothing once warm: malloc is interposed and
// counted while the engine steps a crowd (token choice, the batched step on
// two stepping threads, the output stage, the tick block) and the ticks are
// packed into CrowdFrames as the stream reactor packs them (float and
// 16-bit; the second crowd's face has a head-pose model), on a fake clock —
// with the fp32 step and random tokens, and with the int16 step
// (--weights=int16) and autoregressive tokens (the token prior's draws).
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <memory>
#include <vector>

#include "engine/checkpoint/model_dir.h"
#include "gtest/gtest.h"
#include "malloc_counter.h"
#include "prometheus/registry.h"
#include "server/metrics.h"
#include "server/motion_engine.h"
#include "test_model.h"
#include "test_util.h"

namespace undriven {
namespace {

void ExpectNoAllocationsAfterWarmUp(PackedMlp::Precision weights, TokenSourceChoice source) {
  testing_util::TempDir dir;
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 1, testing_util::MakeTestModel(1, true)).ok());
  // The second crowd's face has a head-pose model: its heads step too.
  const Checkpoint head = testing_util::MakeTestHeadModel(5);
  ASSERT_TRUE(
      PublishVersion(dir.path(), "headed", 1, testing_util::MakeTestFaceWithHead(1, &head)).ok());
  ModelManager models(ModelManagerOptions{dir.path(), {"face", "headed"}, weights}, nullptr);
  models.LoadNow();
  ASSERT_TRUE(models.Get("face"));
  ASSERT_EQ(models.Get("face")->model->policy()->precision(), weights);
  FakeClock clock;
  EngineOptions o;
  o.step_threads = 2;
  o.parallel_min_batch = 64;
  prometheus::Registry registry;
  ServerMetrics metrics(&registry);
  MotionEngine engine(&models, &clock, &metrics, o);
  std::shared_ptr<Crowd> crowds[2];
  for (int q = 0; q < 2; ++q) {
    CrowdOptions co;
    co.count = 700;  // several step chunks, split over both threads
    co.quantized = q == 1;
    co.max_characters_per_message = 300;
    co.defaults.source = source;
    co.defaults.model = q == 1 ? "headed" : "face";
    absl::StatusOr<std::shared_ptr<Crowd>> c = engine.CreateCrowd(co);
    ASSERT_TRUE(c.ok()) << c.status();
    crowds[q] = *c;
  }
  v1::CrowdFrames msg[2];
  auto tick = [&] {
    const int n = engine.Tick();
    for (int q = 0; q < 2; ++q) {
      absl::MutexLock l(&crowds[q]->mu());
      while (crowds[q]->HasFramesLocked()) {
        msg[q].Clear();  // keeps its capacity, as the reactor's message does
        crowds[q]->TakeLocked(&msg[q]);
      }
    }
    clock.Advance(absl::Nanoseconds(std::ceil(1e9 / 30)));
    return n;
  };
  // Warm up: buffers reach their size — the helper thread's too, so until it
  // has stepped many chunks (it steps those the engine thread has not claimed
  // when it wakes).
  for (int i = 0; i < 60 || (metrics.helper_frames().Value() < 20 * 1400 && i < 2000); ++i)
    ASSERT_EQ(tick(), 1400);
  ASSERT_GE(metrics.helper_frames().Value(), 20 * 1400) << "the helper thread hardly stepped";
  const double helped_before = metrics.helper_frames().Value();
  // The counter sees what the engine would allocate (new goes through malloc).
  g_mallocs = 0;
  g_counting = true;
  auto probe = std::make_unique<std::vector<float>>(100);
  g_counting = false;
  ASSERT_GE(g_mallocs.load(), 1) << "malloc is not interposed: the test would count nothing";
  probe.reset();
  g_mallocs = 0;
  g_counting = true;
  int frames = 0;
  for (int i = 0; i < 100; ++i) frames += tick();
  g_counting = false;
  EXPECT_EQ(frames, 140000);
  EXPECT_GT(metrics.helper_frames().Value(), helped_before)
      << "the helper thread stepped nothing while allocations were counted";
  EXPECT_EQ(g_mallocs.load(), 0) << "allocations in 100 ticks of two 700-character crowds";
}

TEST(CrowdTick, AllocatesNothingAfterWarmUp) {
  UNDRIVEN_NEED_MALLOC_COUNT();
  ExpectNoAllocationsAfterWarmUp(PackedMlp::Precision::kFp32, TokenSourceChoice::kRandom);
}

TEST(CrowdTick, AllocatesNothingAfterWarmUpWithTheInt16StepAndArTokens) {
  UNDRIVEN_NEED_MALLOC_COUNT();
  if (!PackedMlp::CpuHasAvx2()) GTEST_SKIP() << "int16 needs the AVX2 kernel";
  ExpectNoAllocationsAfterWarmUp(PackedMlp::Precision::kInt16, TokenSourceChoice::kAutoregressive);
}

// Sessions of two models, made one of each in turn, are due in that order:
// the tick groups them by model (for one batch each) in buffers it keeps —
// std::stable_sort allocated a buffer for that every tick.
TEST(CrowdTick, InterleavedSessionsOfTwoModelsAllocateNothingAfterWarmUp) {
  UNDRIVEN_NEED_MALLOC_COUNT();
  testing_util::TempDir dir;
  ASSERT_TRUE(PublishVersion(dir.path(), "a", 1, testing_util::MakeTestModel(1, true)).ok());
  ASSERT_TRUE(PublishVersion(dir.path(), "b", 1, testing_util::MakeTestModel(2, true)).ok());
  ModelManager models(ModelManagerOptions{dir.path(), {"a", "b"}}, nullptr);
  models.LoadNow();
  ASSERT_TRUE(models.Get("a") && models.Get("b"));
  FakeClock clock;
  EngineOptions o;
  o.step_threads = 1;
  MotionEngine engine(&models, &clock, nullptr, o);
  std::vector<std::shared_ptr<Session>> sessions;
  for (int i = 0; i < 16; ++i) {
    SessionOptions so;
    so.model = i % 2 == 0 ? "a" : "b";
    so.seed = static_cast<uint64_t>(i + 1);
    absl::StatusOr<std::shared_ptr<Session>> s = engine.CreateSession(so);
    ASSERT_TRUE(s.ok()) << s.status();
    sessions.push_back(*s);
  }
  v1::FrameChunk chunk;
  auto tick = [&] {
    const int n = engine.Tick();
    for (const std::shared_ptr<Session>& s : sessions) {
      absl::MutexLock l(&s->mu());
      while (s->HasFramesLocked()) {
        chunk.Clear();
        s->TakeFramesLocked(100, &chunk);
      }
    }
    clock.Advance(absl::Nanoseconds(std::ceil(1e9 / 30)));
    return n;
  };
  for (int i = 0; i < 60; ++i) ASSERT_EQ(tick(), 16);
  g_mallocs = 0;
  g_counting = true;
  int frames = 0;
  for (int i = 0; i < 100; ++i) frames += tick();
  g_counting = false;
  EXPECT_EQ(frames, 1600);
  EXPECT_EQ(g_mallocs.load(), 0) << "allocations in 100 ticks of 16 interleaved sessions";
}

}  // namespace
}  // namespace undriven
