// undriven-train: trains the models a checkpoint holds, one stage at a time.
//
//   undriven-train vqvae  --kind=face --out=models --model=face [--epochs=40] ...
//   undriven-train prior  --out=models --model=face
//   undriven-train policy --out=models --model=face [--preset=ours] [--trainer=rollout|ppo]
//   undriven-train ar     --out=models --model=face        (the continuous AR baseline)
//   undriven-train mode   --out=models --model=face        (measures the best token source)
//   undriven-train all    --kind=face --data=DIR --out=ROOT --model=NAME [--resume]
//
// Each run is deterministic for a seed and publishes the next version folder
// <out>/<model>/<N>/model.ckpt; `vqvae` saves its full state after every
// epoch (--resume continues from it). A flag that the stage does not use is
// an error. --help lists every flag; --flagfile reads more from a file.
#include <algorithm>
#include <cstdio>
#include <optional>
#include <set>
#include <string>
#include <thread>

#include "absl/flags/flag.h"
#include "absl/strings/str_cat.h"
#include "engine/tools/train_stages.h"
#include "engine/util/command_line.h"
#include "engine/util/thread_pool.h"

// Shared by the stages.
ABSL_FLAG(std::string, out, "",
          "model root to read the base version from and publish into (required)");
ABSL_FLAG(std::string, model, "", "model name under --out (required)");
ABSL_FLAG(std::string, data, "", "data root (default: $UNDRIVEN_DATA, else ../shared/data)");
ABSL_FLAG(uint64_t, seed, 1, "random seed (every stage)");
ABSL_FLAG(std::optional<int>, batch, std::nullopt, "batch size (vqvae 256, policy 128, ar 256)");
ABSL_FLAG(std::optional<double>, lr, std::nullopt,
          "learning rate (vqvae 0.001, policy 0.0002, ar 0.001)");
ABSL_FLAG(std::optional<int>, steps, std::nullopt, "training steps (policy 1500, ar 3000)");
ABSL_FLAG(int, hidden, 256, "hidden units per layer (vqvae, policy, ar)");
ABSL_FLAG(int, layers, 2, "hidden layers (vqvae, policy, ar)");
ABSL_FLAG(int, window, 8, "past frames the network sees (policy, ar)");
ABSL_FLAG(std::string, publish, "",
          "publish under this model name (policy: --model, ar: <model>-ar)");
// vqvae
ABSL_FLAG(std::string, kind, "", "vqvae: body (BVH) or face (Live Link Face CSV)");
ABSL_FLAG(double, fps, 30, "vqvae: resample the data to this frame rate");
ABSL_FLAG(double, test_fraction, 0.2, "vqvae: share of files held out for testing (split by file)");
ABSL_FLAG(uint64_t, split_seed, 1, "vqvae: seed of the train/test split");
ABSL_FLAG(bool, head_from_body, false,
          "vqvae, faces: head yaw/pitch/roll from the body mocap's Neck and Head (the face takes "
          "have none); later stages keep the setting");
ABSL_FLAG(bool, head_only, false,
          "vqvae, faces: a model of head motion alone (HeadYaw/Pitch/Roll from the body mocap, "
          "paired as --head_from_body pairs them); later stages keep the setting");
ABSL_FLAG(int, folds, 0,
          "vqvae, all: K-fold cross-validation by file (take): K >= 2 holds out fold --fold "
          "instead of --test_fraction (0: no folds); later stages keep the split");
ABSL_FLAG(int, fold, 0, "vqvae, all: the held-out fold, 0..K-1");
ABSL_FLAG(bool, mirror, false,
          "vqvae, all: add the left/right mirror image of every training clip (faces: Left and "
          "Right channels swapped, yaw and roll negated; bodies: the rig reflected, joints "
          "swapped with their _L/_R partners); later stages keep the setting, the held-out "
          "takes are never mirrored");
ABSL_FLAG(int, epochs, 40, "vqvae: training epochs");
ABSL_FLAG(int, latent, 16, "vqvae: latent dimension");
ABSL_FLAG(int, codebook, 64, "vqvae: codebook size K (the number of tokens)");
ABSL_FLAG(double, beta, 0.25, "vqvae: commitment weight");
ABSL_FLAG(bool, resume, false, "vqvae: continue from <out>/<model>/.train-vqvae.ckpt");
ABSL_FLAG(int64_t, max_frames, 0, "vqvae: use only the first N training frames (smoke tests)");
ABSL_FLAG(double, norm_floor, 0,
          "vqvae, all: the smallest deviation a channel is normalised by (0: its own, however "
          "small); near-constant channels otherwise weigh as much as moving ones, but with a "
          "floor they vary more than the data's (RESULTS 11.10; with --hold_below, 11.11)");
ABSL_FLAG(double, hold_below, 0,
          "output, all: channels whose training deviation is below this (raw units) are "
          "streamed at their training mean (0: none); with --norm_floor a model does not "
          "resolve them and would move them several times as much as the data (RESULTS 11.11)");
// policy
ABSL_FLAG(std::string, preset, "ours",
          "policy: reward configuration (paper Table 2): ours, norl (unroll 1), amp or ase");
ABSL_FLAG(std::string, trainer, "rollout", "policy: rollout (differentiable rollouts) or ppo");
ABSL_FLAG(std::optional<double>, w_real, std::nullopt,
          "policy: realism weight (overrides the preset)");
ABSL_FLAG(std::optional<double>, w_corr, std::nullopt,
          "policy: correspondence weight (overrides the preset)");
ABSL_FLAG(std::optional<double>, w_div, std::nullopt,
          "policy: diversity weight (overrides the preset)");
ABSL_FLAG(std::optional<int>, unroll, std::nullopt, "policy: rollout length U (48; norl: 1)");
ABSL_FLAG(double, disc_lr, 2e-4, "policy: discriminator learning rate");
ABSL_FLAG(double, gp, 5, "policy: R1 gradient penalty weight");
ABSL_FLAG(int, clip, 20, "policy: frames per random token in training rollouts");
ABSL_FLAG(double, data_token_prob, 0.5,
          "policy: share of rollouts that follow the data's own tokens");
ABSL_FLAG(std::string, corr_target, "token",
          "policy: what the correspondence term pulls a frame to: token (the token's decoded "
          "frame, the paper) or take (for rollouts following a take's tokens, the take's own "
          "frame; random tokens keep the token's)");
ABSL_FLAG(double, step_bound, 0,
          "policy, all: the per-channel step bound is the larger of 4x the RMS frame-to-frame "
          "change and 1.1x this quantile of |change| over the training frames (0: 4x RMS alone; "
          "1: the largest change)");
ABSL_FLAG(double, action_balance, 0,
          "policy, all: draw training windows (episode starts and the discriminator's real "
          "windows) with a clip's weight its action's share of the training frames to this "
          "power, negated (0: every window alike; 1: every action alike)");
ABSL_FLAG(int, eval_every, 100, "policy: steps between free-running evaluations (model selection)");
ABSL_FLAG(double, select_fraction, 0,
          "policy, all: hold this share of the training takes out of training and select the "
          "policy by its FD on them (0: select on the training clips)");
ABSL_FLAG(std::optional<int>, noise_dim, std::nullopt, "policy: noise dimension (16; amp: 0)");
ABSL_FLAG(int, noise_hold, 10, "policy: frames a noise sample is held");
ABSL_FLAG(bool, init, false,
          "policy: start from the newest version's policy (e.g. PPO after rollout)");
ABSL_FLAG(int, horizon, 32, "policy --trainer=ppo: steps per episode per iteration");
ABSL_FLAG(int, mini_epochs, 4, "policy --trainer=ppo: mini-epochs per iteration");
ABSL_FLAG(int, minibatch, 1024, "policy --trainer=ppo: minibatch size");
ABSL_FLAG(double, clip_ratio, 0.2, "policy --trainer=ppo: surrogate clip ratio");
ABSL_FLAG(double, sigma_scale, 0.3, "policy --trainer=ppo: action sigma in units of std(dx)");
ABSL_FLAG(double, value_lr, 1e-3, "policy --trainer=ppo: value net learning rate");
// prior
ABSL_FLAG(int, context, 4, "prior: segment tokens of history (1..64)");
ABSL_FLAG(int, prior_hidden, 256, "prior: hidden units");
ABSL_FLAG(int, prior_epochs, 30, "prior: training epochs");
ABSL_FLAG(int, min_duration, 4, "prior: shorter token runs are merged into the previous segment");
ABSL_FLAG(int, label_min_duration, 1,
          "labels: shorter token runs of a take are merged into the previous segment (1: the "
          "takes' tokens exactly; merging 4-frame flicker as the prior does loses fast motion: "
          "RESULTS §11)");
// head
ABSL_FLAG(std::string, head_model, "",
          "head: the head-pose model to embed (a model.ckpt trained with --head_only)");
ABSL_FLAG(std::string, head_tokens, "",
          "head: the streams' head tokens: uniform, data_frequency or autoregressive (empty: the "
          "head model's default)");
ABSL_FLAG(int, head_top_k, 0, "head: autoregressive head tokens' top-k (0: the head model's)");
// all
ABSL_FLAG(int, ppo_steps, 0, "all: PPO fine-tuning iterations after the rollout trainer (0: none)");
ABSL_FLAG(int, candidates, 1,
          "all: train this many candidates (seeds --seed, --seed + 1, ...) and keep the one with "
          "the lowest FD on held-out training takes (--select_fraction, default 0.2 then)");
ABSL_FLAG(int, jobs, 0,
          "all: candidates trained at once, a thread each (0: as many as there are cores, at most "
          "--candidates)");
ABSL_FLAG(int, candidate, 0,
          "all: train only candidate I (1..--candidates) in <out>/.train-<model>/candidate-I and "
          "stop: one per machine or pod (deploy/k8s/train-candidates.yaml); the same command "
          "without --candidate, with --resume, then scores them and publishes the best");
ABSL_FLAG(int, threads, 0,
          "vqvae, policy, all: threads a training step uses (0: every core; with `all --jobs=J`, "
          "the cores / J). The result does not depend on it: the batch is cut into 8 shards "
          "whatever the thread count, summed in order");
ABSL_FLAG(double, min_train_seconds, 100,
          "all: less training data than this (seconds of motion) is an error before training");

namespace undriven {
namespace {

constexpr char kUsage[] =
    "undriven-train: trains a model, one stage at a time; each stage publishes a new version.\n"
    "usage: undriven-train vqvae|prior|policy|ar|output|labels|mode|head|all --out=DIR "
    "--model=NAME "
    "[flags]\n"
    "  all     every stage for your own takes: data checks, vqvae, prior, policy, [PPO], output,\n"
    "          labels, mode, in <out>/.train-<model>/; publishes one servable version of "
    "<out>/<model>\n"
    "          (--resume continues an interrupted run; --candidates=N: N seeds, the one with\n"
    "          the lowest FD on held-out training takes kept)\n"
    "  vqvae   the token space (needs --kind); the first stage\n"
    "  prior   the autoregressive token prior, on the newest version\n"
    "  policy  the low-level policy, on the newest version\n"
    "  ar      the continuous autoregressive baseline, published as --publish (default "
    "<model>-ar)\n"
    "  output  what makes streamed frames valid (ranges, planted feet, blinks), fitted from the\n"
    "          newest version's training data\n"
    "  labels  the training takes' token sequences with their action / style / emotion labels\n"
    "          (what clips tokens and named actions play), on the newest version\n"
    "  head    embeds a head-pose model (--head_model, trained with --head_only) in the newest\n"
    "          face version: its streams take HeadYaw/Pitch/Roll from it (--publish: as another\n"
    "          model)\n"
    "  mode    scores each token source on the held-out takes as streamed and records the best\n"
    "          as the model's default (what sessions and the CLI get); the last stage";

// The flags each stage reads (besides out, model, data, seed).
const std::map<std::string, std::set<std::string>>& StageFlags() {
  static const auto* m = new std::map<std::string, std::set<std::string>>{
      {"vqvae", {"kind",   "fps",        "test_fraction",  "split_seed", "epochs", "batch",
                 "lr",     "latent",     "codebook",       "hidden",     "layers", "beta",
                 "resume", "max_frames", "head_from_body", "head_only",  "folds",  "fold",
                 "mirror", "threads",    "norm_floor"}},
      {"policy",
       {"preset",          "trainer",     "w_real",     "w_corr",         "w_div",       "steps",
        "batch",           "unroll",      "lr",         "disc_lr",        "gp",          "clip",
        "data_token_prob", "corr_target", "step_bound", "action_balance", "eval_every",  "window",
        "noise_dim",       "noise_hold",  "hidden",     "layers",         "publish",     "init",
        "horizon",         "mini_epochs", "minibatch",  "clip_ratio",     "sigma_scale", "value_lr",
        "select_fraction", "threads"}},
      {"ar", {"window", "hidden", "layers", "steps", "batch", "lr", "publish"}},
      {"prior", {"context", "prior_hidden", "prior_epochs", "min_duration"}},
      {"output", {"hold_below"}},
      {"labels", {"label_min_duration"}},
      {"head", {"head_model", "head_tokens", "head_top_k", "publish"}},
      {"mode", {}},
      {"all",
       {"kind",
        "fps",
        "test_fraction",
        "split_seed",
        "head_from_body",
        "head_only",
        "folds",
        "fold",
        "mirror",
        "epochs",
        "norm_floor",
        "hold_below",
        "codebook",
        "latent",
        "hidden",
        "layers",
        "steps",
        "unroll",
        "window",
        "noise_dim",
        "w_real",
        "w_corr",
        "w_div",
        "corr_target",
        "step_bound",
        "action_balance",
        "data_token_prob",
        "ppo_steps",
        "context",
        "prior_epochs",
        "min_duration",
        "label_min_duration",
        "resume",
        "min_train_seconds",
        "select_fraction",
        "candidates",
        "jobs",
        "threads",
        "candidate"}},
  };
  return *m;
}

absl::Status CheckStageFlags(const std::string& stage,
                             const std::map<std::string, std::string>& specified) {
  auto it = StageFlags().find(stage);
  if (it == StageFlags().end()) {
    return absl::InvalidArgumentError(
        absl::StrCat("unknown stage '", stage, "': must be ",
                     JoinChoices({"vqvae", "prior", "policy", "ar", "output", "labels", "mode",
                                  "head", "all"})));
  }
  for (const auto& [name, value] : specified) {
    if (name == "out" || name == "model" || name == "data" || name == "seed") continue;
    if (it->second.count(name) == 0) {
      return absl::InvalidArgumentError(
          absl::StrCat("--", name, " does not apply to stage '", stage, "'"));
    }
  }
  return absl::OkStatus();
}

absl::StatusOr<StageCommon> CommonFromFlags(const std::map<std::string, std::string>& specified) {
  StageCommon c;
  c.out = absl::GetFlag(FLAGS_out);
  c.model = absl::GetFlag(FLAGS_model);
  if (c.out.empty() || c.model.empty())
    return absl::InvalidArgumentError("--out and --model are required");
  c.data_root = DataRoot(absl::GetFlag(FLAGS_data));
  c.flags = specified;
  return c;
}

absl::StatusOr<VqVaeStageOptions> VqVaeFromFlags(StageCommon common) {
  VqVaeStageOptions o;
  o.common = std::move(common);
  absl::StatusOr<MotionKind> kind = ParseMotionKind(absl::GetFlag(FLAGS_kind));
  if (!kind.ok()) return absl::InvalidArgumentError(kind.status().message());
  o.data.kind = *kind;
  o.data.data_root = o.common.data_root;
  o.data.fps = absl::GetFlag(FLAGS_fps);
  o.data.test_fraction = absl::GetFlag(FLAGS_test_fraction);
  o.data.split_seed = absl::GetFlag(FLAGS_split_seed);
  o.data.head_from_body = absl::GetFlag(FLAGS_head_from_body);
  o.data.head_only = absl::GetFlag(FLAGS_head_only);
  o.data.folds = absl::GetFlag(FLAGS_folds);
  o.data.fold = absl::GetFlag(FLAGS_fold);
  o.data.mirror = absl::GetFlag(FLAGS_mirror);
  if (absl::Status s = CheckFolds(o.data); !s.ok()) return s;
  o.epochs = absl::GetFlag(FLAGS_epochs);
  o.train.batch = absl::GetFlag(FLAGS_batch).value_or(256);
  o.train.lr = static_cast<float>(absl::GetFlag(FLAGS_lr).value_or(1e-3));
  o.train.seed = absl::GetFlag(FLAGS_seed);
  const int threads = absl::GetFlag(FLAGS_threads);
  if (threads < 0) return absl::InvalidArgumentError("--threads must be >= 0 (0: every core)");
  o.train.threads = threads > 0 ? threads : ThreadPool::Cores();
  o.config.latent = absl::GetFlag(FLAGS_latent);
  o.config.codebook_size = absl::GetFlag(FLAGS_codebook);
  o.config.hidden = absl::GetFlag(FLAGS_hidden);
  o.config.layers = absl::GetFlag(FLAGS_layers);
  o.config.beta = static_cast<float>(absl::GetFlag(FLAGS_beta));
  o.resume = absl::GetFlag(FLAGS_resume);
  o.max_frames = absl::GetFlag(FLAGS_max_frames);
  o.norm_floor = absl::GetFlag(FLAGS_norm_floor);
  if (!(o.norm_floor >= 0)) return absl::InvalidArgumentError("--norm_floor must be >= 0");
  if (o.epochs < 1 || o.train.batch < 1 || !(o.train.lr > 0)) {
    return absl::InvalidArgumentError("--epochs, --batch and --lr must be positive");
  }
  return o;
}

absl::StatusOr<OutputStageOptions> OutputFromFlags(StageCommon common) {
  OutputStageOptions o;
  o.common = std::move(common);
  o.hold_below = absl::GetFlag(FLAGS_hold_below);
  if (!(o.hold_below >= 0)) return absl::InvalidArgumentError("--hold_below must be >= 0");
  return o;
}

// The preset's reward weights, rollout length and noise, then the flags that override them.
absl::Status ApplyPreset(const std::string& preset, PolicyStageOptions* o) {
  if (absl::Status s = CheckChoice("preset", preset, {"ours", "norl", "amp", "ase"}); !s.ok())
    return s;
  o->preset = preset;
  RewardWeights& w = o->rollout.weights;
  w = preset == "amp"   ? RewardWeights{1.0f, 0.0f, 0.0f}
      : preset == "ase" ? RewardWeights{1.0f, 0.0f, 0.5f}
                        : RewardWeights{1.0f, 1.0f, 0.5f};
  o->rollout.unroll =
      absl::GetFlag(FLAGS_unroll).value_or(preset == "norl" ? 1 : o->rollout.unroll);
  o->config.noise_dim =
      absl::GetFlag(FLAGS_noise_dim).value_or(preset == "amp" ? 0 : o->config.noise_dim);
  w.real = static_cast<float>(absl::GetFlag(FLAGS_w_real).value_or(w.real));
  w.corr = static_cast<float>(absl::GetFlag(FLAGS_w_corr).value_or(w.corr));
  w.div = static_cast<float>(absl::GetFlag(FLAGS_w_div).value_or(w.div));
  return absl::OkStatus();
}

absl::StatusOr<PolicyStageOptions> PolicyFromFlags(StageCommon common) {
  PolicyStageOptions o;
  o.common = std::move(common);
  if (absl::Status s = ApplyPreset(absl::GetFlag(FLAGS_preset), &o); !s.ok()) return s;
  RolloutTrainOptions& r = o.rollout;
  r.steps = absl::GetFlag(FLAGS_steps).value_or(r.steps);
  r.batch = absl::GetFlag(FLAGS_batch).value_or(r.batch);
  r.lr = static_cast<float>(absl::GetFlag(FLAGS_lr).value_or(r.lr));
  r.disc_lr = static_cast<float>(absl::GetFlag(FLAGS_disc_lr));
  r.gradient_penalty = static_cast<float>(absl::GetFlag(FLAGS_gp));
  r.clip = absl::GetFlag(FLAGS_clip);
  r.data_token_prob = static_cast<float>(absl::GetFlag(FLAGS_data_token_prob));
  const std::string corr_target = absl::GetFlag(FLAGS_corr_target);
  if (absl::Status s = CheckChoice("corr_target", corr_target, {"token", "take"}); !s.ok())
    return s;
  r.corr_target = corr_target == "take" ? CorrTarget::kTake : CorrTarget::kToken;
  r.step_bound_quantile = absl::GetFlag(FLAGS_step_bound);
  if (!(r.step_bound_quantile >= 0 && r.step_bound_quantile <= 1))
    return absl::InvalidArgumentError("--step_bound must be a quantile in [0, 1]");
  r.action_balance = absl::GetFlag(FLAGS_action_balance);
  if (!(r.action_balance >= 0 && r.action_balance <= 1))
    return absl::InvalidArgumentError("--action_balance must be a power in [0, 1]");
  r.seed = absl::GetFlag(FLAGS_seed);
  r.eval_every = absl::GetFlag(FLAGS_eval_every);
  const int threads = absl::GetFlag(FLAGS_threads);
  if (threads < 0) return absl::InvalidArgumentError("--threads must be >= 0 (0: every core)");
  r.threads = threads > 0 ? threads : ThreadPool::Cores();
  o.config.window = absl::GetFlag(FLAGS_window);
  o.config.noise_hold = absl::GetFlag(FLAGS_noise_hold);
  o.config.hidden = absl::GetFlag(FLAGS_hidden);
  o.config.layers = absl::GetFlag(FLAGS_layers);
  o.trainer = absl::GetFlag(FLAGS_trainer);
  if (absl::Status s = CheckChoice("trainer", o.trainer, {"rollout", "ppo"}); !s.ok()) return s;
  o.ppo.horizon = absl::GetFlag(FLAGS_horizon);
  o.ppo.mini_epochs = absl::GetFlag(FLAGS_mini_epochs);
  o.ppo.minibatch = absl::GetFlag(FLAGS_minibatch);
  o.ppo.clip = static_cast<float>(absl::GetFlag(FLAGS_clip_ratio));
  o.ppo.sigma_scale = static_cast<float>(absl::GetFlag(FLAGS_sigma_scale));
  o.ppo.value_lr = static_cast<float>(absl::GetFlag(FLAGS_value_lr));
  o.init = absl::GetFlag(FLAGS_init);
  o.publish = absl::GetFlag(FLAGS_publish).empty() ? o.common.model : absl::GetFlag(FLAGS_publish);
  o.select_fraction = absl::GetFlag(FLAGS_select_fraction);
  if (!(o.select_fraction >= 0 && o.select_fraction < 1))
    return absl::InvalidArgumentError("--select_fraction must be in [0, 1)");
  if (r.steps < 1 || r.batch < 1 || r.unroll < 1 || r.eval_every < 1) {
    return absl::InvalidArgumentError(
        "--steps, --batch, --unroll and --eval_every must be positive");
  }
  return o;
}

absl::StatusOr<ArStageOptions> ArFromFlags(StageCommon common) {
  ArStageOptions o;
  o.common = std::move(common);
  o.window = absl::GetFlag(FLAGS_window);
  o.hidden = absl::GetFlag(FLAGS_hidden);
  o.layers = absl::GetFlag(FLAGS_layers);
  o.steps = absl::GetFlag(FLAGS_steps).value_or(3000);
  o.batch = absl::GetFlag(FLAGS_batch).value_or(256);
  o.lr = static_cast<float>(absl::GetFlag(FLAGS_lr).value_or(1e-3));
  o.seed = absl::GetFlag(FLAGS_seed);
  o.publish =
      absl::GetFlag(FLAGS_publish).empty() ? o.common.model + "-ar" : absl::GetFlag(FLAGS_publish);
  if (o.window < 1 || o.hidden < 1 || o.layers < 0 || o.steps < 1 || o.batch < 1) {
    return absl::InvalidArgumentError("--window, --hidden, --steps and --batch must be positive");
  }
  return o;
}

absl::StatusOr<PriorStageOptions> PriorFromFlags(StageCommon common) {
  PriorStageOptions o;
  o.common = std::move(common);
  o.train.epochs = absl::GetFlag(FLAGS_prior_epochs);
  o.train.seed = absl::GetFlag(FLAGS_seed);
  o.train.min_duration = absl::GetFlag(FLAGS_min_duration);
  o.context = absl::GetFlag(FLAGS_context);
  o.hidden = absl::GetFlag(FLAGS_prior_hidden);
  if (o.context < 1 || o.context > 64 || o.hidden < 1 || o.train.epochs < 1) {
    return absl::InvalidArgumentError(
        "--context must be 1..64, --prior_hidden and --prior_epochs positive");
  }
  return o;
}

// `all`: each stage's options from the same flags, with the shipped models'
// recipe (models/train_defaults.sh) as the defaults.
absl::StatusOr<AllStageOptions> AllFromFlags(StageCommon common,
                                             const std::map<std::string, std::string>& specified) {
  AllStageOptions o;
  o.common = common;
  absl::StatusOr<VqVaeStageOptions> v = VqVaeFromFlags(common);
  if (!v.ok()) return v.status();
  o.vqvae = *std::move(v);
  o.vqvae.resume = false;  // `all` decides from the staging root
  // The VQ-VAE trains 40 epochs on faces, 30 on bodies, unless told.
  if (specified.count("epochs") == 0)
    o.vqvae.epochs = o.vqvae.data.kind == MotionKind::kBody ? 30 : 40;
  absl::StatusOr<PriorStageOptions> p = PriorFromFlags(common);
  if (!p.ok()) return p.status();
  o.prior = *std::move(p);
  absl::StatusOr<PolicyStageOptions> pol = PolicyFromFlags(common);
  if (!pol.ok()) return pol.status();
  o.policy = *std::move(pol);
  o.policy.rollout.unroll = absl::GetFlag(FLAGS_unroll).value_or(48);
  o.ppo_steps = absl::GetFlag(FLAGS_ppo_steps);
  if (o.ppo_steps < 0) return absl::InvalidArgumentError("--ppo_steps must be >= 0");
  o.mode.common = common;
  absl::StatusOr<OutputStageOptions> out = OutputFromFlags(common);
  if (!out.ok()) return out.status();
  o.output = *std::move(out);
  o.labels.common = common;
  o.labels.min_duration = absl::GetFlag(FLAGS_label_min_duration);
  if (o.labels.min_duration < 1) return absl::InvalidArgumentError("--label_min_duration >= 1");
  o.resume = absl::GetFlag(FLAGS_resume);
  const double min_s = absl::GetFlag(FLAGS_min_train_seconds);
  if (!(min_s >= 0)) return absl::InvalidArgumentError("--min_train_seconds must be >= 0");
  o.min_train_frames = static_cast<int64_t>(min_s * o.vqvae.data.fps);
  o.candidates = absl::GetFlag(FLAGS_candidates);
  if (o.candidates < 1 || o.candidates > 16)
    return absl::InvalidArgumentError("--candidates must be 1..16");
  if (o.candidates > 1 && specified.count("select_fraction") == 0) o.policy.select_fraction = 0.2;
  const int jobs = absl::GetFlag(FLAGS_jobs);
  if (jobs < 0) return absl::InvalidArgumentError("--jobs must be >= 0 (0: one per core)");
  o.jobs = jobs > 0
               ? jobs
               : std::max(1, std::min<int>(o.candidates,
                                           static_cast<int>(std::thread::hardware_concurrency())));
  o.only_candidate = absl::GetFlag(FLAGS_candidate);
  // One candidate per process has the machine's cores to itself.
  if (o.only_candidate > 0) o.jobs = 1;
  // Candidates side by side share the cores: no 2 x 2 threads on 2 cores.
  if (specified.count("threads") == 0) {
    o.policy.rollout.threads = std::max(1, ThreadPool::Cores() / o.jobs);
    o.vqvae.train.threads = o.policy.rollout.threads;
  }
  return o;
}

template <typename Options>
absl::Status BuildAndRun(absl::StatusOr<Options> o, absl::Status (*run)(const Options&)) {
  if (!o.ok()) return o.status();
  return run(*o);
}

absl::Status Run(const std::string& stage, const std::map<std::string, std::string>& specified) {
  if (absl::Status s = CheckStageFlags(stage, specified); !s.ok()) return s;
  absl::StatusOr<StageCommon> common = CommonFromFlags(specified);
  if (!common.ok()) return common.status();
  if (stage == "vqvae") return BuildAndRun(VqVaeFromFlags(*common), &RunVqVaeStage);
  if (stage == "policy") return BuildAndRun(PolicyFromFlags(*common), &RunPolicyStage);
  if (stage == "ar") return BuildAndRun(ArFromFlags(*common), &RunArStage);
  if (stage == "output") return BuildAndRun(OutputFromFlags(*std::move(common)), &RunOutputStage);
  if (stage == "labels") {
    return RunLabelsStage(
        LabelsStageOptions{*std::move(common), absl::GetFlag(FLAGS_label_min_duration)});
  }
  if (stage == "mode") return RunModeStage(ModeStageOptions{*std::move(common)});
  if (stage == "head") {
    return RunHeadStage(HeadStageOptions{
        *std::move(common), absl::GetFlag(FLAGS_head_model), absl::GetFlag(FLAGS_publish),
        absl::GetFlag(FLAGS_head_tokens), absl::GetFlag(FLAGS_head_top_k)});
  }
  if (stage == "all") return BuildAndRun(AllFromFlags(*common, specified), &RunAllStages);
  return BuildAndRun(PriorFromFlags(*common), &RunPriorStage);
}

}  // namespace
}  // namespace undriven

int main(int argc, char** argv) {
  const undriven::ParsedCommandLine cl =
      undriven::ParseCommandLineOrExit(argc, argv, undriven::kUsage);
  if (cl.positional.size() != 1) {
    return undriven::ExitCode(
        "undriven-train",
        absl::InvalidArgumentError(
            "expected one stage: vqvae, prior, policy, ar, output, labels, mode or all "
            "(--help)"));
  }
  return undriven::ExitCode("undriven-train", undriven::Run(cl.positional[0], cl.specified));
}
