// undriven-eval: the quality report (paper sec. 5) as a markdown table.
//
//   undriven-eval --kind=face [--model_root=models --model=face] [--seqs=8 --length=2000]
//
// Rows: GT (one half of the test split against the other), Random-5 and
// SRandom-5 (real training clips concatenated), and, when a model is given,
// VQ-VAE-F (the VQ-VAE decoder applied to random tokens, a new one every
// --clip frames). Columns: FD-5 / FD-10 in PCA space (PCA and normalisation
// fitted on the test split only), velocity FD-5 (frame differences, PCA
// space), raw-space FD-5 / FD-10 for bodies, Div (entropy in bits of k-means
// cluster ids, k-means++ with --clusters on the test frames) and Hit (share of
// frames whose token is the one asked for).
#include <cstdio>
#include <string>
#include <vector>

#include "absl/strings/str_format.h"
#include "engine/checkpoint/model_dir.h"
#include "engine/metrics/baselines.h"
#include "engine/metrics/frechet.h"
#include "engine/metrics/kmeans.h"
#include "engine/metrics/pca.h"
#include "engine/tools/flags.h"
#include "engine/tools/load_data.h"
#include "engine/vqvae/vqvae.h"

namespace undriven {
namespace {

int Fail(const absl::Status& s) {
  std::fprintf(stderr, "undriven-eval: %s\n", std::string(s.message()).c_str());
  return s.code() == absl::StatusCode::kInvalidArgument ? 2 : 1;
}

std::vector<Eigen::MatrixXd> ToDouble(const std::vector<MotionClip>& clips) {
  std::vector<Eigen::MatrixXd> out;
  for (const MotionClip& c : clips) out.push_back(c.frames.cast<double>());
  return out;
}

struct Row {
  std::string name;
  double fd5 = 0, fd10 = 0, vel5 = 0, raw5 = -1, raw10 = -1, div = 0, hit = -1;
};

class Evaluator {
 public:
  Evaluator(const std::vector<Eigen::MatrixXd>& reference, int pca_k, int clusters, int max_clips,
            bool raw, uint64_t seed)
      : raw_(raw), max_clips_(max_clips), rng_(seed) {
    Eigen::MatrixXd all = Concat(reference);
    // Body features mix units and are standardised; face features are all
    // blendshape weights / eye angles of one scale and are only centred.
    pca_ = Pca::Fit(all, pca_k, /*standardize=*/raw);
    ref_raw_ = reference;
    for (const Eigen::MatrixXd& s : reference) ref_pca_.push_back(pca_.Project(s));
    Rng km_rng(seed + 17);
    kmeans_ = FitKMeans(pca_.Project(all), clusters, &km_rng);
  }

  Row Score(const std::string& name, const std::vector<Eigen::MatrixXd>& generated,
            const std::vector<Eigen::MatrixXd>* reference_raw = nullptr) {
    Row r;
    r.name = name;
    std::vector<Eigen::MatrixXd> gen_pca, ref_pca;
    for (const Eigen::MatrixXd& s : generated) gen_pca.push_back(pca_.Project(s));
    if (reference_raw) {
      for (const Eigen::MatrixXd& s : *reference_raw) ref_pca.push_back(pca_.Project(s));
    }
    const std::vector<Eigen::MatrixXd>& rp = reference_raw ? ref_pca : ref_pca_;
    const std::vector<Eigen::MatrixXd>& rr = reference_raw ? *reference_raw : ref_raw_;
    r.fd5 = FdT(gen_pca, rp, 5, max_clips_, &rng_);
    r.fd10 = FdT(gen_pca, rp, 10, max_clips_, &rng_);
    r.vel5 = FdT(Differences(gen_pca), Differences(rp), 5, max_clips_, &rng_);
    if (raw_) {
      r.raw5 = FdT(generated, rr, 5, max_clips_, &rng_);
      r.raw10 = FdT(generated, rr, 10, max_clips_, &rng_);
    }
    r.div = ClusterEntropyBits(kmeans_, Concat(gen_pca));
    return r;
  }

  double pca_explained() const { return pca_.explained(); }

 private:
  static Eigen::MatrixXd Concat(const std::vector<Eigen::MatrixXd>& seqs) {
    Eigen::Index n = 0;
    for (const auto& s : seqs) n += s.cols();
    Eigen::MatrixXd out(seqs.empty() ? 0 : seqs[0].rows(), n);
    Eigen::Index k = 0;
    for (const auto& s : seqs) {
      out.middleCols(k, s.cols()) = s;
      k += s.cols();
    }
    return out;
  }

  bool raw_;
  int max_clips_;
  Rng rng_;
  Pca pca_;
  KMeans kmeans_;
  std::vector<Eigen::MatrixXd> ref_raw_, ref_pca_;
};

std::string Cell(double v) { return v < 0 ? "—" : absl::StrFormat("%.3f", v); }

int Run(Flags& flags) {
  absl::StatusOr<MotionKind> kind = ParseMotionKind(flags.Str("kind", ""));
  if (!kind.ok()) return Fail(kind.status());
  const std::string model_root = flags.Str("model_root", "");
  const std::string model_name = flags.Str("model", "");
  const int seqs = static_cast<int>(flags.Int("seqs", 8));
  const int length = static_cast<int>(flags.Int("length", 2000));
  const int pca_k = static_cast<int>(flags.Int("pca", 20));
  const int clusters = static_cast<int>(flags.Int("clusters", 100));
  const int max_clips = static_cast<int>(flags.Int("max_clips", 20000));
  const int clip = static_cast<int>(flags.Int("clip", 20));
  const uint64_t seed = static_cast<uint64_t>(flags.Int("seed", 1));
  DataSplitOptions dopt;
  dopt.kind = *kind;
  dopt.data_root = DataRoot(flags.Str("data", ""));
  dopt.fps = flags.Double("fps", 30);
  dopt.test_fraction = flags.Double("test_fraction", 0.2);
  dopt.split_seed = static_cast<uint64_t>(flags.Int("split_seed", 1));
  if (!flags.status().ok()) return Fail(flags.status());
  if (seqs < 1 || length < 20 || pca_k < 1 || clusters < 2 || clip < 1) {
    return Fail(absl::InvalidArgumentError("--seqs, --length (>= 20), --pca, --clusters and --clip must be positive"));
  }

  absl::StatusOr<LoadedCheckpoint> loaded = absl::NotFoundError("no model given");
  if (!model_root.empty() && !model_name.empty()) {
    loaded = ReadLatestVersion(model_root, model_name);
    if (!loaded.ok()) return Fail(loaded.status());
    const Checkpoint& c = loaded->checkpoint;
    // Evaluate on the split the model was trained against.
    if (auto v = c.GetDouble("data.fps"); v.ok()) dopt.fps = *v;
    if (auto v = c.GetDouble("data.test_fraction"); v.ok()) dopt.test_fraction = *v;
    if (auto v = c.GetInt("data.split_seed"); v.ok()) dopt.split_seed = static_cast<uint64_t>(*v);
    if (c.spec.kind != *kind) return Fail(absl::InvalidArgumentError("model kind differs from --kind"));
  }
  absl::StatusOr<LoadedSplit> data = LoadAndSplit(dopt);
  if (!data.ok()) return Fail(data.status());
  const Split& split = data->split;
  const bool body = *kind == MotionKind::kBody;
  std::vector<Eigen::MatrixXd> reference = ToDouble(split.test);
  Evaluator ev(reference, pca_k, clusters, max_clips, body, seed);

  std::vector<Row> rows;
  {
    std::vector<MotionClip> a, b;
    SplitInHalves(split.test, &a, &b);
    std::vector<Eigen::MatrixXd> ra = ToDouble(a), rb = ToDouble(b);
    rows.push_back(ev.Score("GT (test half A vs half B)", ra, &rb));
  }
  for (bool smooth : {false, true}) {
    Rng rng(seed + (smooth ? 2 : 1));
    std::vector<Eigen::MatrixXd> gen;
    for (int s = 0; s < seqs; ++s) gen.push_back(RandomClipSequence(split.train, 5, length, smooth, &rng));
    rows.push_back(ev.Score(smooth ? "SRandom-5" : "Random-5", gen));
  }
  if (loaded.ok()) {
    absl::StatusOr<VqVae> vq = VqVae::FromCheckpoint(loaded->checkpoint);
    if (!vq.ok()) return Fail(vq.status());
    Rng rng(seed + 3);
    std::vector<Eigen::MatrixXd> gen;
    double hits = 0, total = 0;
    for (int s = 0; s < seqs; ++s) {
      std::vector<int> tokens(length);
      for (int t = 0; t < length; ++t) {
        tokens[t] = t % clip == 0 ? static_cast<int>(rng.Below(vq->codebook_size())) : tokens[t - 1];
      }
      Eigen::MatrixXf x = vq->DecodeTokens(tokens);
      std::vector<int> back = vq->Tokenize(x);
      for (int t = 0; t < length; ++t) hits += back[t] == tokens[t];
      total += length;
      loaded->checkpoint.norm.Denormalize(&x);
      gen.push_back(x.cast<double>());
    }
    Row r = ev.Score("VQ-VAE-F (random tokens)", gen);
    r.hit = hits / total;
    rows.push_back(r);
  }

  std::printf("### %s data: %zu test clips, %zu train clips, %d features at %.0f fps; PCA %d "
              "components (%.1f%% of variance); %d sequences x %d frames per method\n\n",
              body ? "Body" : "Face", split.test.size(), split.train.size(), data->dataset.spec.dim(),
              dopt.fps, pca_k, 100 * ev.pca_explained(), seqs, length);
  if (body) {
    std::printf("| Method | Raw FD-5 | Raw FD-10 | PCA FD-5 | PCA FD-10 | Vel FD-5 | Div | Hit |\n");
    std::printf("|---|---|---|---|---|---|---|---|\n");
  } else {
    std::printf("| Method | PCA FD-5 | PCA FD-10 | Vel FD-5 | Div | Hit |\n|---|---|---|---|---|---|\n");
  }
  for (const Row& r : rows) {
    if (body) {
      std::printf("| %s | %s | %s | %s | %s | %s | %s | %s |\n", r.name.c_str(), Cell(r.raw5).c_str(),
                  Cell(r.raw10).c_str(), Cell(r.fd5).c_str(), Cell(r.fd10).c_str(), Cell(r.vel5).c_str(),
                  Cell(r.div).c_str(), Cell(r.hit).c_str());
    } else {
      std::printf("| %s | %s | %s | %s | %s | %s |\n", r.name.c_str(), Cell(r.fd5).c_str(),
                  Cell(r.fd10).c_str(), Cell(r.vel5).c_str(), Cell(r.div).c_str(), Cell(r.hit).c_str());
    }
  }
  return 0;
}

}  // namespace
}  // namespace undriven

int main(int argc, char** argv) {
  undriven::Flags flags;
  absl::Status s = flags.Parse(argc, argv,
                               {"kind", "data", "model_root", "model", "seqs", "length", "pca",
                                "clusters", "max_clips", "clip", "seed", "fps", "test_fraction",
                                "split_seed", "config", "help"});
  if (!s.ok() || flags.Has("help") || !flags.positional().empty()) {
    if (!s.ok()) std::fprintf(stderr, "undriven-eval: %s\n", std::string(s.message()).c_str());
    std::fputs("usage: undriven-eval --kind=body|face [--model_root=DIR --model=NAME] [--data=DIR]\n"
               "  [--seqs=8 --length=2000 --pca=20 --clusters=100 --clip=20 --seed=1 --max_clips=20000]\n",
               stderr);
    return 2;
  }
  return undriven::Run(flags);
}
