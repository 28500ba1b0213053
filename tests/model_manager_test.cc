// The model manager (loading, the loader thread, the quality gate, files on
// disk) and the frame outbox, without gRPC.
#include "server/model_manager.h"

#include <cmath>
#include <filesystem>
#include <map>
#include <string>

#include "absl/strings/str_cat.h"
#include "engine/checkpoint/model_dir.h"
#include "engine/policy/heldout_score.h"
#include "engine/util/file.h"
#include "gtest/gtest.h"
#include "prometheus/registry.h"
#include "server/frame_outbox.h"
#include "server/metrics.h"
#include "test_model.h"
#include "test_util.h"

namespace undriven {
namespace {

TEST(FrameOutbox, RingKeepsOrderAcrossWrapsAndSplitsChunksByVersion) {
  FrameOutbox box(/*dim=*/2, /*capacity=*/4, /*fps=*/10);
  EXPECT_TRUE(box.empty());
  v1::FrameChunk ch;
  uint64_t next = 100;
  // Three rounds of 3 frames through a 4-frame ring: indices wrap.
  for (int round = 0; round < 3; ++round) {
    for (int i = 0; i < 3; ++i, ++next) {
      box.Push(Eigen::Vector2f(static_cast<float>(next), -1.0f), next, static_cast<int>(next % 7),
               1);
    }
    EXPECT_EQ(box.size(), 3);
    ch.Clear();
    ASSERT_EQ(box.TakeInto(10, &ch), 3);
    EXPECT_EQ(ch.first_sequence(), next - 3);
    ASSERT_EQ(ch.values_size(), 6);
    for (int i = 0; i < 3; ++i) {
      EXPECT_EQ(ch.values(2 * i), static_cast<float>(next - 3 + i));
      EXPECT_DOUBLE_EQ(ch.time_codes(i), static_cast<double>(next - 3 + i) / 10);
      EXPECT_EQ(ch.tokens(i), static_cast<int>((next - 3 + i) % 7));
    }
  }
  // A version change ends a chunk; `max` bounds it.
  for (int i = 0; i < 4; ++i) box.Push(Eigen::Vector2f::Zero(), next + i, 0, i < 1 ? 1 : 2);
  EXPECT_TRUE(box.full());
  ch.Clear();
  EXPECT_EQ(box.TakeInto(10, &ch), 1);
  EXPECT_EQ(ch.model_version(), 1);
  ch.Clear();
  EXPECT_EQ(box.TakeInto(2, &ch), 2);
  EXPECT_EQ(ch.model_version(), 2);
  EXPECT_EQ(ch.first_sequence(), next + 1);
  ch.Clear();
  EXPECT_EQ(box.TakeInto(10, &ch), 1);
  EXPECT_TRUE(box.empty());
  EXPECT_EQ(box.TakeInto(10, &ch), 0);
}

// A model root and a manager whose loader thread runs, with a swap listener
// that can hold the loader inside its pass (to queue requests meanwhile).
class ModelManagerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_TRUE(PublishVersion(dir_.path(), "face", 1, testing_util::MakeTestModel(1, true)).ok());
    models_ = std::make_unique<ModelManager>(ModelManagerOptions{dir_.path(), {"face"}}, nullptr);
    models_->AddSwapListener([this](const ServableModel& m) {
      absl::MutexLock l(&mu_);
      swaps_.push_back(m.version);
      mu_.Await(absl::Condition(
          +[](bool* hold) { return !*hold; }, &hold_));
    });
    ASSERT_EQ(models_->LoadNow()[0].outcome, ReloadOutcome::kLoaded);
  }
  void Hold(bool h) {
    absl::MutexLock l(&mu_);
    hold_ = h;
  }
  void AwaitSwaps(size_t n) {
    absl::MutexLock l(&mu_);
    auto enough = [&]() ABSL_SHARED_LOCKS_REQUIRED(mu_) { return swaps_.size() >= n; };
    mu_.Await(absl::Condition(&enough));
  }
  // Requests a reload; the results arrive in `out` (count in `done`).
  void Request(std::vector<ReloadResult>* out) {
    models_->RequestReload("face", [this, out](std::vector<ReloadResult> r) {
      absl::MutexLock l(&mu_);
      *out = std::move(r);
      ++done_;
    });
  }
  void AwaitDone(int n) {
    absl::MutexLock l(&mu_);
    auto enough = [&]() ABSL_SHARED_LOCKS_REQUIRED(mu_) { return done_ >= n; };
    mu_.Await(absl::Condition(&enough));
  }

  testing_util::TempDir dir_;
  std::unique_ptr<ModelManager> models_;
  absl::Mutex mu_;
  std::vector<int64_t> swaps_ ABSL_GUARDED_BY(mu_);
  bool hold_ ABSL_GUARDED_BY(mu_) = false;
  int done_ ABSL_GUARDED_BY(mu_) = 0;
};

TEST_F(ModelManagerTest, ReloadRunsOnTheLoaderAndTellsListeners) {
  models_->Start(absl::ZeroDuration());  // loads only when asked
  EXPECT_EQ(models_->Reload("face")[0].outcome, ReloadOutcome::kUnchanged);
  ASSERT_TRUE(PublishVersion(dir_.path(), "face", 2, testing_util::MakeTestModel(2, true)).ok());
  std::vector<ReloadResult> r = models_->Reload("");
  ASSERT_EQ(r.size(), 1u);
  EXPECT_EQ(r[0].model, "face");
  EXPECT_EQ(r[0].outcome, ReloadOutcome::kLoaded);
  EXPECT_EQ(r[0].version, 2);
  EXPECT_EQ(r[0].Describe(), "loaded");
  EXPECT_EQ(models_->Get("face")->version, 2);
  absl::MutexLock l(&mu_);
  EXPECT_EQ(swaps_, (std::vector<int64_t>{1, 2}));
}

TEST_F(ModelManagerTest, RequestsThatArriveDuringAPassShareTheNextOne) {
  models_->Start(absl::ZeroDuration());
  ASSERT_TRUE(PublishVersion(dir_.path(), "face", 2, testing_util::MakeTestModel(2, true)).ok());
  Hold(true);
  std::vector<ReloadResult> first, second, third;
  Request(&first);
  AwaitSwaps(2);  // the loader is inside its pass, loading version 2
  ASSERT_TRUE(PublishVersion(dir_.path(), "face", 3, testing_util::MakeTestModel(3, true)).ok());
  Request(&second);
  Request(&third);
  Hold(false);
  AwaitDone(3);
  EXPECT_EQ(first[0].version, 2);
  EXPECT_EQ(second[0].outcome, ReloadOutcome::kLoaded);
  EXPECT_EQ(second[0].version, 3);
  EXPECT_EQ(third[0].version, 3) << "both waiting requests got the one pass that loaded version 3";
  absl::MutexLock l(&mu_);
  EXPECT_EQ(swaps_, (std::vector<int64_t>{1, 2, 3})) << "version 3 was loaded once";
}

TEST_F(ModelManagerTest, StopAnswersWaitingRequests) {
  models_->Start(absl::ZeroDuration());
  ASSERT_TRUE(PublishVersion(dir_.path(), "face", 2, testing_util::MakeTestModel(2, true)).ok());
  Hold(true);
  std::vector<ReloadResult> first, waiting;
  Request(&first);
  AwaitSwaps(2);
  Request(&waiting);
  models_->RequestStop();  // while the loader is still inside its pass
  Hold(false);
  models_->Stop();
  AwaitDone(2);
  ASSERT_EQ(waiting.size(), 1u);
  EXPECT_EQ(waiting[0].outcome, ReloadOutcome::kFailed);
  EXPECT_EQ(waiting[0].status.code(), absl::StatusCode::kCancelled);
  // After Stop a request runs in the caller's thread.
  EXPECT_EQ(models_->Reload("face")[0].outcome, ReloadOutcome::kUnchanged);
}

TEST_F(ModelManagerTest, PeriodicPassesPickUpNewVersions) {
  models_->Start(absl::Milliseconds(10));
  ASSERT_TRUE(PublishVersion(dir_.path(), "face", 2, testing_util::MakeTestModel(2, true)).ok());
  AwaitSwaps(2);
  EXPECT_EQ(models_->Get("face")->version, 2);
}

Checkpoint Scored(uint64_t seed, double score) {
  Checkpoint c = testing_util::MakeTestModel(seed, true);
  HeldOutScore h;
  h.fd5 = score;
  RecordHeldOutScore(h, &c);
  return c;
}

TEST(ModelManagerQuality, OnlyVersionsThatScoreNoWorseGoLive) {
  testing_util::TempDir dir;
  prometheus::Registry registry;
  ServerMetrics metrics(&registry);
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 1, Scored(1, 3.0)).ok());
  ModelManager m(ModelManagerOptions{dir.path(), {"face"}, PackedMlp::Precision::kFp32, 0.25},
                 &metrics);
  ASSERT_EQ(m.LoadNow()[0].outcome, ReloadOutcome::kLoaded);
  EXPECT_EQ(*m.Get("face")->heldout_score, 3.0);
  // A broken training run: far worse on held-out data. Not served, counted, not retried.
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 2, Scored(2, 2300)).ok());
  ReloadResult r = m.LoadNow()[0];
  EXPECT_EQ(r.outcome, ReloadOutcome::kRejected);
  EXPECT_NE(r.Describe().find("rejected: held-out score 2300 is worse than version 1's 3"),
            std::string::npos)
      << r.Describe();
  EXPECT_EQ(m.Get("face")->version, 1);
  EXPECT_EQ(metrics.Reloads("face", "rejected_quality").Value(), 1.0);
  EXPECT_EQ(m.LoadNow()[0].outcome, ReloadOutcome::kUnchanged);
  // Slightly worse (within the margin) is served.
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 3, Scored(3, 3.6)).ok());
  EXPECT_EQ(m.LoadNow()[0].outcome, ReloadOutcome::kLoaded);
  EXPECT_EQ(m.Get("face")->version, 3);
  // An admin can force the rejected kind through.
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 4, Scored(4, 99)).ok());
  EXPECT_EQ(m.Reload("face")[0].outcome, ReloadOutcome::kRejected);
  EXPECT_EQ(m.Reload("face", /*force=*/true)[0].outcome, ReloadOutcome::kLoaded);
  EXPECT_EQ(m.Get("face")->version, 4);
  // The bar stays the best version served (3.0), not the forced one (99).
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 5, Scored(5, 50)).ok());
  r = m.LoadNow()[0];
  EXPECT_EQ(r.outcome, ReloadOutcome::kRejected);
  EXPECT_NE(r.Describe().find("worse than version 1's 3 (the best served)"), std::string::npos)
      << r.Describe();
  // No score, no service: missing, not a number, not finite, negative.
  int64_t v = 6;
  for (const char* bad : {"", "abc", "nan", "inf", "-1e308"}) {
    Checkpoint c = Scored(v, 3.0);
    if (*bad) {
      c.config["eval.heldout.score"] = bad;
    } else {
      c.config.erase("eval.heldout.score");
    }
    ASSERT_TRUE(PublishVersion(dir.path(), "face", v, c).ok());
    r = m.LoadNow()[0];
    EXPECT_EQ(r.outcome, ReloadOutcome::kRejected) << "score '" << bad << "'";
    EXPECT_NE(r.Describe().find("no valid held-out score"), std::string::npos) << r.Describe();
    EXPECT_EQ(m.Get("face")->version, 4);
    ++v;
  }
  // After all that, a good version still goes live.
  ASSERT_TRUE(PublishVersion(dir.path(), "face", v, Scored(v, 2.9)).ok());
  EXPECT_EQ(m.LoadNow()[0].outcome, ReloadOutcome::kLoaded);
  EXPECT_EQ(m.Get("face")->version, v);
}

TEST(ModelManagerQuality, AServingVersionWithoutAScoreIsComparedByTheNextOnesTrainer) {
  testing_util::TempDir dir;
  Checkpoint unscored = testing_util::MakeTestModel(1, true);
  unscored.config.erase("eval.heldout.score");
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 1, unscored).ok());
  ModelManager m(ModelManagerOptions{dir.path(), {"face"}}, nullptr);
  ASSERT_EQ(m.LoadNow()[0].outcome, ReloadOutcome::kLoaded);
  EXPECT_FALSE(m.Get("face")->heldout_score.has_value());
  Checkpoint worse = Scored(2, 50);
  worse.config["eval.base.version"] = "1";
  worse.config["eval.base.heldout_score"] = "3";
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 2, worse).ok());
  EXPECT_EQ(m.LoadNow()[0].outcome, ReloadOutcome::kRejected);
  // A scored version with nothing to compare against is served.
  Checkpoint other_base = Scored(3, 50);
  other_base.config["eval.base.version"] = "7";
  other_base.config["eval.base.heldout_score"] = "3";
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 3, other_base).ok());
  EXPECT_EQ(m.LoadNow()[0].outcome, ReloadOutcome::kLoaded);
}

TEST(ModelManagerFiles, AFailedVersionIsRetriedOnceItsFileChanges) {
  testing_util::TempDir dir;
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 1, testing_util::MakeTestModel(1)).ok());
  ModelManager m(ModelManagerOptions{dir.path(), {"face"}}, nullptr);
  m.LoadNow();
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 2, testing_util::MakeTestModel(2)).ok());
  const std::string p2 = VersionPath(dir.path(), "face", 2) + "/model.ckpt";
  absl::StatusOr<std::string> good = ReadFile(p2);
  ASSERT_TRUE(good.ok());
  ASSERT_TRUE(
      WriteFileSynced(p2, good->substr(0, good->size() / 2)).ok());  // a copy still in progress
  EXPECT_EQ(m.LoadNow()[0].outcome, ReloadOutcome::kFailed);
  EXPECT_EQ(m.LoadNow()[0].outcome, ReloadOutcome::kUnchanged)
      << "the same bad file is not read again";
  ASSERT_TRUE(WriteFileSynced(p2, *good).ok());  // the copy finished
  EXPECT_EQ(m.LoadNow()[0].outcome, ReloadOutcome::kLoaded);
  EXPECT_EQ(m.Get("face")->version, 2);
}

TEST(ModelManagerFiles, StalePublishFoldersAreRemoved) {
  testing_util::TempDir dir;
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 1, testing_util::MakeTestModel(1)).ok());
  namespace fs = std::filesystem;
  const fs::path old_tmp = fs::path(dir.path()) / "face" / ".tmp-2-4242";
  const fs::path new_tmp = fs::path(dir.path()) / "face" / ".tmp-3-4243";
  fs::create_directories(old_tmp);
  fs::create_directories(new_tmp);
  testing_util::WriteText((old_tmp / "model.ckpt").string(), "partial");
  fs::last_write_time(old_tmp, fs::file_time_type::clock::now() - std::chrono::hours(2));
  ModelManager m(ModelManagerOptions{dir.path(), {"face"}}, nullptr);
  m.LoadNow();
  EXPECT_FALSE(fs::exists(old_tmp)) << "a trainer's leftover from two hours ago";
  EXPECT_TRUE(fs::exists(new_tmp)) << "a publish that may still be running";
  EXPECT_EQ(m.Get("face")->version, 1);
}

}  // namespace
}  // namespace undriven
