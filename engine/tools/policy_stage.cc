// undriven-train policy (the differentiable-rollout trainer and PPO) and ar
// (the autoregressive baseline).
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <map>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "engine/baselines/ar_baseline.h"
#include "engine/checkpoint/checkpoint.h"
#include "engine/model/motion_model.h"
#include "engine/policy/heldout_score.h"
#include "engine/tools/stage_util.h"
#include "engine/tools/train_stages.h"

namespace undriven {
namespace {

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

// Says how often the training frames change by more than the policy's step
// bound can make (|x_t - x_{t-1}| beyond the bound on some channel): over
// all frames and for the labelled actions where it is most often.
void SayStepBoundReach(const std::vector<MotionClip>& train, const Eigen::VectorXf& bound,
                       double quantile) {
  std::map<std::string, std::pair<int64_t, int64_t>> by_action;  // beyond, frames
  int64_t beyond = 0, frames = 0;
  for (const MotionClip& c : train) {
    if (c.num_frames() < 2) continue;
    const Eigen::ArrayXXf diff =
        (c.frames.rightCols(c.num_frames() - 1) - c.frames.leftCols(c.num_frames() - 1))
            .array()
            .abs();
    const int64_t n = diff.cols();
    const int64_t b = ((diff.colwise() - bound.array()) > 0).colwise().any().count();
    beyond += b;
    frames += n;
    if (!c.action.empty()) {
      by_action[c.action].first += b;
      by_action[c.action].second += n;
    }
  }
  std::vector<std::pair<double, std::string>> worst;
  for (const auto& [action, bf] : by_action) {
    if (bf.first > 0)
      worst.push_back({static_cast<double>(bf.first) / static_cast<double>(bf.second), action});
  }
  std::sort(worst.rbegin(), worst.rend());
  std::string top;
  for (size_t i = 0; i < worst.size() && i < 4; ++i)
    absl::StrAppendFormat(&top, "%s%s %.1f %%", i ? ", " : "; most often ", worst[i].second.c_str(),
                          100 * worst[i].first);
  Say("step bound %s: %.1f %% of training frames change by more than it on some channel%s\n",
      quantile > 0
          ? absl::StrFormat("4x RMS or %gx the %g quantile of |change|", kStepBoundMargin, quantile)
                .c_str()
          : "4x the RMS frame-to-frame change",
      100.0 * static_cast<double>(beyond) / static_cast<double>(std::max<int64_t>(1, frames)),
      top.c_str());
}

// Says what --action_balance does to the actions' shares of the windows the
// trainer draws: the rarest and the commonest action, before and after.
void SayActionBalance(const std::vector<MotionClip>& train, double power) {
  if (power <= 0) return;
  const std::vector<double> w = ActionBalanceWeights(train, power);
  std::map<std::string, std::pair<double, double>> share;  // frames, weighted frames
  double frames = 0, weighted = 0;
  for (size_t i = 0; i < train.size(); ++i) {
    const double n = train[i].num_frames();
    share[train[i].action].first += n;
    share[train[i].action].second += n * w[i];
    frames += n;
    weighted += n * w[i];
  }
  if (share.size() < 2 || frames <= 0) {
    Say("action balance %g: the training clips have %s: every window alike\n", power,
        share.size() == 1 && !share.begin()->first.empty() ? "one action" : "no actions");
    return;
  }
  auto [rare, common] = std::minmax_element(
      share.begin(), share.end(),
      [](const auto& a, const auto& b) { return a.second.first < b.second.first; });
  auto name = [](const std::string& a) { return a.empty() ? std::string("(unlabelled)") : a; };
  Say("action balance %g: %zu actions; the rarest, %s, %.1f %% of the training frames -> %.1f %% "
      "of the windows drawn; the commonest, %s, %.1f %% -> %.1f %%\n",
      power, share.size(), name(rare->first).c_str(), 100 * rare->second.first / frames,
      100 * rare->second.second / weighted, name(common->first).c_str(),
      100 * common->second.first / frames, 100 * common->second.second / weighted);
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
  SayStepBoundReach(*train, t.base->Current()->bound(), ro.step_bound_quantile);
  SayActionBalance(*train, ro.action_balance);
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

}  // namespace undriven
