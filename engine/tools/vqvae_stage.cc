// undriven-train vqvae: the token space.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>

#include "absl/strings/str_cat.h"
#include "engine/checkpoint/checkpoint.h"
#include "engine/tools/stage_util.h"
#include "engine/tools/train_stages.h"

namespace undriven {
namespace {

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
  ckpt.norm = NormStats::Fit(data->split.train, o.norm_floor);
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

}  // namespace undriven
