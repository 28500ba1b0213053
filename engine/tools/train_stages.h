// The stages of undriven-train, each an options struct and a Run function
// (train_main.cc builds the options from flags). Every stage but `vqvae`
// starts from the newest version of <out>/<model> and its data split, and
// publishes a new version; progress lines go to stdout. One file a stage
// (group): vqvae_stage.cc, policy_stage.cc (policy, ar), fit_stages.cc
// (prior, labels, output, head), mode_stage.cc, all_stages.cc; what they
// share in stage_util.h, the streamed score in streamed_scorer.h.
#ifndef UNDRIVEN_ENGINE_TOOLS_TRAIN_STAGES_H_
#define UNDRIVEN_ENGINE_TOOLS_TRAIN_STAGES_H_

#include <cstdint>
#include <map>
#include <string>

#include "absl/status/status.h"
#include "engine/policy/policy.h"
#include "engine/policy/ppo_trainer.h"
#include "engine/policy/rollout_trainer.h"
#include "engine/tokens/token_prior_trainer.h"
#include "engine/tools/load_data.h"
#include "engine/vqvae/trainer.h"
#include "engine/vqvae/vqvae.h"

namespace undriven {

// What every stage has: where it reads and writes, and the flags it was run
// with (recorded in the checkpoint as train.<stage>.flag.<name>).
struct StageCommon {
  std::string out;
  std::string model;
  std::string data_root;
  std::map<std::string, std::string> flags;
};

struct VqVaeStageOptions {
  StageCommon common;
  DataSplitOptions data;
  int epochs = 40;
  VqVaeTrainOptions train;
  VqVaeConfig config;
  bool resume = false;
  int64_t max_frames = 0;  // > 0: only the first N training frames (smoke tests)
  // > 0: no channel is normalised by a deviation below this (NormStats::Fit).
  double norm_floor = 0;
};

struct PolicyStageOptions {
  StageCommon common;
  std::string preset = "ours";
  std::string trainer = "rollout";  // or "ppo"
  RolloutTrainOptions rollout;
  PpoOptions ppo;
  PolicyConfig config;  // dim and latent come from the base checkpoint
  bool init = false;    // start from the base version's policy
  std::string publish;  // model name to publish under
  // > 0: this share of the training takes (by file) is held out of training
  // and model selection scores against it (held-out-take FD), not the
  // training clips.
  double select_fraction = 0;
};

struct ArStageOptions {
  StageCommon common;
  int window = 8, hidden = 256, layers = 2, steps = 3000, batch = 256;
  float lr = 1e-3f;
  uint64_t seed = 1;
  std::string publish;
};

struct PriorStageOptions {
  StageCommon common;
  TokenPriorTrainOptions train;
  int context = 4, hidden = 256;
};

absl::Status RunVqVaeStage(const VqVaeStageOptions& options);
absl::Status RunPolicyStage(const PolicyStageOptions& options);
absl::Status RunArStage(const ArStageOptions& options);
absl::Status RunPriorStage(const PriorStageOptions& options);

// Fits the output stage's statistics (model/output_stage.h: ranges, feet,
// blinks) from the newest version's training split and publishes them.
struct OutputStageOptions {
  StageCommon common;
  // Channels whose training deviation is below it are held at their mean
  // (FitOutputStats; 0: none).
  double hold_below = 0;
};
absl::Status RunOutputStage(const OutputStageOptions& options);

// Adds the training takes' token sequences and labels (tokens/label_library.h:
// what clips tokens, actions and styles play) to the newest version and
// publishes it. Runs shorter than `min_duration` frames are merged into the
// segment before (1: the takes' tokens exactly, the default: merging 4-frame
// flicker as the prior does loses fast motion, RESULTS §11).
struct LabelsStageOptions {
  StageCommon common;
  int min_duration = 1;
};
absl::Status RunLabelsStage(const LabelsStageOptions& options);

// Embeds the head-pose model at `head_model` (a model.ckpt of a face model
// trained with --head_only) in the newest version of a face model: its
// streams' HeadYaw/Pitch/Roll come from it (MotionModel::head()). The result
// is scored on the face takes paired with held-out head motion
// (data.head_from_body, the same split). Publishes under `publish` if set,
// else as the next version of --model. `head_tokens` / `head_top_k`: the
// streams' head tokens (kHeadSourceKey / kHeadTopKKey; empty / 0: the head
// model's default).
struct HeadStageOptions {
  StageCommon common;
  std::string head_model;
  std::string publish;
  std::string head_tokens;
  int head_top_k = 0;
};
absl::Status RunHeadStage(const HeadStageOptions& options);

// Measures every token source the newest version supports on its held-out
// takes — frames as a session streams them (policy, output stage, head model),
// PCA FD-5 + FD-10 against the test clips in raw units as undriven-eval
// scores them (bodies standardised), the mean of two rollout seeds — and
// records the best as the model's default (kDefaultSourceKey in
// engine/model/motion_model.h) with every source's numbers
// (eval.source.<name>.fd5 / .fd10 / .seed_spread). A source beats uniform
// tokens only by more than the two seeds' difference. Publishes a new version.
struct ModeStageOptions {
  StageCommon common;
  // 32 x 1,000 frames per candidate: with 8 the autoregressive candidates'
  // FD-5 moved by up to 30 % between neighbouring settings (RESULTS §7.1).
  int seqs = 32;
  int length = 1000;
};
absl::Status RunModeStage(const ModeStageOptions& options);

// `undriven-train all`: checks the data, then runs vqvae, prior, policy
// (rollout trainer), optional PPO fine-tuning, output and mode in a staging
// root (<out>/.train-<model>/), and publishes the result as one new version
// of <out>/<model> (a server watching <out> hot-loads it). `resume`: continue
// a staging root from its last finished stage (each stage's checkpoint says
// what it holds); without it an existing staging root is an error.
//
// `candidates` > 1: that many runs of vqvae..output, candidate i (1-based)
// with seed + i - 1 in <staging>/candidate-<i>/, `jobs` at a time on threads
// of their own; each is scored on the training takes the policy stage holds
// out (policy.select_fraction, required > 0): FD-5 + FD-10 as streamed, the
// better of uniform and data-frequency tokens, two rollout seeds. The best
// goes through `mode` and is published, with every candidate's score
// (train.all.candidate.<i>.*, train.all.chosen). Training runs of one recipe
// spread by up to 1.13x in held-out FD (RESULTS §7.6); this keeps one run
// from being hostage to one seed.
struct AllStageOptions {
  StageCommon common;
  VqVaeStageOptions vqvae;
  PriorStageOptions prior;
  PolicyStageOptions policy;
  int ppo_steps = 0;  // > 0: PPO fine-tuning from the rollout result
  LabelsStageOptions labels;
  OutputStageOptions output;
  ModeStageOptions mode;
  bool resume = false;
  int64_t min_train_frames = 3000;  // less is an error (100 s at 30 fps)
  int candidates = 1;
  int jobs = 1;
  // 1..candidates: train only that candidate in <staging>/candidate-<I> and
  // stop (one per machine or pod); a later run without it, with --resume,
  // finds the candidates done, scores them and publishes the best — the same
  // result as one machine training them all. Each candidate's folder is
  // locked (flock) while it trains, so that run waits for a candidate still
  // training elsewhere instead of training it twice. 0: every candidate.
  int only_candidate = 0;
};
absl::Status RunAllStages(const AllStageOptions& options);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_TOOLS_TRAIN_STAGES_H_
