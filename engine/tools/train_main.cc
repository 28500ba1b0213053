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
#include "engine/tools/flags.h"
#include "engine/tools/load_data.h"
#include "engine/vqvae/trainer.h"
#include "engine/vqvae/vqvae.h"

namespace undriven {
namespace {

constexpr char kUsage[] =
    "usage: undriven-train vqvae --kind=body|face --out=DIR --model=NAME [flags]\n"
    "  --data=DIR          data root (default $UNDRIVEN_DATA or ../shared/data)\n"
    "  --config=FILE       'name = value' lines supplying any flag below\n"
    "  --fps=30 --test_fraction=0.2 --split_seed=1\n"
    "  --epochs=40 --batch=256 --lr=0.001 --seed=1\n"
    "  --latent=16 --codebook=64 --hidden=256 --layers=2 --beta=0.25\n"
    "  --resume            continue from <out>/<model>/.train-vqvae.ckpt\n"
    "  --max_frames=N      use only the first N training frames (smoke tests)\n";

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
  model.SaveTo(&ckpt);
  ckpt.config["train.vqvae.epochs_done"] = absl::StrCat(trainer.epochs_done());
  ckpt.config["train.vqvae.final_usage"] = absl::StrCat(last.usage);
  ckpt.config["train.vqvae.final_recon_mse"] = absl::StrCat(last.recon_mse);
  absl::StatusOr<int64_t> v = PublishVersion(out, model_name, 0, ckpt);
  if (!v.ok()) return Fail(v.status());
  std::printf("published %s\n", VersionPath(out, model_name, *v).c_str());
  return 0;
}

}  // namespace
}  // namespace undriven

int main(int argc, char** argv) {
  undriven::Flags flags;
  absl::Status s = flags.Parse(argc, argv,
                               {"kind", "out", "model", "data", "config", "fps", "test_fraction",
                                "split_seed", "epochs", "batch", "lr", "seed", "latent", "codebook",
                                "hidden", "layers", "beta", "resume", "max_frames", "help"});
  if (!s.ok() || flags.Has("help") || flags.positional().size() != 1) {
    if (!s.ok()) std::fprintf(stderr, "undriven-train: %s\n", std::string(s.message()).c_str());
    std::fputs(undriven::kUsage, stderr);
    return 2;
  }
  if (flags.positional()[0] == "vqvae") return undriven::RunVqVae(flags);
  std::fprintf(stderr, "undriven-train: unknown stage '%s'\n%s", flags.positional()[0].c_str(),
               undriven::kUsage);
  return 2;
}
