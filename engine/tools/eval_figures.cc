#include "engine/tools/eval_figures.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "engine/util/file.h"

namespace undriven {
namespace {

constexpr const char* kOrder[] = {"GT", "Autoregressive", "VQ-VAE-F", "Ours"};
constexpr int kFrames = 600;
constexpr int kBins = 40;

// The header line (gnuplot's columnhead reads it) and one row per frame.
std::string EvolutionTable(int f, const std::map<std::string, Eigen::MatrixXd>& seqs) {
  std::string out = "frame";
  for (const char* m : kOrder) {
    if (seqs.count(m)) absl::StrAppend(&out, " ", m);
  }
  out += "\n";
  for (int t = 0; t < kFrames; ++t) {
    absl::StrAppend(&out, t);
    for (const char* m : kOrder) {
      auto it = seqs.find(m);
      if (it == seqs.end()) continue;
      const Eigen::MatrixXd& s = it->second;
      if (t < s.cols()) {
        absl::StrAppendFormat(&out, " %.6f", s(f, t));
      } else {
        out += " NaN";
      }
    }
    out += "\n";
  }
  return out;
}

// Histogram range: the real data's range widened by half of it either side
// (a diverging method would otherwise flatten every curve); values beyond
// fall into the end bins.
void HistogramRange(int f, const std::map<std::string, Eigen::MatrixXd>& seqs, double* lo,
                    double* hi) {
  *lo = 1e300;
  *hi = -1e300;
  for (const auto& [m, s] : seqs) {
    if (m != "GT" && seqs.count("GT")) continue;
    if (!s.row(f).allFinite()) continue;
    *lo = std::min(*lo, s.row(f).minCoeff());
    *hi = std::max(*hi, s.row(f).maxCoeff());
  }
  if (!(*hi > *lo)) *hi = *lo + 1;
  const double pad = 0.5 * (*hi - *lo);
  *lo -= pad;
  *hi += pad;
}

std::string HistogramTable(int f, const std::map<std::string, Eigen::MatrixXd>& seqs, double lo,
                           double hi) {
  std::map<std::string, std::vector<double>> h;
  for (const auto& [m, s] : seqs) {
    std::vector<double> c(kBins, 0);
    for (int t = 0; t < s.cols(); ++t) {
      const double v = std::isfinite(s(f, t)) ? s(f, t) : hi;
      const int b = static_cast<int>((v - lo) / (hi - lo) * kBins);
      c[std::min(kBins - 1, std::max(0, b))] += 1.0 / s.cols();
    }
    h[m] = c;
  }
  std::string out = "bin_centre";
  for (const char* m : kOrder) {
    if (seqs.count(m)) absl::StrAppend(&out, " ", m);
  }
  out += "\n";
  for (int b = 0; b < kBins; ++b) {
    absl::StrAppendFormat(&out, "%.6f", lo + (b + 0.5) * (hi - lo) / kBins);
    for (const char* m : kOrder) {
      if (h.count(m)) absl::StrAppendFormat(&out, " %.6f", h[m][b]);
    }
    out += "\n";
  }
  return out;
}

}  // namespace

absl::Status WriteFigures(const std::string& dir, const FeatureSpec& spec,
                          const std::string& feature,
                          const std::map<std::string, Eigen::MatrixXd>& seqs) {
  int f = 0;
  if (!feature.empty()) {
    auto it = std::find(spec.names.begin(), spec.names.end(), feature);
    if (it == spec.names.end())
      return absl::InvalidArgumentError("--figure_feature is not a feature name");
    f = static_cast<int>(it - spec.names.begin());
  }
  std::filesystem::create_directories(dir);
  const std::string kind = MotionKindName(spec.kind);
  double lo, hi;
  HistogramRange(f, seqs, &lo, &hi);
  const std::string evo_dat = dir + "/" + kind + "_evolution.dat",
                    hist_dat = dir + "/" + kind + "_distribution.dat";
  if (absl::Status s = WriteFileAtomic(evo_dat, EvolutionTable(f, seqs)); !s.ok()) return s;
  if (absl::Status s = WriteFileAtomic(hist_dat, HistogramTable(f, seqs, lo, hi)); !s.ok())
    return s;
  int cols = 0;
  for (const char* m : kOrder) cols += seqs.count(m) ? 1 : 0;
  const std::string& name = spec.names[f];
  const std::string gp = absl::StrCat(
      "set terminal pngcairo size 1000,400 noenhanced\nset key outside right\nset grid\n",
      "set output '", dir, "/", kind, "_evolution.png'\n", "set title '", name, " over time (",
      kind, ")'\nset xlabel 'frame'\n", absl::StrFormat("set yrange [%g:%g]\n", lo, hi),
      "plot for [i=2:", cols + 1, "] '", evo_dat, "' using 1:i with lines title columnhead(i)\n",
      "set output '", dir, "/", kind, "_distribution.png'\nset autoscale y\n",
      "set title 'Distribution of ", name, " (", kind, ")'\nset xlabel '", name,
      "'\nset ylabel 'share of frames'\n", "plot for [i=2:", cols + 1, "] '", hist_dat,
      "' using 1:i with linespoints title columnhead(i)\n");
  const std::string gp_path = dir + "/" + kind + "_figures.gp";
  if (absl::Status s = WriteFileAtomic(gp_path, gp); !s.ok()) return s;
  const std::string cmd = "gnuplot '" + gp_path + "'";
  if (std::system(cmd.c_str()) != 0) return absl::InternalError("gnuplot failed: " + cmd);
  std::printf("\nfigures: %s/%s_evolution.png, %s/%s_distribution.png\n", dir.c_str(), kind.c_str(),
              dir.c_str(), kind.c_str());
  return absl::OkStatus();
}

}  // namespace undriven
