// undriven-train: trains the models a checkpoint holds, one stage at a time.
//
//   undriven-train vqvae --kind=face --out=models --model=face [--epochs=40] ...
//
// Stages: `vqvae` (the token space, paper sec. 4.1). The low-level policy and
// token-prior stages extend the same checkpoint (see the issues).
//
// The run is deterministic for a seed. After every epoch the full training
// state goes to <out>/<model>/.train-vqvae.ckpt (written atomically);
// --resume continues from it. At the end the model is published as the next
// version folder <out>/<model>/<N>/model.ckpt.
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <string>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "engine/checkpoint/checkpoint.h"
#include "engine/checkpoint/model_dir.h"
#include "engine/policy/ar_baseline.h"
#include "engine/policy/ppo_trainer.h"
#include "engine/policy/rollout_trainer.h"
#include "engine/tokens/token_source.h"
#include "engine/tools/flags.h"
#include "engine/tools/load_data.h"
#include "engine/vqvae/trainer.h"
#include "engine/vqvae/vqvae.h"

namespace undriven {
namespace {

constexpr char kUsage[] =
    "usage: undriven-train vqvae|policy|prior --kind=body|face --out=DIR --model=NAME [flags]\n"
    "stage vqvae (the token space):\n"
    "  --data=DIR          data root (default $UNDRIVEN_DATA or ../shared/data)\n"
    "  --config=FILE       'name = value' lines supplying any flag below\n"
    "  --fps=30 --test_fraction=0.2 --split_seed=1\n"
    "  --epochs=40 --batch=256 --lr=0.001 --seed=1\n"
    "  --latent=16 --codebook=64 --hidden=256 --layers=2 --beta=0.25\n"
    "  --resume            continue from <out>/<model>/.train-vqvae.ckpt\n"
    "  --max_frames=N      use only the first N training frames (smoke tests)\n"
    "stage policy (low-level policy, differentiable-rollout trainer), on the newest version:\n"
    "  --preset=ours|norl|amp|ase  reward configuration (paper Table 2); norl = unroll 1\n"
    "  --steps=1500 --batch=128 --unroll=48 --lr=0.0002 --disc_lr=0.0002 --gp=5\n"
    "  --w_real --w_corr --w_div (override the preset) --window=8 --noise_dim=16 --noise_hold=10\n"
    "  --hidden=256 --layers=2 --clip=20 --data_token_prob=0.5 --eval_every=100 --publish=NAME\n"
    "  --trainer=rollout|ppo  (ppo: --horizon=32 --mini_epochs=4 --minibatch=1024 --clip_ratio=0.2\n"
    "                          --sigma_scale=0.3 --value_lr=0.001 --init: start from the newest version's policy)\n"
    "stage ar (continuous autoregressive baseline), on the newest version, published as --publish:\n"
    "  --window=8 --hidden=256 --layers=2 --steps=3000 --batch=256 --lr=0.001\n"
    "stage prior (autoregressive token prior), on the newest version:\n"
    "  --context=4 --prior_hidden=256 --prior_epochs=30 --min_duration=4\n";

int Fail(const absl::Status& s) {
  std::fprintf(stderr, "undriven-train: %s\n", std::string(s.message()).c_str());
  return s.code() == absl::StatusCode::kInvalidArgument ? 2 : 1;
}

int RunVqVae(Flags& flags) {
  absl::StatusOr<MotionKind> kind = ParseMotionKind(flags.Str("kind", ""));
  if (!kind.ok()) return Fail(kind.status());
  const std::string out = flags.Str("out", "");
  const std::string model_name = flags.Str("model", "");
  if (out.empty() || model_name.empty()) return Fail(absl::InvalidArgumentError("--out and --model are required"));
  DataSplitOptions dopt;
  dopt.kind = *kind;
  dopt.data_root = DataRoot(flags.Str("data", ""));
  dopt.fps = flags.Double("fps", 30);
  dopt.test_fraction = flags.Double("test_fraction", 0.2);
  dopt.split_seed = static_cast<uint64_t>(flags.Int("split_seed", 1));
  const int epochs = static_cast<int>(flags.Int("epochs", 40));
  VqVaeTrainOptions topt;
  topt.batch = static_cast<int>(flags.Int("batch", 256));
  topt.lr = static_cast<float>(flags.Double("lr", 1e-3));
  topt.seed = static_cast<uint64_t>(flags.Int("seed", 1));
  VqVaeConfig vc;
  vc.latent = static_cast<int>(flags.Int("latent", 16));
  vc.codebook_size = static_cast<int>(flags.Int("codebook", 64));
  vc.hidden = static_cast<int>(flags.Int("hidden", 256));
  vc.layers = static_cast<int>(flags.Int("layers", 2));
  vc.beta = static_cast<float>(flags.Double("beta", 0.25));
  const bool resume = flags.Bool("resume", false);
  const int64_t max_frames = flags.Int("max_frames", 0);
  if (!flags.status().ok()) return Fail(flags.status());
  if (epochs < 1 || topt.batch < 1 || !(topt.lr > 0)) {
    return Fail(absl::InvalidArgumentError("--epochs, --batch and --lr must be positive"));
  }

  auto t_load = std::chrono::steady_clock::now();
  absl::StatusOr<LoadedSplit> data = LoadAndSplit(dopt);
  if (!data.ok()) return Fail(data.status());
  Checkpoint ckpt;
  ckpt.model_type = "vqvae";
  ckpt.spec = data->dataset.spec;
  ckpt.norm = NormStats::Fit(data->split.train);
  Eigen::MatrixXf train = ConcatFrames(data->split.train);
  ckpt.norm.Normalize(&train);
  if (max_frames > 0 && train.cols() > max_frames) train.conservativeResize(Eigen::NoChange, max_frames);
  std::printf("data: %s, %zu train clips (%lld frames), %zu test clips, d=%d, %d lost rows, %.1fs\n",
              dopt.data_root.c_str(), data->split.train.size(), static_cast<long long>(train.cols()),
              data->split.test.size(), ckpt.spec.dim(), data->dataset.lost_rows,
              std::chrono::duration<double>(std::chrono::steady_clock::now() - t_load).count());
  if (train.cols() < topt.batch) return Fail(absl::InvalidArgumentError("fewer training frames than one batch"));
  vc.dim = ckpt.spec.dim();
  if (absl::Status s = vc.Validate(); !s.ok()) return Fail(s);

  Rng init_rng(topt.seed);
  VqVae model(vc, &init_rng);
  VqVaeTrainer trainer(&model, topt);
  const std::string state_path = absl::StrCat(out, "/", model_name, "/.train-vqvae.ckpt");
  if (resume) {
    absl::StatusOr<Checkpoint> state = ReadCheckpointFile(state_path);
    if (!state.ok()) return Fail(state.status());
    if (state->spec.names != ckpt.spec.names) {
      return Fail(absl::InvalidArgumentError(absl::StrCat(state_path, ": trained on other features")));
    }
    absl::StatusOr<VqVae> m = VqVae::FromCheckpoint(*state);
    if (!m.ok()) return Fail(m.status());
    model = *std::move(m);
    trainer = VqVaeTrainer(&model, topt);
    if (absl::Status s = trainer.LoadState(*state); !s.ok()) return Fail(s);
    std::printf("resumed from %s after epoch %d\n", state_path.c_str(), trainer.epochs_done());
  }
  // Record how this model was made, so the version folder says it all.
  for (const auto& [k, v] : flags.values()) ckpt.config["train.flag." + k] = v;
  ckpt.config["data.fps"] = absl::StrCat(dopt.fps);
  ckpt.config["data.test_fraction"] = absl::StrCat(dopt.test_fraction);
  ckpt.config["data.split_seed"] = absl::StrCat(dopt.split_seed);
  ckpt.config["data.kind"] = MotionKindName(dopt.kind);

  std::filesystem::create_directories(absl::StrCat(out, "/", model_name));
  auto t0 = std::chrono::steady_clock::now();
  const int first = trainer.epochs_done();
  VqVaeEpochStats last;
  for (int e = first; e < epochs; ++e) {
    last = trainer.RunEpoch(train);
    double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    double eta = elapsed / (e + 1 - first) * (epochs - e - 1);
    std::printf("epoch %d/%d loss %.4f recon %.4f commit %.4f codes %d/%d (%.0f%%) perplexity %.1f "
                "reseeded %d | %.0f frames/s, %.1fs, eta %.0fs\n",
                last.epoch, epochs, last.train_loss, last.recon_mse, last.commit_mse, last.codes_used,
                vc.codebook_size, 100 * last.usage, last.perplexity, last.reseeded,
                last.frames_per_second, last.seconds, eta);
    std::fflush(stdout);
    Checkpoint state = ckpt;
    model.SaveTo(&state);
    trainer.SaveState(&state);
    if (absl::Status s = WriteCheckpointFile(state_path, state); !s.ok()) return Fail(s);
  }
  {
    Eigen::MatrixXf test = ConcatFrames(data->split.test);
    ckpt.norm.Normalize(&test);
    VqVaeEpochStats t = EvaluateVqVae(model, test);
    std::printf("test: recon %.4f commit %.4f codes %d/%d (%.0f%%) perplexity %.1f over %lld frames\n",
                t.recon_mse, t.commit_mse, t.codes_used, vc.codebook_size, 100 * t.usage, t.perplexity,
                static_cast<long long>(test.cols()));
    ckpt.config["train.vqvae.test_recon_mse"] = absl::StrCat(t.recon_mse);
  }
  model.SaveTo(&ckpt);
  ckpt.config["train.vqvae.epochs_done"] = absl::StrCat(trainer.epochs_done());
  ckpt.config["train.vqvae.final_usage"] = absl::StrCat(last.usage);
  ckpt.config["train.vqvae.final_recon_mse"] = absl::StrCat(last.recon_mse);
  absl::StatusOr<int64_t> v = PublishVersion(out, model_name, 0, ckpt);
  if (!v.ok()) return Fail(v.status());
  std::printf("published %s\n", VersionPath(out, model_name, *v).c_str());
  return 0;
}


// The newest version of <out>/<model> and its training split, normalised with
// the checkpoint's statistics.
struct Base {
  LoadedCheckpoint loaded;
  LoadedSplit data;
};

absl::StatusOr<Base> LoadBase(Flags& flags, const std::string& out, const std::string& model_name) {
  Base b;
  absl::StatusOr<LoadedCheckpoint> l = ReadLatestVersion(out, model_name);
  if (!l.ok()) return l.status();
  b.loaded = *std::move(l);
  const Checkpoint& c = b.loaded.checkpoint;
  DataSplitOptions dopt;
  dopt.kind = c.spec.kind;
  dopt.data_root = DataRoot(flags.Str("data", ""));
  absl::StatusOr<double> fps = c.GetDouble("data.fps"), tf = c.GetDouble("data.test_fraction");
  absl::StatusOr<int64_t> ss = c.GetInt("data.split_seed");
  if (!fps.ok() || !tf.ok() || !ss.ok()) return absl::InvalidArgumentError("base checkpoint lacks its data.* split settings");
  dopt.fps = *fps;
  dopt.test_fraction = *tf;
  dopt.split_seed = static_cast<uint64_t>(*ss);
  absl::StatusOr<LoadedSplit> d = LoadAndSplit(dopt);
  if (!d.ok()) return d.status();
  b.data = *std::move(d);
  if (b.data.dataset.spec.names != c.spec.names) {
    return absl::InvalidArgumentError("the data's features differ from the checkpoint's");
  }
  for (auto* clips : {&b.data.split.train, &b.data.split.test}) {
    for (MotionClip& m : *clips) c.norm.Normalize(&m.frames);
  }
  return b;
}

int Publish(const std::string& out, const std::string& name, const Checkpoint& ckpt) {
  absl::StatusOr<int64_t> v = PublishVersion(out, name, 0, ckpt);
  if (!v.ok()) return Fail(v.status());
  std::printf("published %s\n", VersionPath(out, name, *v).c_str());
  return 0;
}

int RunPolicy(Flags& flags) {
  const std::string out = flags.Str("out", ""), model_name = flags.Str("model", "");
  if (out.empty() || model_name.empty()) return Fail(absl::InvalidArgumentError("--out and --model are required"));
  const std::string preset = flags.Str("preset", "ours");
  RolloutTrainOptions o;
  PolicyConfig pc;
  if (preset == "ours") {
    o.weights = {1.0f, 1.0f, 0.5f};
  } else if (preset == "norl") {
    o.weights = {1.0f, 1.0f, 0.5f};
    o.unroll = 1;
  } else if (preset == "amp") {
    o.weights = {1.0f, 0.0f, 0.0f};
    pc.noise_dim = 0;
  } else if (preset == "ase") {
    o.weights = {1.0f, 0.0f, 0.5f};
  } else {
    return Fail(absl::InvalidArgumentError("--preset must be ours, norl, amp or ase"));
  }
  o.weights.real = static_cast<float>(flags.Double("w_real", o.weights.real));
  o.weights.corr = static_cast<float>(flags.Double("w_corr", o.weights.corr));
  o.weights.div = static_cast<float>(flags.Double("w_div", o.weights.div));
  o.steps = static_cast<int>(flags.Int("steps", o.steps));
  o.batch = static_cast<int>(flags.Int("batch", o.batch));
  o.unroll = static_cast<int>(flags.Int("unroll", o.unroll));
  o.lr = static_cast<float>(flags.Double("lr", o.lr));
  o.disc_lr = static_cast<float>(flags.Double("disc_lr", o.disc_lr));
  o.gradient_penalty = static_cast<float>(flags.Double("gp", o.gradient_penalty));
  o.clip = static_cast<int>(flags.Int("clip", o.clip));
  o.data_token_prob = static_cast<float>(flags.Double("data_token_prob", o.data_token_prob));
  o.seed = static_cast<uint64_t>(flags.Int("seed", 1));
  o.eval_every = static_cast<int>(flags.Int("eval_every", o.eval_every));
  pc.window = static_cast<int>(flags.Int("window", pc.window));
  pc.noise_dim = static_cast<int>(flags.Int("noise_dim", pc.noise_dim));
  pc.noise_hold = static_cast<int>(flags.Int("noise_hold", pc.noise_hold));
  pc.hidden = static_cast<int>(flags.Int("hidden", pc.hidden));
  pc.layers = static_cast<int>(flags.Int("layers", pc.layers));
  const std::string publish = flags.Str("publish", model_name);
  if (!flags.status().ok()) return Fail(flags.status());
  if (o.steps < 1 || o.batch < 1 || o.unroll < 1 || o.eval_every < 1) {
    return Fail(absl::InvalidArgumentError("--steps, --batch, --unroll and --eval_every must be positive"));
  }
  absl::StatusOr<Base> base = LoadBase(flags, out, model_name);
  if (!base.ok()) return Fail(base.status());
  Checkpoint ckpt = base->loaded.checkpoint;
  absl::StatusOr<VqVae> vq = VqVae::FromCheckpoint(ckpt);
  if (!vq.ok()) return Fail(vq.status());
  pc.dim = ckpt.spec.dim();
  pc.latent = vq->config().latent;
  if (absl::Status s = pc.Validate(); !s.ok()) return Fail(s);
  o.standardize_pca = ckpt.spec.kind == MotionKind::kBody;
  auto vqp = std::make_shared<const VqVae>(*std::move(vq));
  std::printf("policy %s from %s (version %lld): %zu train clips, input %d, preset %s, U=%d, B=%d, %d steps\n",
              publish.c_str(), base->loaded.path.c_str(), static_cast<long long>(base->loaded.version),
              base->data.split.train.size(), pc.input_dim(), preset.c_str(), o.unroll, o.batch, o.steps);
  const std::string which = flags.Str("trainer", "rollout");
  PpoOptions ppo;
  ppo.horizon = static_cast<int>(flags.Int("horizon", ppo.horizon));
  ppo.mini_epochs = static_cast<int>(flags.Int("mini_epochs", ppo.mini_epochs));
  ppo.minibatch = static_cast<int>(flags.Int("minibatch", ppo.minibatch));
  ppo.clip = static_cast<float>(flags.Double("clip_ratio", ppo.clip));
  ppo.sigma_scale = static_cast<float>(flags.Double("sigma_scale", ppo.sigma_scale));
  ppo.value_lr = static_cast<float>(flags.Double("value_lr", ppo.value_lr));
  const bool init = flags.Bool("init", false);
  if (!flags.status().ok()) return Fail(flags.status());
  if (which != "rollout" && which != "ppo") return Fail(absl::InvalidArgumentError("--trainer must be rollout or ppo"));
  std::unique_ptr<RolloutTrainer> rollout;
  std::unique_ptr<PpoTrainer> ppo_trainer;
  PolicyTrainerBase* trainer;
  if (which == "ppo") {
    ppo_trainer = std::make_unique<PpoTrainer>(pc, vqp, &base->data.split.train, o, ppo);
    trainer = ppo_trainer.get();
  } else {
    rollout = std::make_unique<RolloutTrainer>(pc, vqp, &base->data.split.train, o);
    trainer = rollout.get();
  }
  if (init) {
    absl::StatusOr<std::shared_ptr<const LowLevelPolicy>> from = LowLevelPolicy::FromCheckpoint(ckpt);
    if (!from.ok()) return Fail(from.status());
    if (absl::Status st = trainer->InitPolicy(**from); !st.ok()) return Fail(st);
    std::printf("initialised the policy from %s\n", base->loaded.path.c_str());
  }
  auto t0 = std::chrono::steady_clock::now();
  int collapse_streak = 0;
  for (int s = 1; s <= o.steps; ++s) {
    RolloutStepStats st;
    std::string extra;
    if (ppo_trainer) {
      PpoStepStats ps = ppo_trainer->Step();
      st = ps.base;
      extra = absl::StrFormat(" | reward %.3f value loss %.4f entropy %.1f clipped %.2f terminated %.2f", ps.reward,
                              ps.value_loss, ps.entropy, ps.clip_fraction, ps.terminated);
    } else {
      st = rollout->Step();
    }
    double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (s % 10 == 0 || s == 1) {
      std::printf("step %d/%d real %.3f corr %.3f div %.3f | D loss %.3f acc real %.2f fake %.2f | enc %.3f | hit %.3f "
                  "|a| %.3f%s | %.2f steps/s eta %.0fs\n",
                  s, o.steps, st.loss_real, st.loss_corr, st.loss_div, st.disc_loss, st.disc_acc_real, st.disc_acc_fake,
                  st.enc_loss, st.hit, st.action_mag, extra.c_str(), st.steps_per_s, elapsed / s * (o.steps - s));
      std::fflush(stdout);
    }
    const bool d_wins = st.disc_acc_real > 0.98 && st.disc_acc_fake > 0.98;
    collapse_streak = (d_wins || st.action_mag < 1e-3) ? collapse_streak + 1 : 0;
    if (collapse_streak == 50) {
      std::printf("COLLAPSE at step %d: %s for 50 steps; keeping the best evaluated policy\n", s,
                  d_wins ? "discriminator accuracy > 0.98 on real and generated" : "actions ~ 0");
    }
    if (s % o.eval_every == 0 || s == o.steps) {
      RolloutEvalStats ev = trainer->Evaluate();
      std::printf("eval step %d: %d x %d free-running frames: FD-5 %.4f vel FD-5 %.4f hit %.3f at range guard %.4f%s\n",
                  s, o.eval_seqs, o.eval_length, ev.fd5, ev.vel_fd5, ev.hit, ev.out_of_range, ev.best ? " (best)" : "");
      std::fflush(stdout);
    }
  }
  std::shared_ptr<const LowLevelPolicy> best = trainer->Best();
  best->SaveTo(&ckpt);
  trainer->discriminator().SaveTo(&ckpt.tensors);
  ckpt.model_type = "policy";
  for (const auto& [k, v] : flags.values()) ckpt.config["train.policy.flag." + k] = v;
  ckpt.config["train.policy.seconds"] =
      absl::StrCat(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  return Publish(out, publish, ckpt);
}

int RunAr(Flags& flags) {
  const std::string out = flags.Str("out", ""), model_name = flags.Str("model", "");
  if (out.empty() || model_name.empty()) return Fail(absl::InvalidArgumentError("--out and --model are required"));
  const int window = static_cast<int>(flags.Int("window", 8)), hidden = static_cast<int>(flags.Int("hidden", 256)),
            layers = static_cast<int>(flags.Int("layers", 2)), steps = static_cast<int>(flags.Int("steps", 3000)),
            batch = static_cast<int>(flags.Int("batch", 256));
  const float lr = static_cast<float>(flags.Double("lr", 1e-3));
  const uint64_t seed = static_cast<uint64_t>(flags.Int("seed", 1));
  const std::string publish = flags.Str("publish", model_name + "-ar");
  if (!flags.status().ok()) return Fail(flags.status());
  if (window < 1 || hidden < 1 || layers < 0 || steps < 1 || batch < 1) return Fail(absl::InvalidArgumentError("bad ar settings"));
  absl::StatusOr<Base> base = LoadBase(flags, out, model_name);
  if (!base.ok()) return Fail(base.status());
  Checkpoint ckpt;
  ckpt.model_type = "ar";
  ckpt.spec = base->loaded.checkpoint.spec;
  ckpt.norm = base->loaded.checkpoint.norm;
  for (const char* k : {"data.fps", "data.test_fraction", "data.split_seed", "data.kind"}) {
    ckpt.config[k] = base->loaded.checkpoint.config[k];
  }
  Rng rng(seed);
  ArBaseline ar(ckpt.spec.dim(), window, hidden, layers, &rng);
  auto t0 = std::chrono::steady_clock::now();
  double mse = ar.Train(base->data.split.train, steps, batch, lr, seed);
  std::printf("ar: final teacher-forced MSE %.5f (normalised), %.1fs\n", mse,
              std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  ar.SaveTo(&ckpt);
  for (const auto& [k, v] : flags.values()) ckpt.config["train.ar.flag." + k] = v;
  return Publish(out, publish, ckpt);
}

int RunPrior(Flags& flags) {
  const std::string out = flags.Str("out", ""), model_name = flags.Str("model", "");
  if (out.empty() || model_name.empty()) return Fail(absl::InvalidArgumentError("--out and --model are required"));
  TokenPriorTrainOptions o;
  o.epochs = static_cast<int>(flags.Int("prior_epochs", o.epochs));
  o.seed = static_cast<uint64_t>(flags.Int("seed", 1));
  o.min_duration = static_cast<int>(flags.Int("min_duration", o.min_duration));
  const int context = static_cast<int>(flags.Int("context", 4));
  const int hidden = static_cast<int>(flags.Int("prior_hidden", 256));
  if (!flags.status().ok()) return Fail(flags.status());
  if (context < 1 || context > 64 || hidden < 1 || o.epochs < 1) return Fail(absl::InvalidArgumentError("bad prior settings"));
  absl::StatusOr<Base> base = LoadBase(flags, out, model_name);
  if (!base.ok()) return Fail(base.status());
  Checkpoint ckpt = base->loaded.checkpoint;
  absl::StatusOr<VqVae> vq = VqVae::FromCheckpoint(ckpt);
  if (!vq.ok()) return Fail(vq.status());
  std::vector<std::vector<int>> seqs;
  for (const MotionClip& c : base->data.split.train) seqs.push_back(vq->Tokenize(c.frames));
  Rng rng(o.seed);
  TokenPrior prior(vq->codebook_size(), context, hidden, &rng);
  double ce = TrainTokenPrior(seqs, o, &prior);
  std::printf("prior: %zu segments, final cross-entropy %.3f nats (uniform: %.3f)\n", prior.durations().size(), ce,
              std::log(static_cast<double>(vq->codebook_size())));
  prior.SaveTo(&ckpt);
  for (const auto& [k, v] : flags.values()) ckpt.config["train.prior.flag." + k] = v;
  return Publish(out, model_name, ckpt);
}

}  // namespace
}  // namespace undriven

int main(int argc, char** argv) {
  undriven::Flags flags;
  absl::Status s = flags.Parse(argc, argv,
                               {"kind", "out", "model", "data", "config", "fps", "test_fraction",
                                "split_seed", "epochs", "batch", "lr", "seed", "latent", "codebook",
                                "hidden", "layers", "beta", "resume", "max_frames", "help", "preset", "steps",
                                "unroll", "disc_lr", "gp", "w_real", "w_corr", "w_div", "window", "noise_dim",
                                "noise_hold", "clip", "data_token_prob", "eval_every", "publish", "context",
                                "prior_hidden", "prior_epochs", "min_duration", "trainer", "horizon",
                                "mini_epochs", "minibatch", "clip_ratio", "sigma_scale", "value_lr", "init"});
  if (!s.ok() || flags.Has("help") || flags.positional().size() != 1) {
    if (!s.ok()) std::fprintf(stderr, "undriven-train: %s\n", std::string(s.message()).c_str());
    std::fputs(undriven::kUsage, stderr);
    return 2;
  }
  if (flags.positional()[0] == "vqvae") return undriven::RunVqVae(flags);
  if (flags.positional()[0] == "policy") return undriven::RunPolicy(flags);
  if (flags.positional()[0] == "prior") return undriven::RunPrior(flags);
  if (flags.positional()[0] == "ar") return undriven::RunAr(flags);
  std::fprintf(stderr, "undriven-train: unknown stage '%s'\n%s", flags.positional()[0].c_str(),
               undriven::kUsage);
  return 2;
}
