// The stages that fit a model's parts without gradient steps on the policy:
// prior, labels, output, head.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <memory>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "engine/checkpoint/checkpoint.h"
#include "engine/checkpoint/model_dir.h"
#include "engine/model/head_motion.h"
#include "engine/model/motion_model.h"
#include "engine/model/output_stage.h"
#include "engine/tokens/token_prior.h"
#include "engine/tools/stage_util.h"
#include "engine/tools/train_stages.h"

namespace undriven {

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
  absl::StatusOr<OutputStats> stats = FitOutputStats(ckpt.spec, raw, o.hold_below);
  if (!stats.ok()) return stats.status();
  if (o.hold_below > 0) {
    std::vector<std::string> held;
    for (int i = 0; i < ckpt.spec.dim(); ++i)
      if (stats->lo[i] == stats->hi[i]) held.push_back(ckpt.spec.names[i]);
    Say("output: %zu channels held at their mean (constant, or deviation below %g): %s\n",
        held.size(), o.hold_below, absl::StrJoin(held, ",").c_str());
  }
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

}  // namespace undriven
