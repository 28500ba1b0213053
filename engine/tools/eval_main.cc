// undriven-eval: the quality report (paper sec. 5) as a markdown table.
//
//   undriven-eval --kind=face [--model_root=models --model=face] [--seqs=8 --length=2000]
//
// Rows: GT (one half of the test split against the other), Random-5 and
// SRandom-5 (real training clips concatenated); with --model, VQ-VAE-F (the
// VQ-VAE decoder applied to random, data-frequency random and token-prior
// tokens, a new random one every --clip frames); with --ar_model, the
// continuous autoregressive baseline (mean and sampled); with --policies,
// each low-level policy under the same token sources. A second table gives
// drift (FD-5 between the first and last tenth of --long-frame runs) and
// periodicity (largest autocorrelation peak of PC 1 beyond lag 20). Columns: FD-5 / FD-10 in PCA space (PCA and normalisation
// fitted on the test split only), velocity FD-5 (frame differences, PCA
// space), raw-space FD-5 / FD-10 for bodies, Div (entropy in bits of k-means
// cluster ids, k-means++ with --clusters on the test frames) and Hit (share of
// frames whose token is the one asked for).
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <limits>
#include <map>
#include <string>
#include <vector>

#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "engine/checkpoint/model_dir.h"
#include "engine/metrics/baselines.h"
#include "engine/metrics/frechet.h"
#include "engine/metrics/kmeans.h"
#include "engine/metrics/pca.h"
#include "engine/policy/ar_baseline.h"
#include "engine/policy/generate.h"
#include "engine/policy/policy.h"
#include "engine/tokens/token_source.h"
#include "engine/util/file.h"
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
    for (const Eigen::MatrixXd& s : generated) {
      if (!s.allFinite() || s.cwiseAbs().maxCoeff() > 1e9) {
        r.fd5 = r.fd10 = r.vel5 = r.raw5 = r.raw10 = std::numeric_limits<double>::infinity();
        r.div = -1;
        return r;  // a run that left every scale behind has no meaningful distance
      }
    }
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

  // FD-5 (PCA) between the first and the last `span` frames of long runs.
  double Drift(const std::vector<Eigen::MatrixXd>& long_runs, int span) {
    for (const auto& s : long_runs) {
      if (!s.allFinite() || s.cwiseAbs().maxCoeff() > 1e9) return std::numeric_limits<double>::infinity();
    }
    std::vector<Eigen::MatrixXd> head, tail;
    for (const auto& s : long_runs) {
      head.push_back(pca_.Project(s.leftCols(span)));
      tail.push_back(pca_.Project(s.rightCols(span)));
    }
    return FdT(head, tail, 5, max_clips_, &rng_);
  }

  // Mean over sequences of the largest autocorrelation peak of PC 1 at lags
  // 21 .. min(500, L/2): near 1 = the motion repeats itself.
  double Periodicity(const std::vector<Eigen::MatrixXd>& seqs) {
    double sum = 0;
    int n = 0;
    for (const auto& s : seqs) {
      const int L = static_cast<int>(s.cols());
      const int max_lag = std::min(500, L / 2);
      if (max_lag <= 21) continue;
      Eigen::VectorXd x = pca_.Project(s).row(0).transpose();
      x.array() -= x.mean();
      const double var = x.squaredNorm();
      if (var <= 1e-12) {
        sum += 1.0;  // perfectly still: a fixed point repeats forever
        ++n;
        continue;
      }
      std::vector<double> r(max_lag + 2, 0.0);
      for (int k = 20; k <= max_lag + 1; ++k) r[k] = x.head(L - k).dot(x.tail(L - k)) / var;
      double peak = 0;
      for (int k = 21; k <= max_lag; ++k) {
        if (r[k] >= r[k - 1] && r[k] >= r[k + 1]) peak = std::max(peak, r[k]);
      }
      sum += peak;
      ++n;
    }
    return n ? sum / n : -1;
  }

  Eigen::MatrixXd Project(const Eigen::MatrixXd& s) const { return pca_.Project(s); }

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

// Writes <dir>/<kind>_evolution.png (the chosen feature over time, paper
// Fig. 4b / 5b) and <dir>/<kind>_distribution.png (its histogram, Fig. 5a)
// with gnuplot, from data files kept next to them.
absl::Status WriteFigures(const std::string& dir, const FeatureSpec& spec, const std::string& feature,
                          const std::map<std::string, Eigen::MatrixXd>& seqs) {
  int f = 0;
  if (!feature.empty()) {
    auto it = std::find(spec.names.begin(), spec.names.end(), feature);
    if (it == spec.names.end()) return absl::InvalidArgumentError("--figure_feature is not a feature name");
    f = static_cast<int>(it - spec.names.begin());
  }
  std::filesystem::create_directories(dir);
  const std::string kind = MotionKindName(spec.kind);
  const char* order[] = {"GT", "Autoregressive", "VQ-VAE-F", "Ours"};
  std::string evo = "# frame";
  for (const char* m : order) {
    if (seqs.count(m)) absl::StrAppend(&evo, " ", m);
  }
  evo += "\n";
  const int T = 600;
  for (int t = 0; t < T; ++t) {
    absl::StrAppend(&evo, t);
    for (const char* m : order) {
      auto it = seqs.find(m);
      if (it == seqs.end()) continue;
      const Eigen::MatrixXd& s = it->second;
      absl::StrAppendFormat(&evo, t < s.cols() ? " %.6f" : " NaN", t < s.cols() ? s(f, t) : 0.0);
    }
    evo += "\n";
  }
  // Histograms over 40 bins of the real data's range widened by half of it
  // either side (a diverging method would otherwise flatten every curve);
  // values beyond fall into the end bins.
  double lo = 1e300, hi = -1e300;
  for (const auto& [m, s] : seqs) {
    if (m != "GT" && seqs.count("GT")) continue;
    if (!s.row(f).allFinite()) continue;
    lo = std::min(lo, s.row(f).minCoeff());
    hi = std::max(hi, s.row(f).maxCoeff());
  }
  if (!(hi > lo)) hi = lo + 1;
  const double pad = 0.5 * (hi - lo);
  lo -= pad;
  hi += pad;
  const int bins = 40;
  std::string hist = "# bin_centre";
  for (const char* m : order) {
    if (seqs.count(m)) absl::StrAppend(&hist, " ", m);
  }
  hist += "\n";
  std::map<std::string, std::vector<double>> h;
  for (const auto& [m, s] : seqs) {
    std::vector<double> c(bins, 0);
    for (int t = 0; t < s.cols(); ++t) {
      const double v = std::isfinite(s(f, t)) ? s(f, t) : hi;
      int b = static_cast<int>((v - lo) / (hi - lo) * bins);
      c[std::min(bins - 1, std::max(0, b))] += 1.0 / s.cols();
    }
    h[m] = c;
  }
  for (int b = 0; b < bins; ++b) {
    absl::StrAppendFormat(&hist, "%.6f", lo + (b + 0.5) * (hi - lo) / bins);
    for (const char* m : order) {
      if (h.count(m)) absl::StrAppendFormat(&hist, " %.6f", h[m][b]);
    }
    hist += "\n";
  }
  const std::string evo_dat = dir + "/" + kind + "_evolution.dat", hist_dat = dir + "/" + kind + "_distribution.dat";
  if (absl::Status s = WriteFileAtomic(evo_dat, evo); !s.ok()) return s;
  if (absl::Status s = WriteFileAtomic(hist_dat, hist); !s.ok()) return s;
  int cols = 0;
  for (const char* m : order) cols += seqs.count(m) ? 1 : 0;
  std::string gp = absl::StrCat("set terminal pngcairo size 1000,400 noenhanced\nset key outside right\nset grid\n",
                                "set output '", dir, "/", kind, "_evolution.png'\n",
                                "set title '", spec.names[f], " over time (", kind, ")'\nset xlabel 'frame'\n",
                                absl::StrFormat("set yrange [%g:%g]\n", lo, hi),
                                "plot for [i=2:", cols + 1, "] '", evo_dat, "' using 1:i with lines title columnhead(i)\n",
                                "set output '", dir, "/", kind, "_distribution.png'\nset autoscale y\n",
                                "set title 'Distribution of ", spec.names[f], " (", kind, ")'\nset xlabel '",
                                spec.names[f], "'\nset ylabel 'share of frames'\n",
                                "plot for [i=2:", cols + 1, "] '", hist_dat, "' using 1:i with linespoints title columnhead(i)\n");
  // columnhead needs a header line without '#'.
  const std::string gp_path = dir + "/" + kind + "_figures.gp";
  if (absl::Status s = WriteFileAtomic(gp_path, gp); !s.ok()) return s;
  for (const std::string& p : {evo_dat, hist_dat}) {
    absl::StatusOr<std::string> t = ReadFile(p);
    if (!t.ok()) return t.status();
    if (absl::Status s = WriteFileAtomic(p, t->substr(2)); !s.ok()) return s;  // drop "# "
  }
  const std::string cmd = "gnuplot '" + gp_path + "'";
  if (std::system(cmd.c_str()) != 0) return absl::InternalError("gnuplot failed: " + cmd);
  std::printf("\nfigures: %s/%s_evolution.png, %s/%s_distribution.png\n", dir.c_str(), kind.c_str(), dir.c_str(),
              kind.c_str());
  return absl::OkStatus();
}

std::string Cell(double v) {
  if (!std::isfinite(v) || v > 1e12) return "diverged";
  return v < 0 ? "—" : absl::StrFormat("%.3f", v);
}

int Run(Flags& flags) {
  absl::StatusOr<MotionKind> kind = ParseMotionKind(flags.Str("kind", ""));
  if (!kind.ok()) return Fail(kind.status());
  const std::string model_root = flags.Str("model_root", "");
  const std::string model_name = flags.Str("model", "");
  const int seqs = static_cast<int>(flags.Int("seqs", 8));
  const int length = static_cast<int>(flags.Int("length", 2000));
  const std::string weights = flags.Str("weights", "fp32");
  if (weights != "fp32" && weights != "bf16") {
    return Fail(absl::InvalidArgumentError("--weights must be fp32 or bf16"));
  }
  const PackedMlp::Precision precision =
      weights == "bf16" ? PackedMlp::Precision::kBf16 : PackedMlp::Precision::kFp32;
  const int pca_k = static_cast<int>(flags.Int("pca", 20));
  const int clusters = static_cast<int>(flags.Int("clusters", 100));
  const int max_clips = static_cast<int>(flags.Int("max_clips", 20000));
  const int clip = static_cast<int>(flags.Int("clip", 20));
  const uint64_t seed = static_cast<uint64_t>(flags.Int("seed", 1));
  const int long_frames = static_cast<int>(flags.Int("long", 20000));
  const int long_seqs = static_cast<int>(flags.Int("long_seqs", 4));
  const std::string ar_model = flags.Str("ar_model", "");
  const std::string figures = flags.Str("figures", "");
  const std::string figure_feature = flags.Str("figure_feature", "");
  std::vector<std::string> policies;
  for (absl::string_view p : absl::StrSplit(flags.Str("policies", ""), ',', absl::SkipEmpty())) policies.emplace_back(p);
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
  // Rows from here on generate sequences; each method also gets a long run
  // (drift, periodicity) and, for the figures, its first sequence.
  struct Unlimited {
    std::string name;
    double drift = -1, periodicity = -1;
  };
  std::vector<Unlimited> unlimited;
  std::map<std::string, Eigen::MatrixXd> figure_seqs;
  {
    std::vector<Eigen::MatrixXd> real_long;
    for (const auto& c : reference) real_long.push_back(c);
    unlimited.push_back({"GT (test clips)", -1, ev.Periodicity(real_long)});
    for (const auto& c : reference) {
      if (c.cols() >= 600) {
        figure_seqs["GT"] = c;
        break;
      }
    }
    if (!figure_seqs.count("GT") && !reference.empty()) figure_seqs["GT"] = reference.front();
  }
  auto add_long = [&](const std::string& name, const std::function<std::vector<Eigen::MatrixXd>(int, int)>& gen) {
    if (long_frames <= 0) return;
    std::vector<Eigen::MatrixXd> runs = gen(long_seqs, long_frames);
    std::vector<Eigen::MatrixXd> first2k;
    for (const auto& r : runs) first2k.push_back(r.leftCols(std::min<Eigen::Index>(2000, r.cols())));
    unlimited.push_back({name, ev.Drift(runs, std::min(2000, long_frames / 10)), ev.Periodicity(first2k)});
  };
  auto denorm = [](const NormStats& norm, std::vector<Eigen::MatrixXf> seqs) {
    std::vector<Eigen::MatrixXd> out;
    for (auto& s : seqs) {
      norm.Denormalize(&s);
      out.push_back(s.cast<double>());
    }
    return out;
  };
  if (loaded.ok()) {
    absl::StatusOr<VqVae> vq = VqVae::FromCheckpoint(loaded->checkpoint);
    if (!vq.ok()) return Fail(vq.status());
    const NormStats& norm = loaded->checkpoint.norm;
    std::shared_ptr<const TokenPrior> prior;
    if (loaded->checkpoint.config.count("prior.codebook_size")) {
      absl::StatusOr<std::shared_ptr<const TokenPrior>> p = TokenPrior::FromCheckpoint(loaded->checkpoint);
      if (!p.ok()) return Fail(p.status());
      prior = *p;
    }
    const int K = vq->codebook_size();
    auto vq_rows = [&](const std::string& label, int src_kind, int n, int len) {
      const bool ar = src_kind == 2;
      std::vector<Eigen::MatrixXf> xs;
      double hits = 0, total = 0;
      for (int s = 0; s < n; ++s) {
        std::unique_ptr<TokenSource> src;
        if (ar) {
          src = std::make_unique<AutoregressiveTokens>(prior, 5, static_cast<int>(s % K), seed * 31 + s);
        } else if (src_kind == 1) {
          src = std::make_unique<RandomTokens>(K, clip, seed * 17 + s, prior->unigram());
        } else {
          src = std::make_unique<RandomTokens>(K, clip, seed * 17 + s);
        }
        std::vector<int> tokens(len);
        for (int t = 0; t < len; ++t) tokens[t] = src->Next();
        Eigen::MatrixXf x = vq->DecodeTokens(tokens);
        std::vector<int> back = vq->Tokenize(x);
        for (int t = 0; t < len; ++t) hits += back[t] == tokens[t];
        total += len;
        xs.push_back(x);
      }
      (void)label;
      return std::make_pair(denorm(norm, xs), hits / total);
    };
    for (int src_kind : {0, 1, 2}) {
      if (src_kind > 0 && !prior) continue;
      if (src_kind == 1 && prior->unigram().empty()) continue;
      const std::string name = src_kind == 2   ? "VQ-VAE-F (AR tokens)"
                               : src_kind == 1 ? "VQ-VAE-F (data-frequency random tokens)"
                                               : "VQ-VAE-F (random tokens)";
      auto [gen, hit] = vq_rows(name, src_kind, seqs, length);
      Row r = ev.Score(name, gen);
      r.hit = hit;
      rows.push_back(r);
      if (src_kind == 0) figure_seqs["VQ-VAE-F"] = gen.front();
      add_long(name, [&](int n, int len) { return vq_rows(name, src_kind, n, len).first; });
    }
  }
  if (!ar_model.empty()) {
    absl::StatusOr<LoadedCheckpoint> a = ReadLatestVersion(model_root, ar_model);
    if (!a.ok()) return Fail(a.status());
    absl::StatusOr<ArBaseline> ar = ArBaseline::FromCheckpoint(a->checkpoint);
    if (!ar.ok()) return Fail(ar.status());
    std::vector<MotionClip> starts = split.test;
    for (auto& c : starts) a->checkpoint.norm.Normalize(&c.frames);
    for (bool sample : {false, true}) {
      const std::string name = sample ? "Autoregressive (sampled)" : "Autoregressive (mean)";
      auto gen = [&](int n, int len) {
        return denorm(a->checkpoint.norm, ar->Generate(starts, n, len, sample, seed + (sample ? 5 : 4)));
      };
      std::vector<Eigen::MatrixXd> g = gen(seqs, length);
      rows.push_back(ev.Score(name, g));
      if (!sample) figure_seqs["Autoregressive"] = g.front();
      add_long(name, gen);
    }
  }
  for (const std::string& spec : policies) {
    const size_t colon = spec.find(':');
    const std::string name = spec.substr(0, colon);
    const std::string label = colon == std::string::npos ? name : spec.substr(colon + 1);
    absl::StatusOr<LoadedCheckpoint> p = ReadLatestVersion(model_root, name);
    if (!p.ok()) return Fail(p.status());
    absl::StatusOr<std::shared_ptr<const LowLevelPolicy>> policy =
        LowLevelPolicy::FromCheckpoint(p->checkpoint, PackedMlp::Kernel::kAuto, precision);
    if (!policy.ok()) return Fail(policy.status());
    std::shared_ptr<const TokenPrior> prior;
    if (p->checkpoint.config.count("prior.codebook_size")) {
      absl::StatusOr<std::shared_ptr<const TokenPrior>> pr = TokenPrior::FromCheckpoint(p->checkpoint);
      if (!pr.ok()) return Fail(pr.status());
      prior = *pr;
    }
    std::vector<MotionClip> starts = split.test;
    for (auto& c : starts) p->checkpoint.norm.Normalize(&c.frames);
    const int K = (*policy)->vqvae().codebook_size();
    // 0: uniform random tokens (the paper's), 1: random by data frequency, 2: the token prior.
    for (int src_kind : {0, 1, 2}) {
      if (src_kind > 0 && !prior) continue;
      if (src_kind == 1 && prior->unigram().empty()) continue;
      const bool ar = src_kind == 2;
      const std::string row_name =
          src_kind == 0 ? label : src_kind == 1 ? label + " (data-frequency random tokens)" : label + " (AR tokens)";
      double hit = 0;
      auto gen = [&](int n, int len) {
        Rollouts r = GeneratePolicyRollouts(
            **policy, starts, n, len,
            [&](int i) -> std::unique_ptr<TokenSource> {
              if (ar) return std::make_unique<AutoregressiveTokens>(prior, 5, i % K, seed * 31 + i);
              if (src_kind == 1) return std::make_unique<RandomTokens>(K, clip, seed * 17 + i, prior->unigram());
              return std::make_unique<RandomTokens>(K, clip, seed * 17 + i);
            },
            seed + 11);
        hit = HitRate((*policy)->vqvae(), r);
        return denorm(p->checkpoint.norm, r.frames);
      };
      std::vector<Eigen::MatrixXd> g = gen(seqs, length);
      Row row = ev.Score(row_name, g);
      row.hit = hit;
      rows.push_back(row);
      if (src_kind == 0 && !figure_seqs.count("Ours")) figure_seqs["Ours"] = g.front();
      add_long(row_name, gen);
    }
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
  if (!unlimited.empty() && long_frames > 0) {
    std::printf("\n| Method | Drift FD-5 (frames 0-%d vs %d-%d) | Periodicity (PC1 autocorr. peak, lag > 20) |\n|---|---|---|\n",
                std::min(2000, long_frames / 10), long_frames - std::min(2000, long_frames / 10), long_frames);
    for (const Unlimited& u : unlimited) {
      std::printf("| %s | %s | %s |\n", u.name.c_str(), Cell(u.drift).c_str(), Cell(u.periodicity).c_str());
    }
  }
  if (!figures.empty()) {
    if (absl::Status s = WriteFigures(figures, data->dataset.spec, figure_feature, figure_seqs); !s.ok()) return Fail(s);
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
                                "split_seed", "config", "help", "policies", "ar_model", "long", "long_seqs",
                                "figures", "figure_feature", "weights"});
  if (!s.ok() || flags.Has("help") || !flags.positional().empty()) {
    if (!s.ok()) std::fprintf(stderr, "undriven-eval: %s\n", std::string(s.message()).c_str());
    std::fputs("usage: undriven-eval --kind=body|face [--model_root=DIR --model=NAME] [--data=DIR]\n"
               "  [--policies=model[:label],...] [--ar_model=NAME] [--long=20000 --long_seqs=4]\n"
               "  [--figures=DIR --figure_feature=NAME] [--weights=fp32|bf16 (the policies' step weights)]\n"
               "  [--seqs=8 --length=2000 --pca=20 --clusters=100 --clip=20 --seed=1 --max_clips=20000]\n",
               stderr);
    return 2;
  }
  return undriven::Run(flags);
}
