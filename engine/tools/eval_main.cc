// undriven-eval: the quality report (paper sec. 5) as markdown tables.
//
//   undriven-eval --kind=face [--model_root=models --model=face] [--seqs=8 --length=2000]
//
// Rows: GT (one half of the test split against the other), Random-5 and
// SRandom-5 (real training clips concatenated); with --model, VQ-VAE-F (the
// VQ-VAE decoder applied to each token source the model has, a new random
// token every --clip frames); with --ar_model, the continuous autoregressive
// baseline (mean and sampled); with --policies, each low-level policy under
// the same token sources. A second table gives drift and periodicity of
// --long-frame runs. Measures: engine/metrics/quality.h. --help lists every flag.
#include <cstdio>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "engine/baselines/ar_baseline.h"
#include "engine/baselines/clip_baselines.h"
#include "engine/checkpoint/model_dir.h"
#include "engine/metrics/foot_contact.h"
#include "engine/metrics/quality.h"
#include "engine/metrics/viewer_measures.h"
#include "engine/model/motion_model.h"
#include "engine/model/motion_stream.h"
#include "engine/policy/generate.h"
#include "engine/tokens/label_library.h"
#include "engine/tools/eval_figures.h"
#include "engine/tools/eval_labels.h"
#include "engine/tools/load_data.h"
#include "engine/util/command_line.h"
#include "engine/util/file.h"

ABSL_FLAG(std::string, kind, "", "body or face (required)");
ABSL_FLAG(std::string, data, "", "data root (default: $UNDRIVEN_DATA, else ../shared/data)");
ABSL_FLAG(std::string, model_root, "", "model root for --model, --ar_model and --policies");
ABSL_FLAG(std::string, model, "",
          "a model whose VQ-VAE gives the VQ-VAE-F rows (and whose split is used)");
ABSL_FLAG(std::string, ar_model, "", "the continuous autoregressive baseline's model name");
ABSL_FLAG(std::vector<std::string>, policies, {},
          "policy models as model[:label], comma-separated");
ABSL_FLAG(int, seqs, 8, "sequences per method");
ABSL_FLAG(int, length, 2000, "frames per sequence (>= 20)");
ABSL_FLAG(int, pca, 20, "PCA components of the FD space");
ABSL_FLAG(int, clusters, 100, "k-means clusters of Div");
ABSL_FLAG(int, max_clips, 20000, "FD clips sampled per set at most");
ABSL_FLAG(int, clip, 20, "frames per random token");
ABSL_FLAG(uint64_t, seed, 1, "random seed");
ABSL_FLAG(double, fps, 30, "frame rate of the data (a --model's own split settings win)");
ABSL_FLAG(double, test_fraction, 0.2,
          "share of files held out (a --model's own split settings win)");
ABSL_FLAG(uint64_t, split_seed, 1, "seed of the split (a --model's own split settings win)");
ABSL_FLAG(int, folds, 0,
          "K-fold cross-validation by take: K >= 2 tests on fold --fold (a --model's own win)");
ABSL_FLAG(int, fold, 0, "the test fold, 0..K-1");
ABSL_FLAG(int, long, 20000, "frames of each long run for drift and periodicity (0: none)");
ABSL_FLAG(int, long_seqs, 4, "long runs per method");
ABSL_FLAG(std::string, figures, "", "folder for the figures (empty: none)");
ABSL_FLAG(std::string, figure_feature, "", "the feature the figures show (empty: the first)");
ABSL_FLAG(std::string, weights, "fp32",
          "the policies' step precision (undriven-server --weights): fp32, bf16 or int16");
ABSL_FLAG(int, window_rank, 0,
          "the policies' low-rank window (undriven-server --window_rank; 0: the exact step)");
ABSL_FLAG(int, hidden_rank, 0,
          "the policies' low-rank hidden layer (undriven-server --hidden_rank; 0: exact)");
ABSL_FLAG(std::vector<std::string>, sources, {},
          "only these token sources' rows (uniform, data_frequency, autoregressive, clips; "
          "empty: every source the model supports)");
ABSL_FLAG(std::vector<std::string>, feet_csv, {},
          "with a body --model: the planted-foot measures (RESULTS §6.1) of these CSVs "
          "(`undriven stream|follow --format=csv`: the model's channels), one line each, and exit");
ABSL_FLAG(bool, test_takes, false,
          "print the files of the test split's takes (a --model's split), one a line, and exit: "
          "the held-out takes for benchmarks that stream through the CLI");
ABSL_FLAG(bool, labels, false,
          "with --model: the named-control report instead (eval_labels.h): each action / style / "
          "emotion generated and recognised on held-out takes, the unlabelled default's joint "
          "spread and consistency, the jump at a pushed action");
ABSL_FLAG(std::optional<double>, speed_spread, std::nullopt,
          "clips tokens: each take plays at a speed drawn in [1 - s, 1 + s] (unset: as served, "
          "ClipTokenOptions)");
ABSL_FLAG(std::vector<std::string>, fold_models, {},
          "--labels: K-fold models (one per held-out fold, --model_root) whose per-label "
          "tables are pooled over the folds (every take held out once)");
ABSL_FLAG(double, jump, 0, "--labels: clips tokens' jump probability (label_library.h)");
ABSL_FLAG(bool, jump_only, false, "--labels: only the jump at pushed actions");
ABSL_FLAG(std::string, root_motion, "default",
          "the streamed body's root motion: default (as the server streams each source: tokens "
          "for clips, tokens_when_still for the rest), contacts, tokens, tokens_when_still "
          "(model/output_stage.h)");
ABSL_FLAG(std::optional<double>, stay, std::nullopt,
          "--labels: the unlabelled clips idle's chance of keeping its action at a take's end "
          "(unset: as served)");
ABSL_FLAG(bool, default_only, false,
          "--labels: only the unlabelled default's table (spread, windows alike, FD-5)");
ABSL_FLAG(bool, root_speed_only, false,
          "--labels (bodies): only the root speed per action (takes, decoded, policy, streamed)");
ABSL_FLAG(std::vector<std::string>, bridges, std::vector<std::string>({"0", "3"}),
          "--labels: pushed actions entered through these many bridge tokens (0: straight in)");
ABSL_FLAG(int, bridge_frames, 4, "--labels: frames per bridge token");
ABSL_FLAG(std::vector<std::string>, entries, std::vector<std::string>({"0"}),
          "--labels: pushed takes entered at their segment nearest the character's token among "
          "this fraction of their first segments (0: at their start)");
ABSL_FLAG(bool, breakdown, false,
          "also print where each row's distance comes from: PCA FD-5's mean and spread parts, "
          "and per feature group (body joint, root, face region) the FD of single frames (its "
          "mean part, how widely they spread against the reference) and of frame-to-frame "
          "differences");

namespace undriven {
namespace {

constexpr char kUsage[] =
    "undriven-eval: the quality report (FD, velocity FD, Div, Hit, drift, periodicity) as "
    "markdown.\n"
    "usage: undriven-eval --kind=body|face [--model_root=DIR --model=NAME] [--policies=a,b:label] "
    "[flags]";

struct PolicyRef {
  std::string model, label;
};

struct EvalOptions {
  MotionKind kind = MotionKind::kFace;
  DataSplitOptions data;
  std::string model_root, model, ar_model, figures, figure_feature;
  std::vector<PolicyRef> policies;
  int seqs = 8, length = 2000, pca = 20, clusters = 100, max_clips = 20000, clip = 20;
  int long_frames = 20000, long_seqs = 4;
  bool breakdown = false;
  std::vector<TokenSourceKind> sources;  // empty: all the model supports
  uint64_t seed = 1;
  PackedMlp::Precision weights = PackedMlp::Precision::kFp32;
  LowLevelPolicy::LowRank low_rank = {};
  // The streamed body's root motion; unset: as the server streams each
  // source (DefaultRootMotion).
  std::optional<RootMotion> root_motion;
  std::optional<double> speed_spread;  // clips tokens' (unset: as served)
};

absl::StatusOr<EvalOptions> EvalOptionsFromFlags() {
  EvalOptions o;
  absl::StatusOr<MotionKind> kind = ParseMotionKind(absl::GetFlag(FLAGS_kind));
  if (!kind.ok()) return absl::InvalidArgumentError(kind.status().message());
  o.kind = *kind;
  o.data.kind = o.kind;
  o.data.data_root = DataRoot(absl::GetFlag(FLAGS_data));
  o.data.fps = absl::GetFlag(FLAGS_fps);
  o.data.test_fraction = absl::GetFlag(FLAGS_test_fraction);
  o.data.split_seed = absl::GetFlag(FLAGS_split_seed);
  o.data.folds = absl::GetFlag(FLAGS_folds);
  o.data.fold = absl::GetFlag(FLAGS_fold);
  o.model_root = absl::GetFlag(FLAGS_model_root);
  o.model = absl::GetFlag(FLAGS_model);
  o.ar_model = absl::GetFlag(FLAGS_ar_model);
  for (const std::string& p : absl::GetFlag(FLAGS_policies)) {
    if (p.empty()) continue;
    const size_t colon = p.find(':');
    o.policies.push_back({p.substr(0, colon),
                          colon == std::string::npos ? p.substr(0, colon) : p.substr(colon + 1)});
  }
  if ((!o.ar_model.empty() || !o.policies.empty() || !o.model.empty()) && o.model_root.empty()) {
    return absl::InvalidArgumentError("--model, --ar_model and --policies need --model_root");
  }
  o.seqs = absl::GetFlag(FLAGS_seqs);
  o.length = absl::GetFlag(FLAGS_length);
  o.pca = absl::GetFlag(FLAGS_pca);
  o.clusters = absl::GetFlag(FLAGS_clusters);
  o.max_clips = absl::GetFlag(FLAGS_max_clips);
  o.clip = absl::GetFlag(FLAGS_clip);
  o.seed = absl::GetFlag(FLAGS_seed);
  if (const std::string r = absl::GetFlag(FLAGS_root_motion); r != "default") {
    absl::StatusOr<RootMotion> root = ParseRootMotion(r);
    if (!root.ok()) return root.status();
    o.root_motion = *root;
  }
  o.speed_spread = absl::GetFlag(FLAGS_speed_spread);
  if (o.speed_spread && !(*o.speed_spread >= 0 && *o.speed_spread < 1))
    return absl::InvalidArgumentError("--speed_spread must be in [0, 1)");
  o.long_frames = absl::GetFlag(FLAGS_long);
  o.long_seqs = absl::GetFlag(FLAGS_long_seqs);
  o.breakdown = absl::GetFlag(FLAGS_breakdown);
  for (const std::string& name : absl::GetFlag(FLAGS_sources)) {
    if (name.empty()) continue;
    absl::StatusOr<TokenSourceKind> k = ParseTokenSourceKind(name);
    if (!k.ok())
      return absl::InvalidArgumentError(absl::StrCat("--sources: ", k.status().message()));
    o.sources.push_back(*k);
  }
  o.figures = absl::GetFlag(FLAGS_figures);
  o.figure_feature = absl::GetFlag(FLAGS_figure_feature);
  const std::string weights = absl::GetFlag(FLAGS_weights);
  if (absl::Status s = CheckChoice("weights", weights, {"fp32", "bf16", "int16"}); !s.ok())
    return s;
  o.weights = *PackedMlp::PrecisionFromName(weights);
  o.low_rank.window = absl::GetFlag(FLAGS_window_rank);
  o.low_rank.hidden = absl::GetFlag(FLAGS_hidden_rank);
  if (o.low_rank.window < 0 || o.low_rank.hidden < 0)
    return absl::InvalidArgumentError("--window_rank and --hidden_rank must be >= 0");
  if (o.seqs < 1 || o.length < 20 || o.pca < 1 || o.clusters < 2 || o.clip < 1) {
    return absl::InvalidArgumentError(
        "--seqs, --length (>= 20), --pca, --clusters and --clip must be positive");
  }
  return o;
}

// Generates `n` sequences of `len` frames (raw units).
using Generator = std::function<std::vector<Eigen::MatrixXd>(int n, int len)>;

std::string Cell(double v) {
  if (!std::isfinite(v) || v > 1e12) return "diverged";
  return v < 0 ? "—" : absl::StrFormat("%.3f", v);
}

std::vector<Eigen::MatrixXd> Denormalize(const NormStats& norm, std::vector<Eigen::MatrixXf> seqs) {
  std::vector<Eigen::MatrixXd> out;
  for (auto& s : seqs) {
    norm.Denormalize(&s);
    out.push_back(s.cast<double>());
  }
  return out;
}

// The rows as they are measured, and the tables at the end.
class Report {
 public:
  Report(const EvalOptions& o, const FeatureSpec& spec, const Split& split)
      : o_(o),
        split_(split),
        reference_(ToDouble(split.test)),
        ev_(reference_, o.pca, o.clusters, o.max_clips, o.kind == MotionKind::kBody, o.seed),
        viewer_(spec, reference_, o.seed) {
    if (o.breakdown) ev_.SetGroups(GroupFeatures(spec.names, o.kind == MotionKind::kBody));
  }

  void AddReferenceRows();
  // A generated method: its row (with `hit` if measured), and a long run.
  void AddMethod(const std::string& name, const Generator& gen, const std::function<double()>& hit,
                 const std::string& figure_name);
  // A fixed set of sequences (raw units), scored like the reference rows.
  void AddFixedRow(const std::string& name, const std::vector<Eigen::MatrixXd>& seqs) {
    rows_.push_back(ev_.Score(name, seqs));
  }
  void Print(const LoadedSplit& data) const;
  // --breakdown: FD-5's parts per row, then a table of groups x rows.
  void PrintBreakdown() const;
  const std::map<std::string, Eigen::MatrixXd>& figure_seqs() const { return figure_seqs_; }

 private:
  struct Unlimited {
    std::string name;
    double drift = -1, periodicity = -1;
    double head_drift = -1, head_periodicity = -1;  // faces with head motion
  };

  const EvalOptions& o_;
  const Split& split_;
  std::vector<Eigen::MatrixXd> reference_;
  QualityEvaluator ev_;
  std::vector<QualityRow> rows_;
  std::vector<Unlimited> unlimited_;
  ViewerMeasurer viewer_;
  std::vector<ViewerRow> viewer_rows_;
  std::map<std::string, Eigen::MatrixXd> figure_seqs_;
};

void Report::AddReferenceRows() {
  std::vector<MotionClip> a, b;
  SplitInHalves(split_.test, &a, &b);
  const std::vector<Eigen::MatrixXd> ra = ToDouble(a), rb = ToDouble(b);
  rows_.push_back(ev_.Score("GT (test half A vs half B)", ra, &rb));
  viewer_rows_.push_back(viewer_.Measure("GT (test clips)", reference_));
  viewer_rows_.push_back(viewer_.Measure("Training data", ToDouble(split_.train)));
  // The distance a perfect model of the training data would have.
  rows_.push_back(ev_.Score("Training data itself (real clips)", ToDouble(split_.train)));
  {
    // What replaying the takes' token sequences could at best reach (drawn
    // as the idle draws them).
    Rng rng(o_.seed + 20);
    std::vector<Eigen::MatrixXd> gen;
    for (int s = 0; s < o_.seqs; ++s)
      gen.push_back(WholeTakeSequence(split_.train, o_.length, &rng, IdleClipOptions().stay));
    const std::string name = "Training takes played whole (real frames)";
    rows_.push_back(ev_.Score(name, gen));
    viewer_rows_.push_back(viewer_.Measure(name, gen));
  }
  for (bool by_take : {false, true}) {
    for (bool smooth : {false, true}) {
      Rng rng(o_.seed + (smooth ? 2 : 1) + (by_take ? 10 : 0));
      std::vector<Eigen::MatrixXd> gen;
      for (int s = 0; s < o_.seqs; ++s)
        gen.push_back(RandomClipSequence(split_.train, 5, o_.length, smooth, &rng, by_take));
      const std::string name =
          std::string(smooth ? "SRandom-5" : "Random-5") + (by_take ? " (clips by take)" : "");
      rows_.push_back(ev_.Score(name, gen));
      viewer_rows_.push_back(viewer_.Measure(name, gen));
    }
  }
  unlimited_.push_back({"GT (test clips)", -1, ev_.Periodicity(reference_), -1,
                        viewer_.HeadPeriodicity(reference_)});
  for (const auto& c : reference_) {
    if (c.cols() >= 600) {
      figure_seqs_["GT"] = c;
      break;
    }
  }
  if (!figure_seqs_.count("GT") && !reference_.empty()) figure_seqs_["GT"] = reference_.front();
}

void Report::AddMethod(const std::string& name, const Generator& gen,
                       const std::function<double()>& hit, const std::string& figure_name) {
  const std::vector<Eigen::MatrixXd> g = gen(o_.seqs, o_.length);
  QualityRow row = ev_.Score(name, g);
  if (hit) row.hit = hit();
  rows_.push_back(row);
  viewer_rows_.push_back(viewer_.Measure(name, g));
  if (!figure_name.empty() && !figure_seqs_.count(figure_name))
    figure_seqs_[figure_name] = g.front();
  if (o_.long_frames <= 0) return;
  const std::vector<Eigen::MatrixXd> runs = gen(o_.long_seqs, o_.long_frames);
  std::vector<Eigen::MatrixXd> first2k;
  for (const auto& r : runs) first2k.push_back(r.leftCols(std::min<Eigen::Index>(2000, r.cols())));
  const int span = std::min(2000, o_.long_frames / 10);
  unlimited_.push_back({name, ev_.Drift(runs, span), ev_.Periodicity(first2k),
                        viewer_.HeadDrift(runs, span), viewer_.HeadPeriodicity(first2k)});
}

void Report::Print(const LoadedSplit& data) const {
  const bool body = o_.kind == MotionKind::kBody;
  std::printf(
      "### %s data: %zu test clips, %zu train clips, %d features at %.0f fps; PCA %d "
      "components (%.1f%% of variance); %d sequences x %d frames per method\n\n",
      body ? "Body" : "Face", split_.test.size(), split_.train.size(), data.dataset.spec.dim(),
      o_.data.fps, o_.pca, 100 * ev_.pca_explained(), o_.seqs, o_.length);
  if (body) {
    std::printf(
        "| Method | Raw FD-5 | Raw FD-10 | PCA FD-5 | PCA FD-10 | Vel FD-5 | Div | Hit |\n");
    std::printf("|---|---|---|---|---|---|---|---|\n");
  } else {
    std::printf(
        "| Method | PCA FD-5 | PCA FD-10 | Vel FD-5 | Div | Hit |\n|---|---|---|---|---|---|\n");
  }
  for (const QualityRow& r : rows_) {
    const std::string raw = body ? absl::StrCat(" ", Cell(r.raw5), " | ", Cell(r.raw10), " |") : "";
    std::printf("| %s |%s %s | %s | %s | %s | %s |\n", r.name.c_str(), raw.c_str(),
                Cell(r.fd5).c_str(), Cell(r.fd10).c_str(), Cell(r.vel5).c_str(),
                Cell(r.div).c_str(), Cell(r.hit).c_str());
  }
  if (o_.breakdown) PrintBreakdown();
  std::printf("\n%s", viewer_.Table(viewer_rows_).c_str());
  if (unlimited_.empty() || o_.long_frames <= 0) return;
  const int span = std::min(2000, o_.long_frames / 10);
  const bool head = viewer_.has_head();
  std::printf(
      "\n| Method | Drift FD-5 (frames 0-%d vs %d-%d) | Periodicity (PC1 autocorr. peak, lag > 20) "
      "|%s\n"
      "|---|---|---|%s\n",
      span, o_.long_frames - span, o_.long_frames,
      head ? " head drift FD-5 | head periodicity (yaw/pitch/roll) |" : "", head ? "---|---|" : "");
  for (const Unlimited& u : unlimited_) {
    const std::string h =
        head ? absl::StrCat(
                   " ", u.head_drift < 0 ? std::string("—") : absl::StrFormat("%.5f", u.head_drift),
                   " | ", Cell(u.head_periodicity), " |")
             : "";
    std::printf("| %s | %s | %s |%s\n", u.name.c_str(), Cell(u.drift).c_str(),
                Cell(u.periodicity).c_str(), h.c_str());
  }
}

void Report::PrintBreakdown() const {
  std::printf(
      "\nPCA FD-5 in parts: mean = ||mu_gen - mu_ref||^2 (where the clips are), spread = "
      "tr S_gen + tr S_ref - 2 tr sqrt(S_gen S_ref) (how they vary about it).\n\n"
      "| Method | PCA FD-5 | mean part | spread part |\n|---|---|---|---|\n");
  for (const QualityRow& r : rows_) {
    std::printf("| %s | %s | %s | %s |\n", r.name.c_str(), Cell(r.fd5).c_str(),
                Cell(r.fd5_mean).c_str(), Cell(r.fd5_spread).c_str());
  }
  const std::vector<FeatureGroup>& groups = ev_.groups();
  std::printf(
      "\nPer feature group: FD of single frames (its mean part; x how widely they spread "
      "against the reference, < 1 less) / FD of frame-to-frame differences, in the PCA's units "
      "(%s; the groups' sum is not PCA FD: it leaves out cross-group correlations).\n\n"
      "| Group (channels) |",
      o_.kind == MotionKind::kBody ? "standardised channels" : "centred channels");
  for (const QualityRow& r : rows_) std::printf(" %s |", r.name.c_str());
  std::printf("\n|---|");
  for (size_t i = 0; i < rows_.size(); ++i) std::printf("---|");
  std::printf("\n");
  for (size_t g = 0; g < groups.size(); ++g) {
    std::printf("| %s (%zu) |", groups[g].name.c_str(), groups[g].channels.size());
    for (const QualityRow& r : rows_) {
      if (g < r.group_pose.size()) {
        const double scale = r.group_pose_scale[g];
        const std::string x = scale < 0 ? "—" : absl::StrFormat("%.2f", scale);
        std::printf(" %s (%s; x%s) / %s |", Cell(r.group_pose[g]).c_str(),
                    Cell(r.group_pose_mean[g]).c_str(), x.c_str(), Cell(r.group_vel[g]).c_str());
      } else {
        std::printf(" %s |", Cell(r.fd5).c_str());  // diverged: no breakdown
      }
    }
    std::printf("\n");
  }
}

// The sources whose rows the report makes: --sources, else every one `m` supports.
std::vector<TokenSourceKind> Sources(const EvalOptions& o, const MotionModel& m) {
  std::vector<TokenSourceKind> out;
  for (TokenSourceKind k : m.SupportedTokenSources()) {
    if (o.sources.empty() || std::find(o.sources.begin(), o.sources.end(), k) != o.sources.end())
      out.push_back(k);
  }
  return out;
}

// The token source of sequence i under `kind` (the seeds of every report so
// far); autoregressive tokens as a session gets them by default (the model's
// recorded top-k and temperature).
TokenSourceOptions SourceOptions(const EvalOptions& o, const MotionModel& m, TokenSourceKind kind,
                                 int i, int K) {
  TokenSourceOptions t;
  t.kind = kind;
  t.clip_frames = o.clip;
  t.top_k = m.default_top_k();
  t.temperature = m.default_temperature();
  t.first_token = i % K;
  t.seed = kind == TokenSourceKind::kAutoregressive ? o.seed * 31 + i : o.seed * 17 + i;
  if (o.speed_spread) t.clips.speed_spread = *o.speed_spread;
  return t;
}

std::string SourceSuffix(TokenSourceKind kind) {
  switch (kind) {
    case TokenSourceKind::kUniform:
      return "";
    case TokenSourceKind::kDataFrequency:
      return " (data-frequency random tokens)";
    case TokenSourceKind::kAutoregressive:
      return " (AR tokens)";
    case TokenSourceKind::kClips:
      return " (clips tokens)";
  }
  return "";
}

// VQ-VAE-F: the decoder applied to each token source's tokens.
void AddVqVaeRows(const EvalOptions& o, const MotionModel& m, const Split& split, Report* report) {
  const int K = m.codebook_size();
  // The token space's ceiling: the training clips themselves, each frame
  // replaced by its token's decoding (what a policy that hit every token
  // exactly, in the data's own order, could at best reproduce).
  std::vector<Eigen::MatrixXd> recon;
  for (const MotionClip& c : split.train) {
    Eigen::MatrixXf x = c.frames;
    m.norm().Normalize(&x);
    Eigen::MatrixXf y = m.vqvae().DecodeTokens(m.vqvae().Tokenize(x));
    m.norm().Denormalize(&y);
    recon.push_back(y.cast<double>());
  }
  report->AddFixedRow("VQ-VAE reconstruction of the training clips", recon);
  for (TokenSourceKind kind : Sources(o, m)) {
    double hits = 0, total = 0;
    Generator gen = [&](int n, int len) {
      std::vector<Eigen::MatrixXf> xs;
      for (int s = 0; s < n; ++s) {
        std::unique_ptr<TokenSource> src = *m.MakeTokenSource(SourceOptions(o, m, kind, s, K));
        std::vector<int> tokens(len);
        for (int t = 0; t < len; ++t) tokens[t] = src->Next();
        Eigen::MatrixXf x = m.vqvae().DecodeTokens(tokens);
        const std::vector<int> back = m.vqvae().Tokenize(x);
        for (int t = 0; t < len; ++t) hits += back[t] == tokens[t];
        total += len;
        xs.push_back(std::move(x));
      }
      return Denormalize(m.norm(), std::move(xs));
    };
    const std::string name = kind == TokenSourceKind::kUniform ? "VQ-VAE-F (random tokens)"
                                                               : "VQ-VAE-F" + SourceSuffix(kind);
    // Read right after the scored batch, before the long runs add to it.
    report->AddMethod(
        name, gen, [&] { return hits / total; },
        kind == TokenSourceKind::kUniform ? "VQ-VAE-F" : "");
  }
}

void AddPolicyRows(const EvalOptions& o, const PolicyRef& ref, const MotionModel& m,
                   const Split& split, Report* report) {
  std::vector<MotionClip> starts = split.test;
  for (auto& c : starts) m.norm().Normalize(&c.frames);
  const int K = m.codebook_size();
  for (TokenSourceKind kind : Sources(o, m)) {
    double hit = 0;
    // `stage`: through the output stage, as streamed; else the bare policy.
    auto generator = [&](bool stage) -> Generator {
      return [&, stage](int n, int len) {
        auto source = [&](int i) -> std::unique_ptr<TokenSource> {
          return *m.MakeTokenSource(SourceOptions(o, m, kind, i, K));
        };
        if (!stage) {
          Rollouts r = GeneratePolicyRollouts(*m.policy(), starts, n, len, source, o.seed + 11);
          hit = HitRate(m.vqvae(), r);
          return Denormalize(m.norm(), r.frames);
        }
        // As the server streams them (engine/model/motion_stream.h).
        StreamRolloutOptions so;
        so.seqs = n;
        so.length = len;
        so.seed = o.seed + 11;
        so.root_motion = o.root_motion.value_or(DefaultRootMotion(kind == TokenSourceKind::kClips));
        StreamRollouts s = MakeStreamRollouts(m, starts, so, source);
        std::vector<Eigen::MatrixXd> raw;
        for (const Eigen::MatrixXf& x : s.frames) raw.push_back(x.cast<double>());
        Rollouts normalised{std::move(s.frames), std::move(s.tokens)};
        for (Eigen::MatrixXf& x : normalised.frames) m.norm().Normalize(&x);
        hit = HitRate(m.vqvae(), normalised);  // of the frames as streamed
        return raw;
      };
    };
    report->AddMethod(
        ref.label + SourceSuffix(kind), generator(true), [&] { return hit; },
        kind == TokenSourceKind::kUniform ? "Ours" : "");
    if (kind != TokenSourceKind::kUniform || !m.has_fitted_output()) continue;
    // The same policy without the output stage: what it adds (and costs).
    report->AddMethod(
        ref.label + " (policy output, no output stage)", generator(false), [&] { return hit; }, "");
  }
}

absl::Status AddArRows(const EvalOptions& o, const Split& split, Report* report) {
  absl::StatusOr<LoadedCheckpoint> a = ReadLatestVersion(o.model_root, o.ar_model);
  if (!a.ok()) return a.status();
  absl::StatusOr<ArBaseline> ar = ArBaseline::FromCheckpoint(a->checkpoint);
  if (!ar.ok()) return ar.status();
  std::vector<MotionClip> starts = split.test;
  for (auto& c : starts) a->checkpoint.norm.Normalize(&c.frames);
  for (bool sample : {false, true}) {
    Generator gen = [&](int n, int len) {
      return Denormalize(a->checkpoint.norm,
                         ar->Generate(starts, n, len, sample, o.seed + (sample ? 5 : 4)));
    };
    report->AddMethod(sample ? "Autoregressive (sampled)" : "Autoregressive (mean)", gen, nullptr,
                      sample ? "" : "Autoregressive");
  }
  return absl::OkStatus();
}

absl::StatusOr<std::shared_ptr<const MotionModel>> LoadLatest(const EvalOptions& o,
                                                              const std::string& name,
                                                              bool require_policy) {
  absl::StatusOr<LoadedCheckpoint> l = ReadLatestVersion(o.model_root, name);
  if (!l.ok()) return l.status();
  MotionModelOptions mo;
  mo.weights = o.weights;
  mo.low_rank = o.low_rank;
  mo.require_policy = require_policy;
  absl::StatusOr<std::shared_ptr<const MotionModel>> m = LoadMotionModel(l->checkpoint, mo);
  if (!m.ok())
    return absl::Status(m.status().code(), absl::StrCat(l->path, ": ", m.status().message()));
  if (const LowLevelPolicy* p = (*m)->policy().get();
      p && (p->window_rank() > 0 || p->hidden_rank() > 0 ||
            p->precision() != PackedMlp::Precision::kFp32)) {
    std::fprintf(stderr, "%s: %s, %s (%lld multiply-adds per frame)\n", l->path.c_str(),
                 DescribeLowRank(*p).c_str(), PackedMlp::PrecisionName(p->precision()),
                 static_cast<long long>(p->StepMacsPerFrame()));
  }
  return m;
}

// The latest version of model `name` under `model_root`, and in `data` the
// split it was trained against (its checkpoint's split settings).
absl::StatusOr<std::shared_ptr<const MotionModel>> LoadWithItsSplit(const EvalOptions& o,
                                                                    const std::string& name,
                                                                    DataSplitOptions* data) {
  absl::StatusOr<LoadedCheckpoint> l = ReadLatestVersion(o.model_root, name);
  if (!l.ok()) return l.status();
  const Checkpoint& c = l->checkpoint;
  if (auto v = c.GetDouble("data.fps"); v.ok()) data->fps = *v;
  if (auto v = c.GetDouble("data.test_fraction"); v.ok()) data->test_fraction = *v;
  if (auto v = c.GetInt("data.split_seed"); v.ok()) data->split_seed = static_cast<uint64_t>(*v);
  if (auto v = c.GetInt("data.head_from_body"); v.ok()) data->head_from_body = *v == 1;
  if (auto v = c.GetInt("data.head_only"); v.ok()) data->head_only = *v == 1;
  if (auto v = c.GetInt("data.folds"); v.ok()) data->folds = static_cast<int>(*v);
  if (auto v = c.GetInt("data.fold"); v.ok()) data->fold = static_cast<int>(*v);
  if (c.spec.kind != o.kind)
    return absl::InvalidArgumentError(name + ": model kind differs from --kind");
  return LoadMotionModel(c, {});
}

absl::StatusOr<LabelReportOptions> LabelOptions(const EvalOptions& o) {
  LabelReportOptions lo;
  lo.seqs = o.seqs;
  lo.length = std::min(o.length, 600);
  lo.pca = o.pca;
  lo.clusters = o.clusters;
  lo.seed = o.seed;
  lo.root_motion = o.root_motion;
  lo.jump = absl::GetFlag(FLAGS_jump);
  lo.jump_only = absl::GetFlag(FLAGS_jump_only);
  lo.root_speed_only = absl::GetFlag(FLAGS_root_speed_only);
  lo.default_only = absl::GetFlag(FLAGS_default_only);
  lo.stay = absl::GetFlag(FLAGS_stay);
  lo.speed_spread = o.speed_spread;
  lo.bridge_frames = absl::GetFlag(FLAGS_bridge_frames);
  lo.bridges.clear();
  for (const std::string& b : absl::GetFlag(FLAGS_bridges)) {
    int n = 0;
    if (!absl::SimpleAtoi(b, &n) || n < 0 || n > 16)
      return absl::InvalidArgumentError("--bridges: token counts 0..16");
    lo.bridges.push_back(n);
  }
  lo.entries.clear();
  for (const std::string& e : absl::GetFlag(FLAGS_entries)) {
    double f = 0;
    if (!absl::SimpleAtod(e, &f) || !(f >= 0 && f <= 1))
      return absl::InvalidArgumentError("--entries: fractions in [0, 1]");
    lo.entries.push_back(f);
  }
  return lo;
}

// `undriven-eval --labels --fold_models=A,B,...`: each model on the fold it
// was trained against, pooled (eval_labels.h).
absl::Status RunPooledLabels(const EvalOptions& o, const std::vector<std::string>& names) {
  absl::StatusOr<LabelReportOptions> lo = LabelOptions(o);
  if (!lo.ok()) return lo.status();
  std::vector<std::shared_ptr<const MotionModel>> models;
  std::vector<std::unique_ptr<LoadedSplit>> splits;
  std::map<int, std::string> fold_of;  // test fold -> model
  int folds = 0;
  for (const std::string& name : names) {
    DataSplitOptions data = o.data;
    absl::StatusOr<std::shared_ptr<const MotionModel>> m = LoadWithItsSplit(o, name, &data);
    if (!m.ok()) return m.status();
    if (data.folds < 2) {
      return absl::InvalidArgumentError(
          name + ": not trained on a K-fold split (--folds); --fold_models pools K-fold models");
    }
    if (folds != 0 && data.folds != folds) {
      return absl::InvalidArgumentError(
          absl::StrCat(name, ": trained on ", data.folds, " folds, the first model on ", folds));
    }
    folds = data.folds;
    if (auto [it, fresh] = fold_of.emplace(data.fold, name); !fresh) {
      return absl::InvalidArgumentError(
          absl::StrCat(name, " and ", it->second, " hold out the same fold (", data.fold, ")"));
    }
    absl::StatusOr<LoadedSplit> split = LoadAndSplit(data);
    if (!split.ok()) return split.status();
    models.push_back(*m);
    splits.push_back(std::make_unique<LoadedSplit>(*std::move(split)));
  }
  if (static_cast<int>(fold_of.size()) < folds) {
    std::printf("(%zu of %d folds: the pooled clips are not every take)\n\n", fold_of.size(),
                folds);
  }
  std::vector<LabelFold> pooled;
  for (size_t i = 0; i < models.size(); ++i) pooled.push_back({models[i].get(), splits[i].get()});
  return PrintPooledLabelReport(*lo, pooled);
}

absl::Status Run(EvalOptions o) {
  if (const std::vector<std::string> names = absl::GetFlag(FLAGS_fold_models); !names.empty()) {
    if (!absl::GetFlag(FLAGS_labels))
      return absl::InvalidArgumentError("--fold_models needs --labels");
    return RunPooledLabels(o, names);
  }
  std::shared_ptr<const MotionModel> base;
  if (!o.model.empty()) {
    // Evaluate on the split the model was trained against.
    absl::StatusOr<std::shared_ptr<const MotionModel>> m = LoadWithItsSplit(o, o.model, &o.data);
    if (!m.ok()) return m.status();
    base = *m;
  }
  if (const std::vector<std::string> csvs = absl::GetFlag(FLAGS_feet_csv); !csvs.empty()) {
    if (!base || !base->kinematics())
      return absl::InvalidArgumentError("--feet_csv needs a body --model");
    for (const std::string& path : csvs) {
      absl::StatusOr<std::string> text = ReadFile(path);
      if (!text.ok()) return text.status();
      std::vector<std::string> lines = absl::StrSplit(*text, '\n', absl::SkipEmpty());
      if (lines.size() < 2) return absl::InvalidArgumentError(path + ": no frames");
      const std::vector<std::string> head = absl::StrSplit(lines[0], ',');
      if (head != base->spec().names) {
        return absl::InvalidArgumentError(path + ": its header is not the model's channels");
      }
      Eigen::MatrixXf x(base->dim(), static_cast<Eigen::Index>(lines.size() - 1));
      for (size_t t = 1; t < lines.size(); ++t) {
        const std::vector<std::string> v = absl::StrSplit(lines[t], ',');
        for (int c = 0; c < base->dim(); ++c) {
          float f = 0;
          if (static_cast<size_t>(c) >= v.size() ||
              !absl::SimpleAtof(v[static_cast<size_t>(c)], &f))
            return absl::InvalidArgumentError(
                absl::StrCat(path, ": line ", t + 1, " is not a frame"));
          x(c, static_cast<Eigen::Index>(t - 1)) = f;
        }
      }
      const FootContactMeasures m = MeasureFootContact(*base->kinematics(), {x}, base->spec().fps);
      std::printf(
          "%s: %lld frames, planted-toe speed mean %.1f median %.1f (rig units/s), a "
          "planted foot in %.1f%% of frames\n",
          path.c_str(), static_cast<long long>(m.frames), m.planted_speed_mean,
          m.planted_speed_median, 100 * m.planted_share);
    }
    return absl::OkStatus();
  }
  absl::StatusOr<LoadedSplit> data = LoadAndSplit(o.data);
  if (!data.ok()) return data.status();
  if (absl::GetFlag(FLAGS_test_takes)) {
    std::set<std::string> takes;
    for (const MotionClip& c : data->split.test) {
      if (absl::StrContains(c.source, kMirroredMarker)) continue;
      takes.insert(std::string(TakeOfSource(c.source)));
    }
    for (const std::string& t : takes) std::printf("%s\n", t.c_str());
    return absl::OkStatus();
  }
  if (absl::GetFlag(FLAGS_labels)) {
    if (!base) return absl::InvalidArgumentError("--labels needs --model (or --fold_models)");
    absl::StatusOr<LabelReportOptions> lo = LabelOptions(o);
    if (!lo.ok()) return lo.status();
    return PrintLabelReport(*lo, *base, *data);
  }
  Report report(o, data->dataset.spec, data->split);
  report.AddReferenceRows();
  if (base) AddVqVaeRows(o, *base, data->split, &report);
  if (!o.ar_model.empty()) {
    if (absl::Status s = AddArRows(o, data->split, &report); !s.ok()) return s;
  }
  for (const PolicyRef& ref : o.policies) {
    absl::StatusOr<std::shared_ptr<const MotionModel>> m =
        LoadLatest(o, ref.model, /*require_policy=*/true);
    if (!m.ok()) return m.status();
    AddPolicyRows(o, ref, **m, data->split, &report);
  }
  report.Print(*data);
  if (o.figures.empty()) return absl::OkStatus();
  return WriteFigures(o.figures, data->dataset.spec, o.figure_feature, report.figure_seqs());
}

}  // namespace
}  // namespace undriven

int main(int argc, char** argv) {
  const undriven::ParsedCommandLine cl =
      undriven::ParseCommandLineOrExit(argc, argv, undriven::kUsage);
  if (!cl.positional.empty()) {
    return undriven::ExitCode("undriven-eval", absl::InvalidArgumentError("unexpected argument '" +
                                                                          cl.positional[0] + "'"));
  }
  absl::StatusOr<undriven::EvalOptions> o = undriven::EvalOptionsFromFlags();
  if (!o.ok()) return undriven::ExitCode("undriven-eval", o.status());
  return undriven::ExitCode("undriven-eval", undriven::Run(*std::move(o)));
}
