#include "engine/tools/train_stages.h"

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdarg>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <iterator>
#include <memory>
#include <mutex>
#include <set>
#include <string_view>
#include <thread>

#include "absl/base/attributes.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "engine/baselines/ar_baseline.h"
#include "engine/checkpoint/checkpoint.h"
#include "engine/checkpoint/model_dir.h"
#include "engine/metrics/frechet.h"
#include "engine/metrics/pca.h"
#include "engine/model/head_motion.h"
#include "engine/model/motion_model.h"
#include "engine/model/output_stage.h"
#include "engine/policy/generate.h"
#include "engine/policy/heldout_score.h"
#include "engine/tokens/token_prior.h"

namespace undriven {
namespace {

// The candidate a thread trains for (`all --candidates`): its progress lines
// start with "[c<N>] " so that two candidates training at once can be told
// apart.
thread_local std::string line_prefix;

// One progress line (or several) to stdout, whole: lines of candidates
// training on other threads do not interleave with it.
ABSL_PRINTF_ATTRIBUTE(1, 2) void Say(const char* format, ...) {
  std::va_list args, again;
  va_start(args, format);
  va_copy(again, args);
  char buf[512];
  const int n = std::vsnprintf(buf, sizeof(buf), format, args);
  va_end(args);
  std::string text = line_prefix;
  if (n >= static_cast<int>(sizeof(buf))) {  // a long line: formatted again, whole
    const size_t at = text.size();
    text.resize(at + n + 1);
    std::vsnprintf(text.data() + at, n + 1, format, again);
    text.resize(at + n);
  } else if (n > 0) {
    text.append(buf, n);
  }
  va_end(again);
  static std::mutex* mu = new std::mutex;
  std::lock_guard<std::mutex> lock(*mu);
  std::fputs(text.c_str(), stdout);
  std::fflush(stdout);
}

// The training takes that model selection holds out (`--select_fraction`):
// the policy stage selects its checkpoint on them and `all --candidates` its
// candidate.
Split SelectionSplit(const std::vector<MotionClip>& train, double fraction) {
  return SplitByFile(train, fraction, 7919);
}

size_t CountTakes(const std::vector<MotionClip>& clips) {
  std::set<std::string_view> takes;
  for (const MotionClip& c : clips) takes.insert(TakeOfSource(c.source));
  return takes.size();
}

double SecondsSince(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

void RecordFlags(const StageCommon& c, const std::string& prefix, Checkpoint* ckpt) {
  for (const auto& [k, v] : c.flags) ckpt->config[prefix + k] = v;
}

absl::Status Publish(const std::string& out, const std::string& name, const Checkpoint& ckpt) {
  absl::StatusOr<int64_t> v = PublishVersion(out, name, 0, ckpt);
  if (!v.ok()) return v.status();
  Say("published %s\n", VersionPath(out, name, *v).c_str());
  return absl::OkStatus();
}

// ---------------------------------------------------------------- vqvae

// Continues the model and trainer from <out>/<model>/.train-vqvae.ckpt.
absl::Status Resume(const std::string& state_path, const Checkpoint& base,
                    const VqVaeTrainOptions& topt, VqVae* model, VqVaeTrainer* trainer) {
  absl::StatusOr<Checkpoint> state = ReadCheckpointFile(state_path);
  if (!state.ok()) return state.status();
  if (state->spec.names != base.spec.names) {
    return absl::InvalidArgumentError(absl::StrCat(state_path, ": trained on other features"));
  }
  absl::StatusOr<VqVae> m = VqVae::FromCheckpoint(*state);
  if (!m.ok()) return m.status();
  *model = *std::move(m);
  *trainer = VqVaeTrainer(model, topt);
  if (absl::Status s = trainer->LoadState(*state); !s.ok()) return s;
  Say("resumed from %s after epoch %d\n", state_path.c_str(), trainer->epochs_done());
  return absl::OkStatus();
}

// Epochs up to `epochs`, the full training state saved after each.
absl::Status TrainEpochs(const VqVaeStageOptions& o, const Eigen::MatrixXf& train,
                         const Checkpoint& base, const std::string& state_path, VqVae* model,
                         VqVaeTrainer* trainer, VqVaeEpochStats* last) {
  auto t0 = std::chrono::steady_clock::now();
  const int first = trainer->epochs_done();
  for (int e = first; e < o.epochs; ++e) {
    *last = trainer->RunEpoch(train);
    const double eta = SecondsSince(t0) / (e + 1 - first) * (o.epochs - e - 1);
    Say("epoch %d/%d loss %.4f recon %.4f commit %.4f codes %d/%d (%.0f%%) perplexity %.1f "
        "reseeded %d | %.0f frames/s on %d thread%s, %.1fs, eta %.0fs\n",
        last->epoch, o.epochs, last->train_loss, last->recon_mse, last->commit_mse,
        last->codes_used, o.config.codebook_size, 100 * last->usage, last->perplexity,
        last->reseeded, last->frames_per_second, o.train.threads, o.train.threads == 1 ? "" : "s",
        last->seconds, eta);
    Checkpoint state = base;
    model->SaveTo(&state);
    trainer->SaveState(&state);
    if (absl::Status s = WriteCheckpointFile(state_path, state); !s.ok()) return s;
  }
  return absl::OkStatus();
}

}  // namespace

absl::Status RunVqVaeStage(const VqVaeStageOptions& o) {
  auto t_load = std::chrono::steady_clock::now();
  absl::StatusOr<LoadedSplit> data = LoadAndSplit(o.data);
  if (!data.ok()) return data.status();
  Checkpoint ckpt;
  ckpt.model_type = "vqvae";
  ckpt.spec = data->dataset.spec;
  ckpt.norm = NormStats::Fit(data->split.train);
  Eigen::MatrixXf train = ConcatFrames(data->split.train);
  ckpt.norm.Normalize(&train);
  if (o.max_frames > 0 && train.cols() > o.max_frames)
    train.conservativeResize(Eigen::NoChange, o.max_frames);
  Say("data: %s, %zu train clips (%lld frames), %zu test clips, d=%d, %d lost rows, %.1fs\n",
      o.data.data_root.c_str(), data->split.train.size(), static_cast<long long>(train.cols()),
      data->split.test.size(), ckpt.spec.dim(), data->dataset.lost_rows, SecondsSince(t_load));
  if (train.cols() < o.train.batch)
    return absl::InvalidArgumentError("fewer training frames than one batch");
  VqVaeConfig vc = o.config;
  vc.dim = ckpt.spec.dim();
  if (absl::Status s = vc.Validate(); !s.ok()) return s;

  Rng init_rng(o.train.seed);
  VqVae model(vc, &init_rng);
  VqVaeTrainer trainer(&model, o.train);
  const std::string state_path =
      absl::StrCat(o.common.out, "/", o.common.model, "/.train-vqvae.ckpt");
  if (o.resume) {
    if (absl::Status s = Resume(state_path, ckpt, o.train, &model, &trainer); !s.ok()) return s;
  }
  // Record how this model was made, so the version folder says it all.
  RecordFlags(o.common, "train.flag.", &ckpt);
  ckpt.config["data.fps"] = absl::StrCat(o.data.fps);
  ckpt.config["data.test_fraction"] = absl::StrCat(o.data.test_fraction);
  ckpt.config["data.split_seed"] = absl::StrCat(o.data.split_seed);
  ckpt.config["data.kind"] = MotionKindName(o.data.kind);
  ckpt.config["data.head_from_body"] = o.data.head_from_body ? "1" : "0";
  if (o.data.head_only) ckpt.config["data.head_only"] = "1";
  if (o.data.mirror) ckpt.config["data.mirror"] = "1";
  if (o.data.folds >= 2) {
    ckpt.config["data.folds"] = absl::StrCat(o.data.folds);
    ckpt.config["data.fold"] = absl::StrCat(o.data.fold);
  }
  std::filesystem::create_directories(absl::StrCat(o.common.out, "/", o.common.model));
  VqVaeEpochStats last;
  if (absl::Status s = TrainEpochs(o, train, ckpt, state_path, &model, &trainer, &last); !s.ok())
    return s;
  Eigen::MatrixXf test = ConcatFrames(data->split.test);
  ckpt.norm.Normalize(&test);
  const VqVaeEpochStats t = EvaluateVqVae(model, test);
  Say("test: recon %.4f commit %.4f codes %d/%d (%.0f%%) perplexity %.1f over %lld frames\n",
      t.recon_mse, t.commit_mse, t.codes_used, vc.codebook_size, 100 * t.usage, t.perplexity,
      static_cast<long long>(test.cols()));
  ckpt.config["train.vqvae.test_recon_mse"] = absl::StrCat(t.recon_mse);
  model.SaveTo(&ckpt);
  ckpt.config["train.vqvae.epochs_done"] = absl::StrCat(trainer.epochs_done());
  ckpt.config["train.vqvae.final_usage"] = absl::StrCat(last.usage);
  ckpt.config["train.vqvae.final_recon_mse"] = absl::StrCat(last.recon_mse);
  return Publish(o.common.out, o.common.model, ckpt);
}

namespace {

// The newest version of <out>/<model> and its training split, normalised
// with the checkpoint's statistics.
struct Base {
  LoadedCheckpoint loaded;
  LoadedSplit data;
};

absl::StatusOr<Base> LoadBase(const StageCommon& c) {
  Base b;
  absl::StatusOr<LoadedCheckpoint> l = ReadLatestVersion(c.out, c.model);
  if (!l.ok()) return l.status();
  b.loaded = *std::move(l);
  const Checkpoint& ck = b.loaded.checkpoint;
  DataSplitOptions dopt;
  dopt.kind = ck.spec.kind;
  dopt.data_root = c.data_root;
  absl::StatusOr<double> fps = ck.GetDouble("data.fps"), tf = ck.GetDouble("data.test_fraction");
  absl::StatusOr<int64_t> ss = ck.GetInt("data.split_seed");
  if (!fps.ok() || !tf.ok() || !ss.ok()) {
    return absl::InvalidArgumentError("base checkpoint lacks its data.* split settings");
  }
  dopt.fps = *fps;
  dopt.test_fraction = *tf;
  dopt.split_seed = static_cast<uint64_t>(*ss);
  dopt.head_from_body =
      ck.config.count("data.head_from_body") && ck.config.at("data.head_from_body") == "1";
  dopt.head_only = ck.config.count("data.head_only") && ck.config.at("data.head_only") == "1";
  dopt.mirror = ck.config.count("data.mirror") && ck.config.at("data.mirror") == "1";
  if (absl::StatusOr<int64_t> f = ck.GetInt("data.folds"); f.ok()) {
    dopt.folds = static_cast<int>(*f);
    absl::StatusOr<int64_t> k = ck.GetInt("data.fold");
    if (!k.ok())
      return absl::InvalidArgumentError("base checkpoint has data.folds but no data.fold");
    dopt.fold = static_cast<int>(*k);
  }
  absl::StatusOr<LoadedSplit> d = LoadAndSplit(dopt);
  if (!d.ok()) return d.status();
  b.data = *std::move(d);
  if (b.data.dataset.spec.names != ck.spec.names) {
    return absl::InvalidArgumentError("the data's features differ from the checkpoint's");
  }
  for (auto* clips : {&b.data.split.train, &b.data.split.test}) {
    for (MotionClip& m : *clips) ck.norm.Normalize(&m.frames);
  }
  return b;
}

// One training step of either trainer, with its progress line every 10 steps.
struct PolicyTrainers {
  std::unique_ptr<RolloutTrainer> rollout;
  std::unique_ptr<PpoTrainer> ppo;
  PolicyTrainerBase* base = nullptr;

  RolloutStepStats Step(std::string* extra) {
    if (!ppo) return rollout->Step();
    const PpoStepStats ps = ppo->Step();
    *extra =
        absl::StrFormat(" | reward %.3f value loss %.4f entropy %.1f clipped %.2f terminated %.2f",
                        ps.reward, ps.value_loss, ps.entropy, ps.clip_fraction, ps.terminated);
    return ps.base;
  }
};

// The training loop: progress, collapse detection, periodic evaluation (which
// keeps the best policy).
void TrainPolicy(const PolicyStageOptions& o, PolicyTrainers* t) {
  const RolloutTrainOptions& r = o.rollout;
  auto t0 = std::chrono::steady_clock::now();
  int collapse_streak = 0;
  for (int s = 1; s <= r.steps; ++s) {
    std::string extra;
    const RolloutStepStats st = t->Step(&extra);
    if (s % 10 == 0 || s == 1) {
      Say("step %d/%d real %.3f corr %.3f div %.3f | D loss %.3f acc real %.2f fake %.2f | enc "
          "%.3f | hit %.3f "
          "|a| %.3f%s | %.2f steps/s on %d thread%s, eta %.0fs\n",
          s, r.steps, st.loss_real, st.loss_corr, st.loss_div, st.disc_loss, st.disc_acc_real,
          st.disc_acc_fake, st.enc_loss, st.hit, st.action_mag, extra.c_str(), st.steps_per_s,
          r.threads, r.threads == 1 ? "" : "s", SecondsSince(t0) / s * (r.steps - s));
    }
    const bool d_wins = st.disc_acc_real > 0.98 && st.disc_acc_fake > 0.98;
    collapse_streak = (d_wins || st.action_mag < 1e-3) ? collapse_streak + 1 : 0;
    if (collapse_streak == 50) {
      Say("COLLAPSE at step %d: %s for 50 steps; keeping the best evaluated policy\n", s,
          d_wins ? "discriminator accuracy > 0.98 on real and generated" : "actions ~ 0");
    }
    if (s % r.eval_every == 0 || s == r.steps) {
      const RolloutEvalStats ev = t->base->Evaluate();
      Say("eval step %d: %d x %d free-running frames: FD-5 %.4f vel FD-5 %.4f hit %.3f at range "
          "guard %.4f%s\n",
          s, r.eval_seqs, r.eval_length, ev.fd5, ev.vel_fd5, ev.hit, ev.out_of_range,
          ev.best ? " (best)" : "");
    }
  }
  const double took = SecondsSince(t0);
  Say("trained %d steps in %.1fs (%.2f steps/s with its evaluations) on %d thread%s\n", r.steps,
      took, r.steps / std::max(1e-9, took), r.threads, r.threads == 1 ? "" : "s");
}

// Records the new policy's held-out score (the server compares versions by
// it before one goes live) and says how it compares with the base version's
// policy; a base without a recorded score is scored here and the result kept
// as eval.base.* for the server. `same_model`: published over the base.
absl::Status ScoreAgainstBase(const LowLevelPolicy& policy, const Base& base, bool same_model,
                              Checkpoint* ckpt) {
  HeldOutOptions ho;
  ho.standardize = ckpt->spec.kind == MotionKind::kBody;
  absl::StatusOr<HeldOutScore> mine = ScoreOnHeldOut(policy, base.data.split.test, ho);
  if (!mine.ok()) return mine.status();
  for (const char* k : {"eval.heldout.fd5", "eval.heldout.vel_fd5", "eval.heldout.score",
                        "eval.base.version", "eval.base.heldout_score"}) {
    ckpt->config.erase(k);  // inherited from the base checkpoint
  }
  RecordHeldOutScore(*mine, ckpt);
  Say("held-out: FD-5 %.4f vel FD-5 %.4f score %.4f (%zu test clips)\n", mine->fd5, mine->vel_fd5,
      mine->score(), base.data.split.test.size());
  const Checkpoint& b = base.loaded.checkpoint;
  if (!same_model || !CheckpointHasPolicy(b)) return absl::OkStatus();
  absl::StatusOr<double> theirs = RecordedHeldOutScore(b);
  if (!theirs.ok()) {
    absl::StatusOr<std::shared_ptr<const LowLevelPolicy>> p = LowLevelPolicy::FromCheckpoint(b);
    if (!p.ok()) return p.status();
    absl::StatusOr<HeldOutScore> s = ScoreOnHeldOut(**p, base.data.split.test, ho);
    if (!s.ok()) return s.status();
    theirs = s->score();
  }
  ckpt->config["eval.base.version"] = absl::StrCat(base.loaded.version);
  ckpt->config["eval.base.heldout_score"] = absl::StrCat(*theirs);
  const double ratio = mine->score() / std::max(1e-12, *theirs);
  Say("held-out score %.4f vs %.4f of version %lld: %s (x%.2f); a server with the default "
      "--quality_margin=0.25 %s it\n",
      mine->score(), *theirs, static_cast<long long>(base.loaded.version),
      ratio <= 1 ? "better" : "worse", ratio, ratio <= 1.25 ? "will serve" : "will NOT serve");
  return absl::OkStatus();
}

}  // namespace

absl::Status RunPolicyStage(const PolicyStageOptions& o) {
  absl::StatusOr<Base> base = LoadBase(o.common);
  if (!base.ok()) return base.status();
  Checkpoint ckpt = base->loaded.checkpoint;
  absl::StatusOr<VqVae> vq = VqVae::FromCheckpoint(ckpt);
  if (!vq.ok()) return vq.status();
  PolicyConfig pc = o.config;
  pc.dim = ckpt.spec.dim();
  pc.latent = vq->config().latent;
  if (absl::Status s = pc.Validate(); !s.ok()) return s;
  RolloutTrainOptions ro = o.rollout;
  ro.standardize_pca = ckpt.spec.kind == MotionKind::kBody;
  auto vqp = std::make_shared<const VqVae>(*std::move(vq));
  Say("policy %s from %s (version %lld): %zu train clips, input %d, preset %s (rewards: realism "
      "%g, correspondence %g, diversity %g), U=%d, B=%d, %d steps, %d thread%s (%s)\n",
      o.publish.c_str(), base->loaded.path.c_str(), static_cast<long long>(base->loaded.version),
      base->data.split.train.size(), pc.input_dim(), o.preset.c_str(), ro.weights.real,
      ro.weights.corr, ro.weights.div, ro.unroll, ro.batch, ro.steps, ro.threads,
      ro.threads == 1 ? "" : "s",
      o.trainer == "ppo" ? "episodes and minibatches in 8 shards; the same result for any count"
                         : "the batch in 8 shards; the same result for any count");
  // Selection on held-out training takes: they leave the training set.
  std::vector<MotionClip>* train = &base->data.split.train;
  Split inner;
  if (o.select_fraction > 0) {
    inner = SelectionSplit(*train, o.select_fraction);
    if (inner.test.empty() || inner.train.empty()) {
      return absl::FailedPreconditionError("--select_fraction needs at least two training files");
    }
    Say("model selection on %zu held-out training takes (%zu clips; %zu clips left for "
        "training)\n",
        CountTakes(inner.test), inner.test.size(), inner.train.size());
    train = &inner.train;
  }
  PolicyTrainers t;
  if (o.trainer == "ppo") {
    t.ppo = std::make_unique<PpoTrainer>(pc, vqp, train, ro, o.ppo);
    t.base = t.ppo.get();
  } else {
    t.rollout = std::make_unique<RolloutTrainer>(pc, vqp, train, ro);
    t.base = t.rollout.get();
  }
  if (o.select_fraction > 0) t.base->SetSelectionClips(&inner.test);
  if (o.init) {
    absl::StatusOr<std::shared_ptr<const LowLevelPolicy>> from =
        LowLevelPolicy::FromCheckpoint(ckpt);
    if (!from.ok()) return from.status();
    if (absl::Status st = t.base->InitPolicy(**from); !st.ok()) return st;
    Say("initialised the policy from %s\n", base->loaded.path.c_str());
  }
  auto t0 = std::chrono::steady_clock::now();
  PolicyStageOptions run = o;
  run.rollout = ro;
  TrainPolicy(run, &t);
  std::shared_ptr<const LowLevelPolicy> best = t.base->Best();
  if (absl::Status st = ScoreAgainstBase(*best, *base, o.publish == o.common.model, &ckpt);
      !st.ok()) {
    return st;
  }
  best->SaveTo(&ckpt);
  t.base->discriminator().SaveTo(&ckpt.tensors);
  ckpt.model_type = "policy";
  RecordFlags(o.common, "train.policy.flag.", &ckpt);
  ckpt.config["train.policy.seconds"] = absl::StrCat(SecondsSince(t0));
  return Publish(o.common.out, o.publish, ckpt);
}

absl::Status RunArStage(const ArStageOptions& o) {
  absl::StatusOr<Base> base = LoadBase(o.common);
  if (!base.ok()) return base.status();
  Checkpoint ckpt;
  ckpt.model_type = "ar";
  ckpt.spec = base->loaded.checkpoint.spec;
  ckpt.norm = base->loaded.checkpoint.norm;
  for (const char* k :
       {"data.fps", "data.test_fraction", "data.split_seed", "data.kind", "data.head_from_body",
        "data.head_only", "data.mirror", "data.folds", "data.fold"}) {
    if (base->loaded.checkpoint.config.count(k)) ckpt.config[k] = base->loaded.checkpoint.config[k];
  }
  Rng rng(o.seed);
  ArBaseline ar(ckpt.spec.dim(), o.window, o.hidden, o.layers, &rng);
  auto t0 = std::chrono::steady_clock::now();
  const double mse = ar.Train(base->data.split.train, o.steps, o.batch, o.lr, o.seed);
  Say("ar: final teacher-forced MSE %.5f (normalised), %.1fs\n", mse, SecondsSince(t0));
  ar.SaveTo(&ckpt);
  RecordFlags(o.common, "train.ar.flag.", &ckpt);
  return Publish(o.common.out, o.publish, ckpt);
}

absl::Status RunPriorStage(const PriorStageOptions& o) {
  absl::StatusOr<Base> base = LoadBase(o.common);
  if (!base.ok()) return base.status();
  Checkpoint ckpt = base->loaded.checkpoint;
  absl::StatusOr<VqVae> vq = VqVae::FromCheckpoint(ckpt);
  if (!vq.ok()) return vq.status();
  std::vector<std::vector<int>> seqs;
  for (const MotionClip& c : base->data.split.train) seqs.push_back(vq->Tokenize(c.frames));
  Rng rng(o.train.seed);
  TokenPrior prior(vq->codebook_size(), o.context, o.hidden, &rng);
  const double ce = TrainTokenPrior(seqs, o.train, &prior);
  Say("prior: %zu segments, final cross-entropy %.3f nats (uniform: %.3f)\n",
      prior.durations().size(), ce, std::log(static_cast<double>(vq->codebook_size())));
  prior.SaveTo(&ckpt);
  RecordFlags(o.common, "train.prior.flag.", &ckpt);
  return Publish(o.common.out, o.common.model, ckpt);
}

absl::Status RunLabelsStage(const LabelsStageOptions& o) {
  if (o.min_duration < 1) return absl::InvalidArgumentError("--label_min_duration must be >= 1");
  absl::StatusOr<Base> base = LoadBase(o.common);
  if (!base.ok()) return base.status();
  Checkpoint ckpt = base->loaded.checkpoint;
  absl::StatusOr<VqVae> vq = VqVae::FromCheckpoint(ckpt);
  if (!vq.ok()) return vq.status();
  const std::vector<MotionClip>& clips = base->data.split.train;
  std::vector<std::vector<int>> tokens;
  size_t labelled = 0;
  for (const MotionClip& c : clips) {
    tokens.push_back(vq->Tokenize(c.frames));
    labelled += !c.action.empty() || !c.style.empty();
  }
  absl::StatusOr<LabelLibrary> lib =
      LabelLibrary::Build(clips, tokens, vq->codebook_size(), o.min_duration);
  if (!lib.ok()) return lib.status();
  size_t segments = 0;
  for (const auto& s : lib->sequences()) segments += s.segments.size();
  Say("labels: %zu training clips (%zu labelled), %zu segments (runs under %d frames merged)\n"
      "labels: actions %s\nlabels: styles %s\n",
      clips.size(), labelled, segments, o.min_duration,
      LabelLibrary::Describe(lib->actions(), lib->action_shares()).c_str(),
      LabelLibrary::Describe(lib->styles(), lib->style_shares()).c_str());
  lib->SaveTo(&ckpt);
  RecordFlags(o.common, "train.labels.flag.", &ckpt);
  return Publish(o.common.out, o.common.model, ckpt);
}

absl::Status RunOutputStage(const OutputStageOptions& o) {
  absl::StatusOr<Base> base = LoadBase(o.common);
  if (!base.ok()) return base.status();
  Checkpoint ckpt = base->loaded.checkpoint;
  std::vector<MotionClip> raw = base->data.split.train;
  for (MotionClip& c : raw) ckpt.norm.Denormalize(&c.frames);
  absl::StatusOr<OutputStats> stats = FitOutputStats(ckpt.spec, raw);
  if (!stats.ok()) return stats.status();
  if (!stats->feet.empty()) {
    Say("output: feet %s, floor %s\n", absl::StrJoin(stats->feet, ",").c_str(),
        absl::StrJoin(stats->foot_floor, " ", [](std::string* out, float f) {
          absl::StrAppendFormat(out, "%.2f", f);
        }).c_str());
  }
  if (stats->has_blinks()) {
    Say("output: %zu blinks, %zu intervals, eyelid caps %.3f / %.3f\n", stats->blink_shapes.size(),
        stats->blink_intervals.size(), stats->eyelid_cap_left, stats->eyelid_cap_right);
  }
  SaveOutputStats(*stats, &ckpt);
  RecordFlags(o.common, "train.output.flag.", &ckpt);
  return Publish(o.common.out, o.common.model, ckpt);
}

absl::Status RunHeadStage(const HeadStageOptions& o) {
  if (o.head_model.empty()) return absl::InvalidArgumentError("--head_model is required");
  absl::StatusOr<LoadedCheckpoint> face = ReadLatestVersion(o.common.out, o.common.model);
  if (!face.ok()) return face.status();
  absl::StatusOr<Checkpoint> head = ReadCheckpointFile(o.head_model);
  if (!head.ok()) return head.status();
  Checkpoint ckpt = face->checkpoint;
  ckpt.config.erase(kHeadModelKey);
  // Checked as a server will load it: a face policy with head channels, a
  // head-pose policy at its frame rate.
  absl::StatusOr<std::shared_ptr<const MotionModel>> fm = LoadMotionModel(ckpt, {});
  if (!fm.ok()) return fm.status();
  const std::string bytes = EncodeCheckpoint(*head);
  absl::StatusOr<std::shared_ptr<const MotionModel>> hm = LoadHeadModel(**fm, bytes);
  if (!hm.ok())
    return absl::Status(hm.status().code(),
                        absl::StrCat(o.head_model, ": ", hm.status().message()));
  ckpt.config[kHeadModelKey] = bytes;
  ckpt.config.erase(kHeadSourceKey);
  ckpt.config.erase(kHeadTopKKey);
  if (!o.head_tokens.empty()) ckpt.config[kHeadSourceKey] = o.head_tokens;
  if (o.head_top_k != 0) ckpt.config[kHeadTopKKey] = absl::StrCat(o.head_top_k);
  absl::StatusOr<std::shared_ptr<const MotionModel>> composed = LoadMotionModel(ckpt, {});
  if (!composed.ok()) return composed.status();
  // Scored with head motion: the face takes paired with held-out head tracks.
  ckpt.config["data.head_from_body"] = "1";
  ckpt.config["train.head.source"] = o.head_model;
  RecordFlags(o.common, "train.head.flag.", &ckpt);
  Say("head: %s (K = %d, head tokens %s, top-%d) embedded in %s version %lld\n",
      o.head_model.c_str(), (*hm)->codebook_size(), TokenSourceKindName((*composed)->head_source()),
      (*composed)->head_top_k(), o.common.model.c_str(), static_cast<long long>(face->version));
  return Publish(o.common.out, o.publish.empty() ? o.common.model : o.publish, ckpt);
}

namespace {

// Scores a model's frames as a session streams them (policy, output stage,
// head model) against held-out clips: PCA FD-5 and FD-10 in raw units, as
// undriven-eval scores them (bodies standardised before the PCA), from
// `seqs` rollouts of `length` frames started at the clips.
class StreamedScorer {
 public:
  // `clips`: normalised with the model's statistics, as LoadBase gives them.
  static absl::StatusOr<StreamedScorer> Make(const MotionModel& m,
                                             const std::vector<MotionClip>& clips, int seqs,
                                             int length) {
    StreamedScorer s(m, seqs, length);
    for (const MotionClip& c : clips)
      if (c.num_frames() > m.window()) s.starts_.push_back(c);
    if (s.starts_.empty())
      return absl::FailedPreconditionError("no held-out clip is longer than the policy's window");
    std::vector<MotionClip> raw = clips;
    for (MotionClip& c : raw) m.norm().Denormalize(&c.frames);
    s.pca_ = Pca::Fit(ConcatFrames(raw).cast<double>(), 20,
                      /*standardize=*/m.spec().kind == MotionKind::kBody);
    for (const MotionClip& c : raw) s.ref_.push_back(s.pca_.Project(c.frames.cast<double>()));
    return s;
  }

  // One scored run of `kind` (AR: sampled among the top_k likeliest tokens at
  // `temperature`, tokens lasting `segments`) from rollout seed `seed`.
  absl::Status Score(TokenSourceKind kind, int top_k, double temperature, SegmentLengths segments,
                     uint64_t seed, double* fd5, double* fd10) const {
    const MotionModel& m = *m_;
    const int K = m.codebook_size();
    Rollouts r = GeneratePolicyRollouts(
        *m.policy(), starts_, seqs_, length_,
        [&](int i) -> std::unique_ptr<TokenSource> {
          TokenSourceOptions t;
          t.kind = kind;
          t.top_k = top_k;
          t.temperature = temperature;
          t.segments = segments;
          t.first_token = i % K;
          t.seed = seed * 7919 + i;
          return *m.MakeTokenSource(t);  // a supported kind with valid options
        },
        seed + 11);
    // As streamed: raw values through the output stage.
    std::vector<Eigen::MatrixXd> gen;
    for (size_t i = 0; i < r.frames.size(); ++i) {
      Eigen::MatrixXf x = r.frames[i];
      m.norm().Denormalize(&x);
      MakeStreamed(m, seed * 13 + i, &x, &r.tokens[i]);
      if (!x.allFinite()) return absl::InternalError("the streamed frames are not finite");
      gen.push_back(pca_.Project(x.cast<double>()));
    }
    Rng rng(seed + 5);
    *fd5 = FdT(gen, ref_, 5, 20000, &rng);
    *fd10 = FdT(gen, ref_, 10, 20000, &rng);
    return absl::OkStatus();
  }

 private:
  StreamedScorer(const MotionModel& m, int seqs, int length)
      : m_(&m), seqs_(seqs), length_(length) {}

  const MotionModel* m_;
  int seqs_, length_;
  std::vector<MotionClip> starts_;
  Pca pca_;
  std::vector<Eigen::MatrixXd> ref_;
};

}  // namespace

absl::Status RunModeStage(const ModeStageOptions& o) {
  absl::StatusOr<Base> base = LoadBase(o.common);
  if (!base.ok()) return base.status();
  Checkpoint ckpt = base->loaded.checkpoint;
  ckpt.config.erase(kDefaultSourceKey);  // measured afresh, never inherited
  ckpt.config.erase(kDefaultTopKKey);
  ckpt.config.erase(kDefaultTemperatureKey);
  ckpt.config.erase(kDefaultSegmentsKey);
  MotionModelOptions mo;
  mo.require_policy = true;
  absl::StatusOr<std::shared_ptr<const MotionModel>> loaded = LoadMotionModel(ckpt, mo);
  if (!loaded.ok()) return loaded.status();
  const MotionModel& m = **loaded;
  const std::vector<MotionClip>& test = base->data.split.test;
  absl::StatusOr<StreamedScorer> scorer = StreamedScorer::Make(m, test, o.seqs, o.length);
  if (!scorer.ok()) return scorer.status();
  const int K = m.codebook_size();
  // The records are this run's: an earlier run's (other top-k, other
  // temperatures) would read as current.
  for (auto it = ckpt.config.begin(); it != ckpt.config.end();) {
    it = absl::StartsWith(it->first, "eval.source.") ? ckpt.config.erase(it) : std::next(it);
  }
  auto score = [&](TokenSourceKind kind, int top_k, double temperature, SegmentLengths segments,
                   uint64_t seed, double* fd5, double* fd10) {
    return scorer->Score(kind, top_k, temperature, segments, seed, fd5, fd10);
  };
  // Every source is scored on two rollout seeds: its FD is their mean, and
  // their difference is what this measurement cannot tell apart. Simplest
  // first (uniform, data-frequency, AR), a source replaces the choice so far
  // only by beating it by more than both sources' seed-to-seed difference
  // (ChooseDefaultSource): on body fold 3 `mode` chose AR by 1 % on one seed
  // and AR then lost to uniform by 14 % on undriven-eval's (RESULTS §7.5).
  std::vector<SourceScore> scored;
  for (TokenSourceKind kind : m.SupportedTokenSources()) {
    auto t0 = std::chrono::steady_clock::now();
    const std::string name = TokenSourceKindName(kind);
    double fd5 = 0, fd10 = 0;
    int top_k = 5;
    double temperature = 1;
    SegmentLengths segments = SegmentLengths::kData;
    if (kind == TokenSourceKind::kAutoregressive) {
      // The temperature is part of the source: the best of a few, sampling
      // among all K tokens. A body prior sampled among its 10 likeliest at
      // temperature 1 replays the training takes' sequences (FD-5 3x uniform
      // tokens' on a held-out fold); narrower top-k won this measurement on
      // two face folds by noise and lost by 1.3x in undriven-eval's own
      // seeds, while all K tokens stayed within a few percent of uniform
      // tokens on every fold (RESULTS §7.1).
      // How long each token lasts is part of it too: the data's segment
      // durations, or the 20-frame clip the policy trains on (the 256-token
      // body's prior scores 1.12x lower FD with the clip: RESULTS §7.5).
      // The 256-token body chose the hottest of 1..5 (5) and stayed 1.04x
      // uniform tokens' FD, so the grid goes on to 8 and 13 (RESULTS §7.7).
      top_k = K;
      bool first_t = true;
      for (SegmentLengths seg : {SegmentLengths::kData, SegmentLengths::kClip}) {
        for (double temp : {1.0, 2.0, 3.0, 5.0, 8.0, 13.0}) {
          double a = 0, b = 0;
          if (absl::Status s = score(kind, K, temp, seg, 1, &a, &b); !s.ok()) return s;
          std::string key = temp == 1.0 ? absl::StrCat("eval.source.autoregressive.top_k.", K)
                                        : absl::StrCat("eval.source.autoregressive.top_k.", K,
                                                       ".temperature.", temp);
          if (seg == SegmentLengths::kClip) absl::StrAppend(&key, ".segments.clip");
          ckpt.config[key + ".fd5"] = absl::StrCat(a);
          ckpt.config[key + ".fd10"] = absl::StrCat(b);
          Say("mode: autoregressive top-%-3d T %.0f %s segments FD-5 %.4f FD-10 %.4f\n", K, temp,
              SegmentLengthsName(seg), a, b);
          if (first_t || a + b < fd5 + fd10) {
            fd5 = a;
            fd10 = b;
            temperature = temp;
            segments = seg;
            first_t = false;
          }
        }
      }
      ckpt.config[kDefaultTopKKey] = absl::StrCat(top_k);
      ckpt.config[kDefaultTemperatureKey] = absl::StrCat(temperature);
      ckpt.config[kDefaultSegmentsKey] = SegmentLengthsName(segments);
    } else if (absl::Status s = score(kind, 5, 1, segments, 1, &fd5, &fd10); !s.ok()) {
      return s;
    }
    // The second seed, at the settings the first chose.
    double fd5b = 0, fd10b = 0;
    if (absl::Status s = score(kind, top_k, temperature, segments, 2, &fd5b, &fd10b); !s.ok())
      return s;
    const SourceScore sc{kind, fd5 + fd10, fd5b + fd10b};
    scored.push_back(sc);
    ckpt.config["eval.source." + name + ".fd5"] = absl::StrCat((fd5 + fd5b) / 2);
    ckpt.config["eval.source." + name + ".fd10"] = absl::StrCat((fd10 + fd10b) / 2);
    ckpt.config["eval.source." + name + ".seed_spread"] = absl::StrCat(sc.spread());
    Say("mode: %-15s FD-5 %.4f FD-10 %.4f%s (mean of 2 seeds, FD-5 + FD-10 %.2f / %.2f; held-out, "
        "%d x %d streamed frames each, %.1fs)\n",
        name.c_str(), (fd5 + fd5b) / 2, (fd10 + fd10b) / 2,
        kind == TokenSourceKind::kAutoregressive
            ? absl::StrCat(" at top-", top_k, ", temperature ", temperature, ", ",
                           SegmentLengthsName(segments), " segments")
                  .c_str()
            : "",
        fd5 + fd10, fd5b + fd10b, o.seqs, o.length, SecondsSince(t0));
  }
  const SourceChoice best = ChooseDefaultSource(scored);
  ckpt.config[kDefaultSourceKey] = TokenSourceKindName(best.kind);
  Say("mode: default token source %s (%s; on %zu held-out clips)\n", TokenSourceKindName(best.kind),
      best.why.c_str(), test.size());
  RecordFlags(o.common, "train.mode.flag.", &ckpt);
  return Publish(o.common.out, o.common.model, ckpt);
}

// ---------------------------------------------------------------- all

namespace {

// The stages of `all`, in order; a checkpoint's contents say which are done.
enum class Stage { kVqVae, kPrior, kPolicy, kPpo, kOutput, kLabels, kMode, kDone };

const char* StageName(Stage s) {
  static const char* kNames[] = {"vqvae",  "prior",  "policy", "ppo",
                                 "output", "labels", "mode",   "done"};
  return kNames[static_cast<int>(s)];
}

// The first stage that `ckpt` (the staging root's newest version) still lacks.
Stage NextStage(const Checkpoint& ckpt, int ppo_steps) {
  if (!CheckpointHasTokenPrior(ckpt)) return Stage::kPrior;
  if (!CheckpointHasPolicy(ckpt)) return Stage::kPolicy;
  if (ppo_steps > 0 && ckpt.config.count("train.policy.flag.trainer") == 0) return Stage::kPpo;
  if (ckpt.tensors.count("output.range") == 0) return Stage::kOutput;
  if (!CheckpointHasLabels(ckpt)) return Stage::kLabels;
  if (ckpt.config.count(kDefaultSourceKey) == 0) return Stage::kMode;
  return Stage::kDone;
}

// The data checks `all` makes before any training: the loader's own (rig
// consistency, rates, malformed files, named), then enough data and a test
// split to measure on.
struct DataSize {
  int64_t train_frames = 0;
  int dim = 0;
};

// A stage's expected wall time with one core of the reference machine to
// itself, from the CPU time `all` runs took there (RESULTS §7.3): the
// rollout trainer ~1.09 core-s per step of 128 x 48 face frames (61
// features) and ~1.76 for bodies (136), VQ-VAE ~4e-5 core-s per frame and
// epoch. Runs sharing the cores take longer.
// A stage's time on `threads` threads when `parallel` of it runs on all of
// them (Amdahl): the shares measured on 2 cores (RESULTS §10, §10.1).
double OnThreads(double seconds, double parallel, int threads) {
  return seconds * ((1 - parallel) + parallel / std::max(1, threads));
}

double EstimateSeconds(Stage s, const AllStageOptions& o, const DataSize& d) {
  const RolloutTrainOptions& r = o.policy.rollout;
  switch (s) {
    case Stage::kVqVae:
      return OnThreads(2.9e-5 * o.vqvae.epochs * d.train_frames, 0.75, o.vqvae.train.threads);
    case Stage::kPrior:
      return 2e-6 * o.prior.train.epochs * d.train_frames;
    case Stage::kPolicy:
      // Seconds a step on one core: 0.52 for the shipped body (d = 136), RESULTS §10.3.
      return OnThreads((0.165 + 0.0026 * d.dim) * r.steps * (r.batch * r.unroll / 6144.0), 0.9,
                       r.threads);
    case Stage::kPpo:
      return OnThreads(0.8 * o.ppo_steps * d.dim / 61.0, 0.8, r.threads);
    case Stage::kOutput:
      return 2e-6 * d.train_frames + 1;
    case Stage::kLabels:
      return 1e-6 * d.train_frames + 1;
    case Stage::kMode:
      return 3 * 3e-6 * o.mode.seqs * o.mode.length * d.dim + 2;
    case Stage::kDone:
      break;
  }
  return 0;
}

absl::StatusOr<DataSize> CheckData(const AllStageOptions& o) {
  absl::StatusOr<LoadedSplit> d = LoadAndSplit(o.vqvae.data);
  if (!d.ok()) return d.status();
  // The data's own frames: mirror images (--mirror) do not make it more.
  int64_t train = 0;
  size_t clips = 0;
  for (const MotionClip& c : d->split.train) {
    if (absl::StrContains(c.source, kMirroredMarker)) continue;
    train += c.num_frames();
    ++clips;
  }
  const int64_t rows = train + d->dataset.lost_rows;
  Say("[all] data: %zu training clips (%lld frames, %.1f min at %.0f fps)%s, %zu held-out clips, "
      "%d features, %d lost rows\n",
      clips, static_cast<long long>(train), train / o.vqvae.data.fps / 60, o.vqvae.data.fps,
      o.vqvae.data.mirror ? " and their mirror images" : "", d->split.test.size(),
      d->dataset.spec.dim(), d->dataset.lost_rows);
  if (train < o.min_train_frames) {
    return absl::FailedPreconditionError(absl::StrFormat(
        "too little data in %s: %lld training frames (%.1f s); `all` needs at least %lld (%.0f s)",
        o.vqvae.data.data_root, static_cast<long long>(train), train / o.vqvae.data.fps,
        static_cast<long long>(o.min_train_frames), o.min_train_frames / o.vqvae.data.fps));
  }
  if (d->split.test.empty()) {
    return absl::FailedPreconditionError(
        "no held-out clips: the default token source and the version's score are measured on "
        "them; use more files or a larger --test_fraction");
  }
  if (o.policy.select_fraction > 0) {
    const Split held = SelectionSplit(d->split.train, o.policy.select_fraction);
    if (held.test.empty() || held.train.empty()) {
      return absl::FailedPreconditionError(
          "--select_fraction holds training takes out for model selection: it needs at least "
          "two training files");
    }
  }
  if (rows > 0 && d->dataset.lost_rows > rows / 10) {
    return absl::FailedPreconditionError(absl::StrFormat(
        "%d of %lld rows of %s were malformed and dropped (more than 10%%); fix the files",
        d->dataset.lost_rows, static_cast<long long>(rows), o.vqvae.data.data_root));
  }
  return DataSize{train, d->dataset.spec.dim()};
}

}  // namespace

namespace {

// Runs the stages of `stages` that the newest version in `staging` still
// lacks (all of them in a new staging root), each publishing into it.
absl::Status RunStagesIn(const AllStageOptions& o, const std::string& staging,
                         const std::vector<Stage>& stages, const DataSize& size) {
  auto t0 = std::chrono::steady_clock::now();
  auto common = [&](const StageCommon& c) {
    StageCommon r = c;
    r.out = staging;
    r.model = o.common.model;
    return r;
  };
  Stage next = stages.front();
  if (!ListVersions(staging, o.common.model).empty()) {
    absl::StatusOr<LoadedCheckpoint> l = ReadLatestVersion(staging, o.common.model);
    if (!l.ok()) return l.status();
    next = NextStage(l->checkpoint, o.ppo_steps);
    if (next > stages.front())
      Say("[all] resuming %s from stage %s\n", staging.c_str(), StageName(next));
  }
  const int n = static_cast<int>(stages.size());
  double left = 0;  // estimated seconds of the stages still to run
  for (Stage s : stages)
    if (s >= next) left += EstimateSeconds(s, o, size);
  for (int i = 0; i < n; ++i) {
    const Stage s = stages[i];
    if (s < next) continue;
    auto ts = std::chrono::steady_clock::now();
    const double est = EstimateSeconds(s, o, size);
    Say("[all] stage %d/%d %s (elapsed %.0fs; this stage est. %.0fs, eta %.0fs)\n", i + 1, n,
        StageName(s), SecondsSince(t0), est, left);
    left -= est;
    absl::Status st;
    switch (s) {
      case Stage::kVqVae: {
        VqVaeStageOptions v = o.vqvae;
        v.common = common(v.common);
        // An interrupted vqvae stage continues from its per-epoch state.
        v.resume = std::filesystem::exists(
            absl::StrCat(staging, "/", o.common.model, "/.train-vqvae.ckpt"));
        st = RunVqVaeStage(v);
        break;
      }
      case Stage::kPrior: {
        PriorStageOptions p = o.prior;
        p.common = common(p.common);
        st = RunPriorStage(p);
        break;
      }
      case Stage::kPolicy: {
        PolicyStageOptions p = o.policy;
        p.common = common(p.common);
        p.trainer = "rollout";
        p.init = false;
        p.publish = o.common.model;
        st = RunPolicyStage(p);
        break;
      }
      case Stage::kPpo: {
        PolicyStageOptions p = o.policy;
        p.common = common(p.common);
        p.common.flags["trainer"] = "ppo";
        p.trainer = "ppo";
        p.init = true;
        p.rollout.steps = o.ppo_steps;
        p.rollout.lr = 3e-5f;
        p.publish = o.common.model;
        st = RunPolicyStage(p);
        break;
      }
      case Stage::kOutput:
        st = RunOutputStage(OutputStageOptions{common(o.common)});
        break;
      case Stage::kLabels: {
        LabelsStageOptions l = o.labels;
        l.common = common(l.common);
        st = RunLabelsStage(l);
        break;
      }
      case Stage::kMode: {
        ModeStageOptions m = o.mode;
        m.common = common(m.common);
        st = RunModeStage(m);
        break;
      }
      case Stage::kDone:
        break;
    }
    if (!st.ok()) {
      return absl::Status(st.code(), absl::StrCat("stage ", StageName(s), ": ", st.message(),
                                                  " (rerun with --resume to continue)"));
    }
    Say("[all] stage %d/%d %s done in %.0fs (elapsed %.0fs)\n", i + 1, n, StageName(s),
        SecondsSince(ts), SecondsSince(t0));
  }
  return absl::OkStatus();
}

// `all --candidates`: candidate i (0-based) trains with seed + i in every
// stage, which is all that tells two candidates apart.
AllStageOptions CandidateOptions(const AllStageOptions& o, int i) {
  AllStageOptions c = o;
  const uint64_t seed = o.vqvae.train.seed + static_cast<uint64_t>(i);
  c.vqvae.train.seed = seed;
  c.prior.train.seed = seed;
  c.policy.rollout.seed = seed;
  for (StageCommon* sc :
       {&c.common, &c.vqvae.common, &c.prior.common, &c.policy.common, &c.mode.common}) {
    sc->flags["seed"] = absl::StrCat(seed);
  }
  return c;
}

// What a candidate scores on the training takes the selection holds out:
// the better of uniform and data-frequency tokens (the sources `mode` most
// often keeps), each the mean of two rollout seeds of FD-5 + FD-10 as
// streamed.
struct CandidateScore {
  double fd5 = 0, fd10 = 0;
  TokenSourceKind source = TokenSourceKind::kUniform;
  double total() const { return fd5 + fd10; }
};

absl::StatusOr<CandidateScore> ScoreCandidate(const AllStageOptions& o,
                                              const std::string& staging) {
  StageCommon c = o.common;
  c.out = staging;
  absl::StatusOr<Base> base = LoadBase(c);
  if (!base.ok()) return base.status();
  MotionModelOptions mo;
  mo.require_policy = true;
  absl::StatusOr<std::shared_ptr<const MotionModel>> m =
      LoadMotionModel(base->loaded.checkpoint, mo);
  if (!m.ok()) return m.status();
  const Split held = SelectionSplit(base->data.split.train, o.policy.select_fraction);
  absl::StatusOr<StreamedScorer> scorer =
      StreamedScorer::Make(**m, held.test, o.mode.seqs, o.mode.length);
  if (!scorer.ok()) return scorer.status();
  CandidateScore best;
  bool first = true;
  for (TokenSourceKind kind : (*m)->SupportedTokenSources()) {
    if (kind == TokenSourceKind::kAutoregressive) continue;
    CandidateScore sc;
    sc.source = kind;
    for (uint64_t seed : {1, 2}) {
      double fd5 = 0, fd10 = 0;
      if (absl::Status s = scorer->Score(kind, 5, 1, SegmentLengths::kData, seed, &fd5, &fd10);
          !s.ok())
        return s;
      sc.fd5 += fd5 / 2;
      sc.fd10 += fd10 / 2;
    }
    Say("[all] %s tokens on %zu held-out training clips: FD-5 %.4f FD-10 %.4f\n",
        TokenSourceKindName(kind), held.test.size(), sc.fd5, sc.fd10);
    if (first || sc.total() < best.total()) best = sc;
    first = false;
  }
  return best;
}

// Holds an exclusive flock on <dir>/.lock while it lives: one process at a
// time trains (or resumes) a candidate's folder, wherever it runs, as long as
// the folder is on a file system with working locks (local disks, NFS v4).
class FolderLock {
 public:
  static absl::StatusOr<std::unique_ptr<FolderLock>> Take(const std::string& dir) {
    std::error_code ec;
    std::filesystem::create_directories(dir, ec);
    const std::string path = dir + "/.lock";
    const int fd = open(path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
    if (fd < 0)
      return absl::UnavailableError(absl::StrCat("cannot open ", path, ": ", std::strerror(errno)));
    if (flock(fd, LOCK_EX | LOCK_NB) != 0) {
      Say("[all] %s is being trained by another process: waiting for it\n", dir.c_str());
      while (flock(fd, LOCK_EX) != 0 && errno == EINTR) {
      }
    }
    return std::unique_ptr<FolderLock>(new FolderLock(fd));
  }
  ~FolderLock() { close(fd_); }  // releases the lock

 private:
  explicit FolderLock(int fd) : fd_(fd) {}
  int fd_;
};

// Trains the candidates (at most o.jobs at a time, a thread each), scores
// each on the held-out training takes and returns the index of the best.
absl::StatusOr<int> TrainCandidates(const AllStageOptions& o, const std::string& staging,
                                    const std::vector<Stage>& stages, const DataSize& size,
                                    std::vector<CandidateScore>* scores) {
  const int n = o.candidates;
  std::vector<absl::Status> status(n);
  scores->assign(n, CandidateScore{});
  std::atomic<int> next{0};
  auto work = [&] {
    for (int i = next++; i < n; i = next++) {
      line_prefix = absl::StrCat("[c", i + 1, "] ");
      const AllStageOptions c = CandidateOptions(o, i);
      const std::string dir = absl::StrCat(staging, "/candidate-", i + 1);
      absl::StatusOr<std::unique_ptr<FolderLock>> lock = FolderLock::Take(dir);
      status[i] = lock.ok() ? RunStagesIn(c, dir, stages, size) : lock.status();
      if (status[i].ok()) {
        absl::StatusOr<CandidateScore> sc = ScoreCandidate(c, dir);
        if (sc.ok()) (*scores)[i] = *sc;
        status[i] = sc.status();
      }
      line_prefix.clear();
    }
  };
  std::vector<std::thread> threads;
  for (int j = 0; j < std::min(o.jobs, n); ++j) threads.emplace_back(work);
  for (std::thread& t : threads) t.join();
  for (int i = 0; i < n; ++i) {
    if (!status[i].ok()) {
      return absl::Status(
          status[i].code(),
          absl::StrCat("candidate ", i + 1, " (seed ",
                       o.vqvae.train.seed + static_cast<uint64_t>(i), "): ", status[i].message()));
    }
  }
  int best = 0;
  for (int i = 1; i < n; ++i)
    if ((*scores)[i].total() < (*scores)[best].total()) best = i;
  return best;
}

}  // namespace

absl::Status RunAllStages(const AllStageOptions& o) {
  auto t0 = std::chrono::steady_clock::now();
  const std::string staging = absl::StrCat(o.common.out, "/.train-", o.common.model);
  if (o.only_candidate != 0 && (o.only_candidate < 1 || o.only_candidate > o.candidates)) {
    return absl::InvalidArgumentError(absl::StrCat("--candidate=", o.only_candidate,
                                                   " is not one of --candidates=", o.candidates,
                                                   " (1..", o.candidates, ")"));
  }
  // Candidates trained one per process share the staging root.
  if (std::filesystem::exists(staging) && !o.resume && o.only_candidate == 0) {
    return absl::AlreadyExistsError(absl::StrCat(
        staging, " exists (an earlier run): --resume continues it; remove it to start over"));
  }
  if (o.candidates < 1 || o.jobs < 1)
    return absl::InvalidArgumentError("--candidates and --jobs must be at least 1");
  if (o.candidates > 1 && !(o.policy.select_fraction > 0)) {
    return absl::InvalidArgumentError(
        "--candidates > 1 keeps the candidate with the lowest FD on held-out training takes: "
        "--select_fraction must be > 0");
  }
  absl::StatusOr<DataSize> size = CheckData(o);
  if (!size.ok()) return size.status();
  std::vector<Stage> stages = {Stage::kVqVae, Stage::kPrior, Stage::kPolicy};
  if (o.ppo_steps > 0) stages.push_back(Stage::kPpo);
  stages.push_back(Stage::kOutput);
  stages.push_back(Stage::kLabels);
  double per_run = 0;
  for (Stage s : stages) per_run += EstimateSeconds(s, o, *size);
  std::string dir = staging;  // the staging root of the run that is published
  std::vector<CandidateScore> scores;
  int chosen = 0;
  if (o.candidates == 1) {
    Say("[all] estimated %.0f min on %d thread%s\n",
        (per_run + EstimateSeconds(Stage::kMode, o, *size)) / 60, o.policy.rollout.threads,
        o.policy.rollout.threads == 1 ? "" : "s");
    stages.push_back(Stage::kMode);
    if (absl::Status s = RunStagesIn(o, staging, stages, *size); !s.ok()) return s;
  } else {
    const int rounds = (o.candidates + o.jobs - 1) / o.jobs;
    Say("[all] %d candidates (seeds %llu..%llu), %d at a time, each in %s/candidate-<N>; "
        "selection on held-out training takes (--select_fraction=%g): estimated %.0f min on %d "
        "thread%s each\n",
        o.candidates, static_cast<unsigned long long>(o.vqvae.train.seed),
        static_cast<unsigned long long>(o.vqvae.train.seed + o.candidates - 1),
        std::min(o.jobs, o.candidates), staging.c_str(), o.policy.select_fraction,
        (rounds * per_run + EstimateSeconds(Stage::kMode, o, *size)) / 60, o.policy.rollout.threads,
        o.policy.rollout.threads == 1 ? "" : "s");
    if (o.only_candidate > 0) {
      const int i = o.only_candidate - 1;
      const std::string cdir = absl::StrCat(staging, "/candidate-", i + 1);
      absl::StatusOr<std::unique_ptr<FolderLock>> lock = FolderLock::Take(cdir);
      if (!lock.ok()) return lock.status();
      if (absl::Status s = RunStagesIn(CandidateOptions(o, i), cdir, stages, *size); !s.ok())
        return s;
      Say("[all] candidate %d of %d (seed %llu) trained in %s in %.0fs; when every candidate is, "
          "the same command without --candidate and with --resume scores them and publishes the "
          "best\n",
          i + 1, o.candidates, static_cast<unsigned long long>(o.vqvae.train.seed + i),
          cdir.c_str(), SecondsSince(t0));
      return absl::OkStatus();
    }
    absl::StatusOr<int> best = TrainCandidates(o, staging, stages, *size, &scores);
    if (!best.ok()) return best.status();
    chosen = *best;
    for (int i = 0; i < o.candidates; ++i) {
      Say("[all] candidate %d (seed %llu): FD-5 %.4f FD-10 %.4f with %s tokens%s\n", i + 1,
          static_cast<unsigned long long>(o.vqvae.train.seed + i), scores[i].fd5, scores[i].fd10,
          TokenSourceKindName(scores[i].source), i == chosen ? " (kept)" : "");
    }
    dir = absl::StrCat(staging, "/candidate-", chosen + 1);
    if (absl::Status s = RunStagesIn(CandidateOptions(o, chosen), dir, {Stage::kMode}, *size);
        !s.ok())
      return s;
  }
  absl::StatusOr<LoadedCheckpoint> last = ReadLatestVersion(dir, o.common.model);
  if (!last.ok()) return last.status();
  Checkpoint ckpt = last->checkpoint;
  ckpt.config["train.all.seconds"] = absl::StrCat(SecondsSince(t0));
  if (o.candidates > 1) {
    ckpt.config["train.all.candidates"] = absl::StrCat(o.candidates);
    ckpt.config["train.all.chosen"] = absl::StrCat(chosen + 1);
    ckpt.config["train.all.chosen_seed"] = absl::StrCat(o.vqvae.train.seed + chosen);
    for (int i = 0; i < o.candidates; ++i) {
      const std::string k = absl::StrCat("train.all.candidate.", i + 1);
      ckpt.config[k + ".fd5"] = absl::StrCat(scores[i].fd5);
      ckpt.config[k + ".fd10"] = absl::StrCat(scores[i].fd10);
      ckpt.config[k + ".source"] = TokenSourceKindName(scores[i].source);
    }
  }
  absl::StatusOr<int64_t> v = PublishVersion(o.common.out, o.common.model, 0, ckpt);
  if (!v.ok()) return v.status();
  Say("[all] published %s (default tokens: %s) in %.0fs; staging kept in %s\n",
      VersionPath(o.common.out, o.common.model, *v).c_str(), ckpt.config[kDefaultSourceKey].c_str(),
      SecondsSince(t0), staging.c_str());
  return absl::OkStatus();
}

}  // namespace undriven
