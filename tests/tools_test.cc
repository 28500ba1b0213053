// The trainer and evaluator binaries, end to end on fixture data the test writes.
#include <sys/wait.h>

#include <array>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <string>
#include <utility>

#include "absl/strings/match.h"
#include "absl/strings/str_replace.h"
#include "command_util.h"
#include "engine/checkpoint/checkpoint.h"
#include "engine/checkpoint/model_dir.h"
#include "engine/model/motion_model.h"
#include "gtest/gtest.h"
#include "test_util.h"

namespace undriven {
namespace {

using Result = testing_util::CommandResult;
using testing_util::RunCommand;

class ToolsTest : public ::testing::Test {
 protected:
  void SetUp() override {
    for (int i = 0; i < 6; ++i) {
      testing_util::WriteText(dir_.File("data/face/take" + std::to_string(i) + ".csv"),
                              testing_util::LiveLinkCsv(400 + 37 * i, 60, 60));
    }
    tools_ = UNDRIVEN_TOOLS_DIR;
  }
  std::string Train(const std::string& extra) {
    return tools_ + "/undriven-train vqvae --kind=face --data=" + dir_.File("data") +
           " --out=" + dir_.File("models") +
           " --model=face --latent=4 --codebook=8 --hidden=16 --layers=1 --batch=64 " + extra;
  }
  testing_util::TempDir dir_;
  std::string tools_;
};

TEST_F(ToolsTest, TrainPublishesAVersionAndEvalPrintsTheTable) {
  Result r = RunCommand(Train("--epochs=3"));
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("epoch 3/3"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("frames/s"), std::string::npos);
  EXPECT_NE(r.output.find("eta"), std::string::npos);
  EXPECT_EQ(ListVersions(dir_.File("models"), "face"), (std::vector<int64_t>{1}));
  absl::StatusOr<LoadedCheckpoint> ck = ReadLatestVersion(dir_.File("models"), "face");
  ASSERT_TRUE(ck.ok()) << ck.status();
  EXPECT_EQ(ck->checkpoint.config.at("train.flag.epochs"), "3");
  Result e =
      RunCommand(tools_ + "/undriven-eval --kind=face --data=" + dir_.File("data") +
                 " --model_root=" + dir_.File("models") +
                 " --model=face --seqs=2 --length=200 --pca=2 --clusters=4 --max_clips=2000");
  ASSERT_EQ(e.code, 0) << e.output;
  for (const char* row : {"| GT", "| Training data itself", "| Random-5", "| SRandom-5",
                          "| VQ-VAE reconstruction of the training clips", "| VQ-VAE-F"}) {
    EXPECT_NE(e.output.find(row), std::string::npos) << row << "\n" << e.output;
  }
  EXPECT_EQ(e.output.find("mean part"), std::string::npos) << "the breakdown is opt-in";
  // --breakdown: FD-5's parts per row, and one row per face region.
  Result b = RunCommand(tools_ + "/undriven-eval --kind=face --data=" + dir_.File("data") +
                        " --model_root=" + dir_.File("models") +
                        " --model=face --seqs=2 --length=200 --pca=2 --clusters=4 "
                        "--max_clips=2000 --breakdown");
  ASSERT_EQ(b.code, 0) << b.output;
  for (const char* row : {"| Method | PCA FD-5 | mean part | spread part |", "| Eye (1) |",
                          "| Jaw (1) |", "| Mouth (1) |", "| Head (1) |"}) {
    EXPECT_NE(b.output.find(row), std::string::npos) << row << "\n" << b.output;
  }
}

TEST_F(ToolsTest, SameSeedSameModelAndResumeContinues) {
  ASSERT_EQ(RunCommand(Train("--epochs=2 --seed=5")).code, 0);
  ASSERT_EQ(RunCommand(Train("--epochs=2 --seed=5")).code, 0);
  absl::StatusOr<Checkpoint> a =
      ReadCheckpointFile(VersionPath(dir_.File("models"), "face", 1) + "/model.ckpt");
  absl::StatusOr<Checkpoint> b =
      ReadCheckpointFile(VersionPath(dir_.File("models"), "face", 2) + "/model.ckpt");
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(a->tensors.at("vqvae.codebook"), b->tensors.at("vqvae.codebook"));
  Result r = RunCommand(Train("--epochs=3 --seed=5 --resume"));
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("resumed from"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("epoch 1/3"), std::string::npos) << "resume must not redo epochs";
  EXPECT_NE(r.output.find("epoch 3/3"), std::string::npos);
}

TEST_F(ToolsTest, BadInputsGiveClearErrors) {
  Result r = RunCommand(tools_ + "/undriven-train vqvae --kind=face --bogus=1");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.output.find("unknown flag --bogus"), std::string::npos) << r.output;
  r = RunCommand(tools_ + "/undriven-train vqvae --kind=hand --out=x --model=y");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.output.find("unknown motion kind 'hand'"), std::string::npos) << r.output;
  testing_util::WriteText(dir_.File("data/face/broken.csv"),
                          "Timecode,BlendshapeCount,A\nnot a timecode,1,0\n");
  r = RunCommand(Train("--epochs=1"));
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("broken.csv:2: bad timecode"), std::string::npos) << r.output;
  r = RunCommand(tools_ + "/undriven-eval --kind=face --data=" + dir_.File("data") +
                 " --model_root=" + dir_.File("none") + " --model=face");
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("no version of model 'face'"), std::string::npos) << r.output;
}

// --mirror doubles the training clips, is recorded for the later stages, and
// refuses data it cannot mirror naming the channel.
TEST_F(ToolsTest, MirrorAddsTheTrainingClipsImagesAndLaterStagesKeepIt) {
  Result r = RunCommand(Train("--epochs=1 --mirror"));
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("channel EyeBlinkLeft has no partner EyeBlinkRight"), std::string::npos)
      << r.output;
  for (int i = 0; i < 6; ++i) {
    testing_util::WriteText(
        dir_.File("data/face/take" + std::to_string(i) + ".csv"),
        absl::StrReplaceAll(testing_util::LiveLinkCsv(400 + 37 * i, 60, 60),
                            {{"JawOpen,MouthSmileLeft", "EyeBlinkRight,JawOpen"}}));
  }
  Result plain = RunCommand(Train("--epochs=1"));
  ASSERT_EQ(plain.code, 0) << plain.output;
  EXPECT_NE(plain.output.find(", 4 train clips"), std::string::npos) << plain.output;
  r = RunCommand(Train("--epochs=1 --mirror"));
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find(", 8 train clips"), std::string::npos) << r.output;
  r = RunCommand(tools_ + "/undriven-train prior --data=" + dir_.File("data") +
                 " --out=" + dir_.File("models") + " --model=face --prior_epochs=1");
  ASSERT_EQ(r.code, 0) << r.output;
  absl::StatusOr<LoadedCheckpoint> ck = ReadLatestVersion(dir_.File("models"), "face");
  ASSERT_TRUE(ck.ok()) << ck.status();
  EXPECT_EQ(ck->version, 3);
  EXPECT_EQ(ck->checkpoint.config.at("data.mirror"), "1");
}

// Every binary answers --help with its flags (exit 0) and refuses a misspelt
// flag by name (exit 2); values outside their choices name the choices.
TEST(Binaries, HelpListsFlagsAndMisspeltFlagsExitTwo) {
  struct Bin {
    std::string path;
    std::string a_flag;  // one flag its help must list
  };
  const std::vector<Bin> bins = {
      {std::string(UNDRIVEN_TOOLS_DIR) + "/undriven-train", "--codebook"},
      {std::string(UNDRIVEN_TOOLS_DIR) + "/undriven-eval", "--policies"},
      {UNDRIVEN_SERVER_BIN, "--wait_for_models"},
      {UNDRIVEN_CLI_BIN, "--frames_per_message"},
      {UNDRIVEN_LOAD_BIN, "--sessions"},
      {UNDRIVEN_BARE_SERVER_BIN, "--pace_us"},
      {UNDRIVEN_MLP_IO_BIN, "--flagfile"},  // positional arguments only
  };
  for (const Bin& b : bins) {
    Result h = RunCommand(b.path + " --help");
    EXPECT_EQ(h.code, 0) << b.path << "\n" << h.output;
    EXPECT_NE(h.output.find(b.a_flag), std::string::npos) << b.path << "\n" << h.output;
    if (b.a_flag != "--flagfile") {
      EXPECT_NE(h.output.find("(default: "), std::string::npos) << b.path;
    }
    Result bad = RunCommand(b.path + " --secnds=1");
    EXPECT_EQ(bad.code, 2) << b.path << "\n" << bad.output;
    EXPECT_NE(bad.output.find("unknown flag --secnds"), std::string::npos) << b.path << "\n"
                                                                           << bad.output;
  }
}

TEST(Binaries, BadValuesAndMissingModelsAreClearErrors) {
  Result r = RunCommand(std::string(UNDRIVEN_CLI_BIN) + " stream --format=fbx");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.output.find("--format=fbx: must be terminal, csv, bvh or livelink"),
            std::string::npos)
      << r.output;
  r = RunCommand(std::string(UNDRIVEN_CLI_BIN) + " stream --seconds=abc");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.output.find("--seconds=abc"), std::string::npos) << r.output;
  r = RunCommand(std::string(UNDRIVEN_CLI_BIN) + " dance");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.output.find("unknown command 'dance'"), std::string::npos) << r.output;
  r = RunCommand(std::string(UNDRIVEN_SERVER_BIN) + " --weights=fp16");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.output.find("--weights=fp16: must be fp32, bf16 or int16"), std::string::npos)
      << r.output;
  r = RunCommand(std::string(UNDRIVEN_SERVER_BIN) + " --window_rank=face:64,-3");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.output.find("--window_rank=face:64,-3: '-3' is not R or MODEL:R with R >= 0"),
            std::string::npos)
      << r.output;
  r = RunCommand(std::string(UNDRIVEN_SERVER_BIN) + " --hidden_rank=:4");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.output.find("--hidden_rank=:4: ':4' is not R or MODEL:R with R >= 0"),
            std::string::npos)
      << r.output;
  r = RunCommand(std::string(UNDRIVEN_SERVER_BIN) + " --kernel=sse");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.output.find("--kernel=sse: must be auto, avx512, avx2 or eigen"), std::string::npos)
      << r.output;
  if (!PackedMlp::CpuHasAvx512()) {
    r = RunCommand(std::string(UNDRIVEN_SERVER_BIN) + " --kernel=avx512");
    EXPECT_EQ(r.code, 2);
    EXPECT_NE(r.output.find("--kernel=avx512: this CPU cannot run it"), std::string::npos)
        << r.output;
  }
  testing_util::TempDir dir;
  r = RunCommand(std::string(UNDRIVEN_SERVER_BIN) + " --model_root=" + dir.File("nowhere") +
                 " --models=face --port=0 --metrics_port=0");
  EXPECT_EQ(r.code, 2) << r.output;
  EXPECT_NE(r.output.find("no loadable version under " + dir.File("nowhere") + "/face"),
            std::string::npos)
      << r.output;
  EXPECT_EQ(r.output.find("listening on port"), std::string::npos) << "it must not start";
  // Bad trainer flags: exit code 2 and a message naming the flag.
  const std::pair<const char*, const char*> bad_trainer_flags[] = {
      {"policy --epochs=3", "--epochs does not apply to stage 'policy'"},
      {"policy --preset=best", "must be ours, norl, amp or ase"},
      {"policy --corr_target=frame", "--corr_target=frame: must be token or take"},
      {"vqvae --kind=face --norm_floor=-0.1", "--norm_floor must be >= 0"},
      {"output --hold_below=-1", "--hold_below must be >= 0"},
      {"policy --step_bound=1.5", "--step_bound must be a quantile in [0, 1]"},
      {"policy --action_balance=-0.5", "--action_balance must be a power in [0, 1]"},
  };
  for (const auto& [args, message] : bad_trainer_flags) {
    r = RunCommand(std::string(UNDRIVEN_TOOLS_DIR) + "/undriven-train " + args +
                   " --out=x --model=y");
    EXPECT_EQ(r.code, 2) << args;
    EXPECT_NE(r.output.find(message), std::string::npos) << args << "\n" << r.output;
  }
}

TEST_F(ToolsTest, FlagFileConfiguresATrainingRun) {
  testing_util::WriteText(dir_.File("run.flags"),
                          "# a tiny token space\n--epochs=2\n--codebook=8\n--latent=4\n");
  Result r = RunCommand(
      tools_ + "/undriven-train vqvae --kind=face --data=" + dir_.File("data") +
      " --out=" + dir_.File("models") +
      " --model=face --hidden=16 --layers=1 --batch=64 --flagfile=" + dir_.File("run.flags"));
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("epoch 2/2"), std::string::npos) << r.output;
  absl::StatusOr<LoadedCheckpoint> ck = ReadLatestVersion(dir_.File("models"), "face");
  ASSERT_TRUE(ck.ok()) << ck.status();
  EXPECT_EQ(ck->checkpoint.config.at("train.flag.codebook"), "8")
      << "flags from the file are recorded too";
  EXPECT_EQ(ck->checkpoint.config.at("vqvae.codebook_size"), "8");
}

// The policy stage scores its result on held-out takes, records it for the
// server's quality gate, and says how it compares with the version it
// started from.
TEST_F(ToolsTest, PolicyStageRecordsAndComparesItsHeldOutScore) {
  ASSERT_EQ(RunCommand(Train("--epochs=2")).code, 0);
  const std::string policy =
      tools_ + "/undriven-train policy --data=" + dir_.File("data") +
      " --out=" + dir_.File("models") +
      " --model=face --steps=2 --batch=8 --unroll=4 --hidden=16 --layers=1 --eval_every=2";
  Result first = RunCommand(policy);
  ASSERT_EQ(first.code, 0) << first.output;
  EXPECT_NE(first.output.find("held-out: FD-5"), std::string::npos) << first.output;
  Result second = RunCommand(policy + " --seed=2");
  ASSERT_EQ(second.code, 0) << second.output;
  EXPECT_NE(second.output.find("vs "), std::string::npos) << second.output;
  EXPECT_NE(second.output.find("of version 2"), std::string::npos) << second.output;
  absl::StatusOr<LoadedCheckpoint> ck = ReadLatestVersion(dir_.File("models"), "face");
  ASSERT_TRUE(ck.ok());
  EXPECT_EQ(ck->version, 3);
  for (const char* k : {"eval.heldout.fd5", "eval.heldout.vel_fd5", "eval.heldout.score"}) {
    EXPECT_TRUE(ck->checkpoint.config.count(k)) << k;
  }
  EXPECT_EQ(ck->checkpoint.config.at("eval.base.version"), "2");
}

// Every tensor of `b` (trained on `threads` threads) byte for byte as `a`'s.
void ExpectSameTensorBytes(const Checkpoint& a, const Checkpoint& b, int threads) {
  ASSERT_EQ(b.tensors.size(), a.tensors.size());
  for (const auto& [name, t] : a.tensors) {
    const Eigen::MatrixXf& other = b.tensors.at(name);
    ASSERT_EQ(other.size(), t.size()) << name;
    EXPECT_EQ(std::memcmp(other.data(), t.data(), sizeof(float) * t.size()), 0)
        << name << " differs with " << threads << " threads";
  }
}

// --threads: the same seed publishes the same policy checkpoint for 1, 2 and
// 3 threads, byte for byte but for the recorded timings.
TEST_F(ToolsTest, PolicyThreadsDoNotChangeTheCheckpoint) {
  ASSERT_EQ(RunCommand(Train("--epochs=2")).code, 0);
  for (const std::string trainer : {"rollout", "ppo"}) {
    SCOPED_TRACE(trainer);
    std::vector<Checkpoint> got;
    for (int threads = 1; threads <= 3; ++threads) {
      const std::string name = trainer + std::to_string(threads);
      Result r =
          RunCommand(tools_ + "/undriven-train policy --data=" + dir_.File("data") +
                     " --out=" + dir_.File("models") +
                     " --model=face --steps=6 --batch=12 --unroll=4 --hidden=16 --layers=1 "
                     "--horizon=4 --minibatch=16 --eval_every=3 --trainer=" +
                     trainer + " --publish=" + name + " --threads=" + std::to_string(threads));
      ASSERT_EQ(r.code, 0) << r.output;
      EXPECT_NE(r.output.find(std::to_string(threads) + (threads == 1 ? " thread " : " threads ")),
                std::string::npos)
          << r.output;
      absl::StatusOr<LoadedCheckpoint> ck = ReadLatestVersion(dir_.File("models"), name);
      ASSERT_TRUE(ck.ok()) << ck.status();
      got.push_back(ck->checkpoint);
    }
    for (size_t i = 1; i < got.size(); ++i) {
      ExpectSameTensorBytes(got[0], got[i], static_cast<int>(i) + 1);
      for (const auto& [key, value] : got[0].config) {
        // Timings, and the command lines' own flags.
        if (absl::EndsWith(key, ".seconds") || absl::EndsWith(key, ".flag.publish") ||
            absl::EndsWith(key, ".flag.threads"))
          continue;
        EXPECT_EQ(got[i].config.at(key), value) << key << " differs with " << i + 1 << " threads";
      }
    }
  }
}

// The VQ-VAE likewise: its batch is cut into 8 fixed slices.
TEST_F(ToolsTest, VqVaeThreadsDoNotChangeTheCheckpoint) {
  std::vector<Checkpoint> got;
  for (int threads = 1; threads <= 3; ++threads) {
    Result r = RunCommand(tools_ + "/undriven-train vqvae --kind=face --data=" + dir_.File("data") +
                          " --out=" + dir_.File("m" + std::to_string(threads)) +
                          " --model=face --latent=4 --codebook=8 --hidden=16 --layers=1 "
                          "--batch=64 --epochs=3 --threads=" +
                          std::to_string(threads));
    ASSERT_EQ(r.code, 0) << r.output;
    EXPECT_NE(
        r.output.find(" on " + std::to_string(threads) + (threads == 1 ? " thread," : " threads,")),
        std::string::npos)
        << r.output;
    absl::StatusOr<LoadedCheckpoint> ck =
        ReadLatestVersion(dir_.File("m" + std::to_string(threads)), "face");
    ASSERT_TRUE(ck.ok()) << ck.status();
    got.push_back(ck->checkpoint);
  }
  for (size_t i = 1; i < got.size(); ++i)
    ExpectSameTensorBytes(got[0], got[i], static_cast<int>(i) + 1);
}

// --select_fraction holds training takes out for model selection.
TEST_F(ToolsTest, PolicySelectsOnHeldOutTrainingTakes) {
  ASSERT_EQ(RunCommand(Train("--epochs=2")).code, 0);
  Result r = RunCommand(tools_ + "/undriven-train policy --data=" + dir_.File("data") +
                        " --out=" + dir_.File("models") +
                        " --model=face --steps=2 --batch=8 --unroll=4 --hidden=16 --layers=1 "
                        "--eval_every=2 --select_fraction=0.3");
  ASSERT_EQ(r.code, 0) << r.output;
  // 6 takes: 4 training (test_fraction 0.2 holds 2 out), 2 of those for selection.
  EXPECT_NE(
      r.output.find(
          "model selection on 2 held-out training takes (2 clips; 2 clips left for training)"),
      std::string::npos)
      << r.output;
  absl::StatusOr<LoadedCheckpoint> ck = ReadLatestVersion(dir_.File("models"), "face");
  ASSERT_TRUE(ck.ok());
  EXPECT_EQ(ck->checkpoint.config.at("train.policy.flag.select_fraction"), "0.3");
}

// `all` checks the data, runs every stage in a staging root and publishes one
// servable version with its measured default token source; an existing
// staging root needs --resume, which continues after the last finished stage.
TEST_F(ToolsTest, AllTrainsEveryStageAndResumes) {
  const std::string small =
      " --latent=4 --codebook=8 --hidden=16 --layers=1 --epochs=2 --steps=2 "
      "--unroll=4 --prior_epochs=2 --min_train_seconds=10";
  // The reward weights, the step bound and the action balance reach the
  // policy stage through `all` too.
  const std::string all = tools_ + "/undriven-train all --kind=face --data=" + dir_.File("data") +
                          " --out=" + dir_.File("models") + " --model=mine" + small +
                          " --w_corr=1.5 --w_div=0.25 --step_bound=1 --action_balance=0.5";
  Result r = RunCommand(all);
  ASSERT_EQ(r.code, 0) << r.output;
  for (const char* line : {"[all] data: ", "[all] stage 1/6 vqvae", "[all] stage 5/6 labels done",
                           "[all] stage 6/6 mode done", "mode: uniform", "mode: clips",
                           "preset ours (rewards: realism 1, correspondence 1.5, diversity 0.25)",
                           "mode: data_frequency", "mode: autoregressive", "[all] published ",
                           // The largest change, with headroom: no training frame is beyond it.
                           "step bound 4x RMS or 1.1x the 1 quantile of |change|: 0.0 % of "
                           "training frames change by more than it",
                           // Face takes carry emotions (styles), no actions.
                           "action balance 0.5: the training clips have no actions: every "
                           "window alike"}) {
    EXPECT_NE(r.output.find(line), std::string::npos) << line << "\n" << r.output;
  }
  EXPECT_EQ(ListVersions(dir_.File("models"), "mine"), (std::vector<int64_t>{1}));
  absl::StatusOr<std::shared_ptr<const MotionModel>> m =
      LoadMotionModel(VersionPath(dir_.File("models"), "mine", 1) + "/model.ckpt");
  ASSERT_TRUE(m.ok()) << m.status();
  EXPECT_TRUE((*m)->has_policy() && (*m)->has_prior() && (*m)->has_fitted_output());
  EXPECT_TRUE((*m)->default_source_recorded());
  ASSERT_NE((*m)->labels(), nullptr);  // the takes' token sequences, for clips tokens
  EXPECT_TRUE((*m)->Supports(TokenSourceKind::kClips));
  {
    absl::StatusOr<LoadedCheckpoint> ck = ReadLatestVersion(dir_.File("models"), "mine");
    ASSERT_TRUE(ck.ok()) << ck.status();
    EXPECT_EQ(ck->checkpoint.config["train.policy.flag.w_corr"], "1.5");
    EXPECT_EQ(ck->checkpoint.config["train.policy.flag.w_div"], "0.25");
    EXPECT_EQ(ck->checkpoint.config["train.policy.flag.step_bound"], "1");
    EXPECT_EQ(ck->checkpoint.config["train.policy.flag.action_balance"], "0.5");
  }

  // `mode` again: its records are that run's; one an earlier run left
  // (another top-k) is gone.
  {
    absl::StatusOr<LoadedCheckpoint> ck = ReadLatestVersion(dir_.File("models"), "mine");
    ASSERT_TRUE(ck.ok()) << ck.status();
    ck->checkpoint.config["eval.source.autoregressive.top_k.3.fd5"] = "1";
    ASSERT_TRUE(PublishVersion(dir_.File("models"), "mine", 0, ck->checkpoint).ok());
    Result mode = RunCommand(tools_ + "/undriven-train mode --data=" + dir_.File("data") +
                             " --out=" + dir_.File("models") + " --model=mine");
    ASSERT_EQ(mode.code, 0) << mode.output;
    absl::StatusOr<LoadedCheckpoint> after = ReadLatestVersion(dir_.File("models"), "mine");
    ASSERT_TRUE(after.ok());
    EXPECT_EQ(after->version, 3);
    EXPECT_FALSE(after->checkpoint.config.count("eval.source.autoregressive.top_k.3.fd5"));
    EXPECT_TRUE(after->checkpoint.config.count("eval.source.autoregressive.top_k.8.fd5"));
    EXPECT_TRUE(after->checkpoint.config.count("eval.source.uniform.fd5"));
    EXPECT_TRUE(after->checkpoint.config.count("eval.source.uniform.seed_spread"));
    EXPECT_NE(mode.output.find("mean of 2 seeds"), std::string::npos) << mode.output;
  }

  // `output --hold_below`: a channel that moves less than that streams at
  // its training mean (every channel, at this threshold), and the setting
  // is recorded.
  {
    Result out = RunCommand(tools_ + "/undriven-train output --data=" + dir_.File("data") +
                            " --out=" + dir_.File("models") + " --model=mine --hold_below=1e6");
    ASSERT_EQ(out.code, 0) << out.output;
    EXPECT_NE(out.output.find("channels held at their mean"), std::string::npos) << out.output;
    absl::StatusOr<std::shared_ptr<const MotionModel>> held =
        LoadMotionModel(VersionPath(dir_.File("models"), "mine", 4) + "/model.ckpt");
    ASSERT_TRUE(held.ok()) << held.status();
    const OutputStats& st = *(*held)->output_stats();
    EXPECT_TRUE((st.lo.array() == st.hi.array()).all());
    EXPECT_FALSE(((*m)->output_stats()->lo.array() == (*m)->output_stats()->hi.array()).all());
    absl::StatusOr<LoadedCheckpoint> ck = ReadLatestVersion(dir_.File("models"), "mine");
    ASSERT_TRUE(ck.ok()) << ck.status();
    EXPECT_EQ(ck->checkpoint.config["train.output.flag.hold_below"], "1e6");
  }

  Result again = RunCommand(all);
  EXPECT_NE(again.code, 0);
  EXPECT_NE(again.output.find("--resume continues it"), std::string::npos) << again.output;

  // An interrupted run: the staging root holds vqvae and prior only.
  const std::string staging = dir_.File("models/.train-other");
  ASSERT_EQ(RunCommand(tools_ + "/undriven-train vqvae --kind=face --data=" + dir_.File("data") +
                       " --out=" + staging +
                       " --model=other --latent=4 --codebook=8 --hidden=16 --layers=1 --epochs=2")
                .code,
            0);
  ASSERT_EQ(RunCommand(tools_ + "/undriven-train prior --data=" + dir_.File("data") +
                       " --out=" + staging + " --model=other --prior_epochs=2")
                .code,
            0);
  r = RunCommand(tools_ + "/undriven-train all --kind=face --data=" + dir_.File("data") +
                 " --out=" + dir_.File("models") + " --model=other --resume" + small);
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("resuming " + staging + " from stage policy"), std::string::npos)
      << r.output;
  EXPECT_EQ(r.output.find("stage 1/6 vqvae"), std::string::npos) << r.output;
  EXPECT_EQ(ListVersions(dir_.File("models"), "other"), (std::vector<int64_t>{1}));

  // Too little data is refused before any training, naming the amounts.
  r = RunCommand(tools_ + "/undriven-train all --kind=face --data=" + dir_.File("data") +
                 " --out=" + dir_.File("models2") + " --model=x --min_train_seconds=100000");
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("too little data"), std::string::npos) << r.output;
  EXPECT_FALSE(std::filesystem::exists(dir_.File("models2/x")));
}

// `undriven-eval --labels --fold_models`: K-fold models pooled, each on the
// fold it held out, so every take is held out once; models that are not
// K-fold, two of one fold and a pool without --labels are clear errors.
TEST(Binaries, LabelReportPoolsKFoldModelsOverEveryTake) {
  testing_util::TempDir dir;
  const char* emotions[] = {"angry", "happy"};
  for (int i = 0; i < 6; ++i) {
    testing_util::WriteText(dir.File("data/face/" + std::string(emotions[i % 2]) + "_take_" +
                                     std::to_string(i) + ".csv"),
                            testing_util::LiveLinkCsv(500 + 41 * i, 60, 60));
  }
  const std::string tools = UNDRIVEN_TOOLS_DIR;
  const std::string small =
      " --latent=4 --codebook=8 --hidden=16 --layers=1 --epochs=2 --steps=2 --unroll=4 "
      "--prior_epochs=2 --min_train_seconds=10";
  auto train = [&](const std::string& model, const std::string& split) {
    Result r = RunCommand(tools + "/undriven-train all --kind=face --data=" + dir.File("data") +
                          " --out=" + dir.File("models") + " --model=" + model + split + small);
    ASSERT_EQ(r.code, 0) << r.output;
  };
  for (int k = 0; k < 3; ++k)
    train("f" + std::to_string(k), " --folds=3 --fold=" + std::to_string(k));
  train("plain", "");
  const std::string eval = tools + "/undriven-eval --kind=face --data=" + dir.File("data") +
                           " --model_root=" + dir.File("models") +
                           " --seqs=2 --length=200 --pca=2 --clusters=4 --max_clips=2000";
  Result r = RunCommand(eval + " --labels --fold_models=f0,f1,f2");
  ASSERT_EQ(r.code, 0) << r.output;
  // The union of the three folds' held-out takes is all six.
  EXPECT_NE(
      r.output.find("Named control pooled over 3 folds: face models, 6 held-out clips in all"),
      std::string::npos)
      << r.output;
  EXPECT_EQ(r.output.find("not every take"), std::string::npos) << r.output;
  // Two of three folds: said.
  r = RunCommand(eval + " --labels --fold_models=f0,f2");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("(2 of 3 folds: the pooled clips are not every take)"), std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("pooled over 2 folds"), std::string::npos) << r.output;
  const std::pair<const char*, const char*> refused[] = {
      {" --labels --fold_models=f0,f1,f0", "f0 and f0 hold out the same fold (0)"},
      {" --labels --fold_models=f0,plain", "plain: not trained on a K-fold split"},
      {" --fold_models=f0,f1", "--fold_models needs --labels"},
      {" --labels --fold_models=f0,missing", "missing"},
  };
  for (const auto& [args, message] : refused) {
    r = RunCommand(eval + args);
    EXPECT_NE(r.code, 0) << args;
    EXPECT_NE(r.output.find(message), std::string::npos) << args << "\n" << r.output;
  }
}

// True when both checkpoints hold the same tensors, value for value.
bool SameTensors(const Checkpoint& a, const Checkpoint& b) {
  if (a.tensors.size() != b.tensors.size()) return false;
  for (const auto& [name, t] : a.tensors) {
    auto it = b.tensors.find(name);
    if (it == b.tensors.end() || it->second.rows() != t.rows() || it->second.cols() != t.cols() ||
        it->second != t)
      return false;
  }
  return true;
}

// `all --candidates`: each candidate trains with its own seed in its own
// staging folder, is scored on held-out training takes, and the best one is
// published with every candidate's score; candidates on two threads train
// exactly what they train one at a time.
TEST_F(ToolsTest, AllKeepsTheBestOfSeveralCandidates) {
  const std::string small =
      " --latent=4 --codebook=8 --hidden=16 --layers=1 --epochs=2 --steps=2 "
      "--unroll=4 --prior_epochs=2 --min_train_seconds=10 --select_fraction=0.3";
  const std::string all = tools_ + "/undriven-train all --kind=face --data=" + dir_.File("data") +
                          " --model=mine --candidates=2" + small;
  Result r = RunCommand(all + " --jobs=2 --out=" + dir_.File("two"));
  ASSERT_EQ(r.code, 0) << r.output;
  for (const char* line : {"[all] 2 candidates (seeds 1..2), 2 at a time",
                           "[c1] [all] stage 1/5 vqvae", "[c2] [all] stage 5/5 labels done",
                           "[c1] [all] uniform tokens on ", "[c2] [all] data_frequency tokens on ",
                           "[all] candidate 1 (seed 1): FD-5 ", "[all] candidate 2 (seed 2): FD-5 ",
                           " (kept)", "mode: default token source", "[all] published "}) {
    EXPECT_NE(r.output.find(line), std::string::npos) << line << "\n" << r.output;
  }
  absl::StatusOr<LoadedCheckpoint> pub = ReadLatestVersion(dir_.File("two"), "mine");
  ASSERT_TRUE(pub.ok()) << pub.status();
  const std::map<std::string, std::string>& cfg = pub->checkpoint.config;
  ASSERT_EQ(cfg.at("train.all.candidates"), "2");
  const std::string chosen = cfg.at("train.all.chosen");
  ASSERT_TRUE(chosen == "1" || chosen == "2") << chosen;
  EXPECT_EQ(cfg.at("train.all.chosen_seed"), chosen);
  EXPECT_EQ(cfg.at("train.flag.seed"), chosen);
  auto total = [&](const std::string& i) {
    return std::stod(cfg.at("train.all.candidate." + i + ".fd5")) +
           std::stod(cfg.at("train.all.candidate." + i + ".fd10"));
  };
  const std::string other = chosen == "1" ? "2" : "1";
  EXPECT_LE(total(chosen), total(other));
  EXPECT_GT(total(other), 0);
  // The published model is the chosen candidate's, through `mode`.
  const std::string cand = dir_.File("two/.train-mine/candidate-");
  absl::StatusOr<LoadedCheckpoint> kept = ReadLatestVersion(cand + chosen, "mine");
  absl::StatusOr<LoadedCheckpoint> lost = ReadLatestVersion(cand + other, "mine");
  ASSERT_TRUE(kept.ok() && lost.ok());
  EXPECT_TRUE(SameTensors(pub->checkpoint, kept->checkpoint));
  EXPECT_TRUE(kept->checkpoint.config.count(kDefaultSourceKey));
  EXPECT_FALSE(lost->checkpoint.config.count(kDefaultSourceKey)) << "only the kept one is moded";
  EXPECT_FALSE(SameTensors(kept->checkpoint, lost->checkpoint));
  absl::StatusOr<std::shared_ptr<const MotionModel>> m =
      LoadMotionModel(VersionPath(dir_.File("two"), "mine", 1) + "/model.ckpt");
  ASSERT_TRUE(m.ok()) << m.status();
  // --resume: every candidate is done, so nothing trains again; the same
  // candidate is kept and published as the next version.
  r = RunCommand(all + " --jobs=2 --out=" + dir_.File("two") + " --resume");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("[c2] [all] resuming "), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("stage 1/5 vqvae"), std::string::npos) << r.output;
  EXPECT_EQ(ListVersions(dir_.File("two"), "mine"), (std::vector<int64_t>{1, 2}));
  absl::StatusOr<LoadedCheckpoint> again = ReadLatestVersion(dir_.File("two"), "mine");
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(again->checkpoint.config.at("train.all.chosen"), chosen);

  // One at a time: the same candidates, tensor for tensor. (In a folder
  // whose name makes progress lines longer than 512 characters: printed
  // whole.)
  const std::string one = dir_.File("one/" + std::string(250, 'a') + "/" + std::string(250, 'b'));
  r = RunCommand(all + " --jobs=1 --out=" + one);
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("[c2] published " + one + "/.train-mine/candidate-2/mine/4\n"),
            std::string::npos)
      << r.output;
  EXPECT_EQ(r.output.find("2 at a time"), std::string::npos);
  EXPECT_NE(r.output.find("1 at a time"), std::string::npos) << r.output;
  for (const char* i : {"1", "2"}) {
    absl::StatusOr<Checkpoint> a = ReadCheckpointFile(
        VersionPath(dir_.File("two/.train-mine/candidate-") + i, "mine", 4) + "/model.ckpt");
    absl::StatusOr<Checkpoint> b = ReadCheckpointFile(
        VersionPath(one + "/.train-mine/candidate-" + i, "mine", 4) + "/model.ckpt");
    ASSERT_TRUE(a.ok() && b.ok()) << i;
    EXPECT_TRUE(SameTensors(*a, *b)) << "candidate " << i;
  }
  absl::StatusOr<LoadedCheckpoint> pub1 = ReadLatestVersion(one, "mine");
  ASSERT_TRUE(pub1.ok());
  EXPECT_EQ(pub1->checkpoint.config.at("train.all.chosen"), chosen);

  // Split over processes (an indexed Job's pods): each trains one candidate
  // into the shared folder, at the same time; the final `all --resume`
  // started beside them waits for them (the candidates' locks), trains
  // nothing itself, and publishes what one machine would.
  const std::string split = dir_.File("split");
  r = RunCommand("bash -c '(" + all + " --out=" + split + " --candidate=1 > " + split +
                 ".c1.log 2>&1 &); (" + all + " --out=" + split + " --candidate=2 > " + split +
                 ".c2.log 2>&1 &); sleep 0.3; " + all + " --out=" + split +
                 " --resume; echo final_rc=$?; cat " + split + ".c1.log " + split + ".c2.log'");
  EXPECT_NE(r.output.find("final_rc=0"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("[all] candidate 1 of 2 (seed 1) trained in "), std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("[all] candidate 2 of 2 (seed 2) trained in "), std::string::npos)
      << r.output;
  EXPECT_EQ(ListVersions(split, "mine"), (std::vector<int64_t>{1})) << "published once";
  absl::StatusOr<LoadedCheckpoint> pub_split = ReadLatestVersion(split, "mine");
  ASSERT_TRUE(pub_split.ok()) << pub_split.status();
  EXPECT_EQ(pub_split->checkpoint.config.at("train.all.chosen"), chosen);
  EXPECT_TRUE(SameTensors(pub_split->checkpoint, pub1->checkpoint));
  r = RunCommand(all + " --out=" + split + " --candidate=3");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.output.find("--candidate=3 is not one of --candidates=2"), std::string::npos)
      << r.output;

  // Candidates need held-out training takes to choose on: refused before
  // any training.
  r = RunCommand(tools_ + "/undriven-train all --kind=face --data=" + dir_.File("data") +
                 " --out=" + dir_.File("none") + " --model=x --candidates=2 --select_fraction=0" +
                 " --min_train_seconds=10");
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("--select_fraction must be > 0"), std::string::npos) << r.output;
  EXPECT_FALSE(std::filesystem::exists(dir_.File("none/.train-x")));
  r = RunCommand(tools_ + "/undriven-train all --kind=face --data=" + dir_.File("data") +
                 " --out=" + dir_.File("none") + " --model=x --candidates=0");
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("--candidates must be 1..16"), std::string::npos) << r.output;
}

// A shell prefix that starts the server on the shipped face model (any free
// port; its log in $log, its pid in $pid), waits up to 10 s for it to say
// it listens, and sets $port. Scripts end with "kill -TERM $pid; wait $pid".
std::string StartShippedFaceServer() {
  return testing_util::StartShippedFaceServer(UNDRIVEN_SERVER_BIN, UNDRIVEN_MODELS_DIR);
}

// The CLI against the server on the shipped face model: `drive` fed from a
// pipe plays what was pushed and exits 0 at the end of input (it aborted with
// GRPC_CALL_ERROR_TOO_MANY_OPERATIONS before: two threads in Read); `info`
// names the default token source; `stream` says which tokens it got.
TEST(Binaries, DriveFromAPipeInfoAndStreamAgainstTheShippedFace) {
  const std::string script =
      StartShippedFaceServer() + "printf \"3 30\\n\" | " + UNDRIVEN_CLI_BIN +
      " drive --server=127.0.0.1:$port --model=face; echo drive_rc=$?; " + UNDRIVEN_CLI_BIN +
      " info --server=127.0.0.1:$port; " + UNDRIVEN_CLI_BIN +
      " stream --server=127.0.0.1:$port --seconds=1 --unpaced; echo stream_rc=$?; " +
      UNDRIVEN_CLI_BIN + " tokens --server=127.0.0.1:$port --model=face; " + UNDRIVEN_CLI_BIN +
      " stream --server=127.0.0.1:$port --seconds=1 --unpaced --format=livelink --out=$log.csv; " +
      UNDRIVEN_CLI_BIN +
      " encode --server=127.0.0.1:$port --model=face --file=$log.csv; echo encode_rc=$?; " +
      UNDRIVEN_CLI_BIN + " health --server=127.0.0.1:$port; echo health_rc=$?; " +
      UNDRIVEN_CLI_BIN +
      " health --server=127.0.0.1:$port --model=nosuch; echo nosuch_rc=$?; "
      "kill -TERM $pid; wait $pid; cat $log";
  Result r = RunCommand("bash -c '" + script + "'");
  EXPECT_NE(r.output.find("drive_rc=0"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("TOO_MANY_OPERATIONS"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("driving session"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("session ended"), std::string::npos) << r.output;
  // The 30 pushed frames of token 3 were shown before the end.
  size_t token3 = 0;
  for (size_t at = 0; (at = r.output.find("token   3 v", at)) != std::string::npos; ++at) ++token3;
  EXPECT_GE(token3, 25u) << r.output;
  // `info` and `stream` show the default the shipped checkpoint records.
  absl::StatusOr<Checkpoint> shipped =
      ReadCheckpointFile(std::string(UNDRIVEN_MODELS_DIR) + "/face/1/model.ckpt");
  ASSERT_TRUE(shipped.ok()) << shipped.status();
  const std::string source = shipped->config.at(kDefaultSourceKey);
  EXPECT_NE(r.output.find("default tokens: " + source + " (the best on held-out takes"),
            std::string::npos)
      << r.output;
  const auto segments = shipped->config.find(kDefaultSegmentsKey);
  const std::string lengths = segments != shipped->config.end() && segments->second == "clip"
                                  ? "the policy's clip"
                                  : "the data's";
  EXPECT_NE(r.output.find("autoregressive top-k " + shipped->config.at(kDefaultTopKKey) +
                          ", temperature " + shipped->config.at(kDefaultTemperatureKey) +
                          ", token lengths: " + lengths + ";"),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("step: exact, fp32, "), std::string::npos) << r.output;
  const std::string shown = source == "uniform"          ? "uniform random tokens"
                            : source == "data_frequency" ? "data-frequency random tokens"
                            : source == "clips"          ? "the takes' tokens"
                                                         : "autoregressive tokens";
  EXPECT_NE(r.output.find(shown + ", seed "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("; 30 frames"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("stream_rc=0"), std::string::npos) << r.output;
  // The catalogue: a line per token, and a take encoded back to push segments.
  EXPECT_NE(r.output.find("64 tokens"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("token  63  "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("% of training frames"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("encode_rc=0"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find(".csv: 30 frames at 30 fps"), std::string::npos) << r.output;
  // The container health check.
  EXPECT_NE(r.output.find("SERVING\nhealth_rc=0"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("nosuch_rc=1"), std::string::npos) << r.output;
}

// `undriven crowd` against the shipped face: the summary's counts, the CSV
// (a row per character per tick), and a bad flag named.
TEST(Binaries, CrowdStreamsEveryCharacterEveryTick) {
  const std::string script =
      StartShippedFaceServer() + UNDRIVEN_CLI_BIN +
      " crowd --server=127.0.0.1:$port --count=300 --seconds=1; echo crowd_rc=$?; " +
      UNDRIVEN_CLI_BIN +
      " crowd --server=127.0.0.1:$port --count=300 --seconds=1 --first_character=100 "
      "--characters=50; echo subset_rc=$?; " +
      UNDRIVEN_CLI_BIN +
      " crowd --server=127.0.0.1:$port --count=30 --first_character=20 --characters=11; "
      "echo past_rc=$?; " +
      UNDRIVEN_CLI_BIN +
      " crowd --server=127.0.0.1:$port --count=7 --seconds=0.5 --fps=20 --quantize --format=csv "
      "--out=$log.csv; echo csv_rc=$?; echo rows=$(wc -l < $log.csv); head -c 120 $log.csv; "
      "echo; " +
      UNDRIVEN_CLI_BIN +
      " crowd --server=127.0.0.1:$port --count=300 --seconds=1 --watch=299,5,120-121 "
      "--format=csv --out=$log.w.csv; echo watch_rc=$?; "
      "echo watched=$(tail -n +2 $log.w.csv | cut -d, -f2 | sort -nu | tr \"\\n\" \" \"); " +
      UNDRIVEN_CLI_BIN +
      " crowd --server=127.0.0.1:$port --count=300 --watch=3,300; echo badwatch_rc=$?; " +
      UNDRIVEN_CLI_BIN + " crowd --server=127.0.0.1:$port --count=0; echo zero_rc=$?; " +
      UNDRIVEN_CLI_BIN +
      " crowd --server=127.0.0.1:$port --format=bvh; echo bvh_rc=$?; "
      "kill -TERM $pid; wait $pid";
  Result r = RunCommand("bash -c '" + script + "' 2>&1");
  EXPECT_NE(r.output.find("characters=300 streamed=0..299 ticks=30 character_frames=9000 "
                          "expected=9000 gaps=0"),
            std::string::npos)
      << r.output;
  // Only the characters asked for, every tick (the CLI checks their order).
  EXPECT_NE(r.output.find("characters=300 streamed=100..149 ticks=30 character_frames=1500 "
                          "expected=1500 gaps=0"),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("subset_rc=0"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("--first_character + --characters must be <= --count=30"),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("past_rc=2"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("crowd_rc=0"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("csv_rc=0"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("rows=71"), std::string::npos) << r.output;  // header + 7 x 10 ticks
  EXPECT_NE(r.output.find("tick,character,sequence,time_code,token,model_version,"),
            std::string::npos)
      << r.output;
  // Characters named wherever they are: just those, in index order, every tick.
  EXPECT_NE(r.output.find("characters=300 streamed=4 watched ticks=30 character_frames=120 "
                          "expected=120 gaps=0"),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("watch_rc=0"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("watched=5 120 121 299\n"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("--watch: 300 is past the crowd's 300 characters (0..299)"),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("badwatch_rc=2"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("--count must be >= 1"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("zero_rc=2"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("bvh_rc=2"), std::string::npos) << r.output;
}

// The load generator against the shipped face: sessions and crowds are
// read through, every frame in order (gaps=0), none broken.
TEST(Binaries, LoadGeneratorReadsSessionsAndCrowdsWithoutGaps) {
  const std::string script =
      StartShippedFaceServer() + UNDRIVEN_LOAD_BIN +
      " --server=127.0.0.1:$port --sessions=10 --seconds=1; echo sessions_rc=$?; " +
      UNDRIVEN_LOAD_BIN +
      " --server=127.0.0.1:$port --crowd --crowds=2 --characters=30 --seconds=1; "
      "echo crowd_rc=$?; kill -TERM $pid; wait $pid";
  Result r = RunCommand("bash -c '" + script + "' 2>&1");
  EXPECT_NE(r.output.find("sessions_rc=0"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("crowd_rc=0"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("sessions=10 fps=30"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("crowds=2 characters=30 sessions=60"), std::string::npos) << r.output;
  // Both lines: frames counted, no gap, no broken stream, every create served.
  size_t lines = 0;
  for (size_t at = r.output.find(" frames="); at != std::string::npos;
       at = r.output.find(" frames=", at + 1)) {
    ++lines;
    EXPECT_NE(r.output.compare(at, 9, " frames=0"), 0) << r.output;
  }
  EXPECT_EQ(lines, 2u) << r.output;
  size_t clean = 0;
  for (size_t at = r.output.find("gaps=0 broken=0 create_failures=0"); at != std::string::npos;
       at = r.output.find("gaps=0 broken=0 create_failures=0", at + 1)) {
    ++clean;
  }
  EXPECT_EQ(clean, 2u) << r.output;
}

// SIGTERM drains (health NOT_SERVING, new sessions refused, the listener
// up for --drain_seconds); a second SIGTERM during the drain exits at once.
TEST(Binaries, ASecondSigtermEndsTheDrainAtOnce) {
  const std::string script =
      std::string("out=$(mktemp); ") + UNDRIVEN_SERVER_BIN +
      " --model_root=" + UNDRIVEN_MODELS_DIR +
      " --models=face --port=0 --admin_port=-1 --metrics_port=0 --drain_seconds=60 > $out 2>&1 & "
      "pid=$!; for i in $(seq 100); do grep -q listening $out && break; sleep 0.1; done; "
      "kill -TERM $pid; sleep 0.5; kill -0 $pid && echo still-draining; kill -TERM $pid; "
      "for i in $(seq 50); do kill -0 $pid 2>/dev/null || break; sleep 0.1; done; "
      "kill -0 $pid 2>/dev/null && { echo hung; kill -9 $pid; }; wait $pid; echo rc=$?; cat $out";
  Result r = RunCommand("bash -c '" + script + "'");
  EXPECT_NE(r.output.find("still-draining"), std::string::npos) << "the first SIGTERM must drain\n"
                                                                << r.output;
  EXPECT_EQ(r.output.find("hung"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("rc=1"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("while draining: exiting now"), std::string::npos) << r.output;
}

}  // namespace
}  // namespace undriven
