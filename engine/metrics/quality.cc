#include "engine/metrics/quality.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <limits>

#include "engine/metrics/frechet.h"

namespace undriven {
namespace {

Eigen::MatrixXd Concat(const std::vector<Eigen::MatrixXd>& seqs) {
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

// A run that left every scale behind has no meaningful distance.
bool Diverged(const Eigen::MatrixXd& s) { return !s.allFinite() || s.cwiseAbs().maxCoeff() > 1e9; }

// The rows `channels` of every column of `frames`.
Eigen::MatrixXd Rows(const Eigen::MatrixXd& frames, const std::vector<int>& channels) {
  Eigen::MatrixXd out(static_cast<Eigen::Index>(channels.size()), frames.cols());
  for (size_t i = 0; i < channels.size(); ++i) out.row(i) = frames.row(channels[i]);
  return out;
}

// The group of a face channel's name: its first word, two for Left/Right.
std::string FaceGroup(const std::string& name) {
  size_t end = 1;
  for (int words = 0; end <= name.size(); ++end) {
    if (end == name.size() || std::isupper(static_cast<unsigned char>(name[end]))) {
      ++words;
      const std::string first = name.substr(0, end);
      if (words == 2 || (first != "Left" && first != "Right")) break;
    }
  }
  return name.substr(0, std::min(end, name.size()));
}

}  // namespace

std::vector<FeatureGroup> GroupFeatures(const std::vector<std::string>& names, bool body) {
  std::vector<FeatureGroup> groups;
  for (size_t i = 0; i < names.size(); ++i) {
    std::string g;
    if (body) {
      const size_t r6 = names[i].find("_r6_");
      g = r6 == std::string::npos ? "root" : names[i].substr(0, r6);
    } else {
      g = FaceGroup(names[i]);
    }
    auto it = std::find_if(groups.begin(), groups.end(),
                           [&](const FeatureGroup& x) { return x.name == g; });
    if (it == groups.end()) it = groups.insert(groups.end(), FeatureGroup{g, {}});
    it->channels.push_back(static_cast<int>(i));
  }
  return groups;
}

double AutocorrelationPeak(Eigen::VectorXd x, int max_lag) {
  const int L = static_cast<int>(x.size());
  x.array() -= x.mean();
  const double var = x.squaredNorm();
  if (var <= 1e-12) return 1.0;  // perfectly still: a fixed point repeats forever
  std::vector<double> r(max_lag + 2, 0.0);
  for (int k = 20; k <= max_lag + 1; ++k) r[k] = x.head(L - k).dot(x.tail(L - k)) / var;
  double peak = 0;
  for (int k = 21; k <= max_lag; ++k) {
    if (r[k] >= r[k - 1] && r[k] >= r[k + 1]) peak = std::max(peak, r[k]);
  }
  return peak;
}

std::vector<Eigen::MatrixXd> ToDouble(const std::vector<MotionClip>& clips) {
  std::vector<Eigen::MatrixXd> out;
  for (const MotionClip& c : clips) out.push_back(c.frames.cast<double>());
  return out;
}

QualityEvaluator::QualityEvaluator(const std::vector<Eigen::MatrixXd>& reference, int pca_k,
                                   int clusters, int max_clips, bool raw, uint64_t seed)
    : raw_(raw), max_clips_(max_clips), rng_(seed) {
  Eigen::MatrixXd all = Concat(reference);
  pca_ = Pca::Fit(all, pca_k, /*standardize=*/raw);
  ref_raw_ = reference;
  for (const Eigen::MatrixXd& s : reference) ref_pca_.push_back(pca_.Project(s));
  Rng km_rng(seed + 17);
  kmeans_ = FitKMeans(pca_.Project(all), clusters, &km_rng);
}

QualityRow QualityEvaluator::Score(const std::string& name,
                                   const std::vector<Eigen::MatrixXd>& generated,
                                   const std::vector<Eigen::MatrixXd>* reference_raw) {
  QualityRow r;
  r.name = name;
  for (const Eigen::MatrixXd& s : generated) {
    if (Diverged(s)) {
      r.fd5 = r.fd10 = r.vel5 = r.raw5 = r.raw10 = std::numeric_limits<double>::infinity();
      r.div = -1;
      return r;
    }
  }
  std::vector<Eigen::MatrixXd> gen_pca, ref_pca;
  for (const Eigen::MatrixXd& s : generated) gen_pca.push_back(pca_.Project(s));
  if (reference_raw) {
    for (const Eigen::MatrixXd& s : *reference_raw) ref_pca.push_back(pca_.Project(s));
  }
  const std::vector<Eigen::MatrixXd>& rp = reference_raw ? ref_pca : ref_pca_;
  const std::vector<Eigen::MatrixXd>& rr = reference_raw ? *reference_raw : ref_raw_;
  FdParts parts;
  r.fd5 = FdT(gen_pca, rp, 5, max_clips_, &rng_, &parts);
  r.fd5_mean = parts.mean;
  r.fd5_spread = parts.spread;
  r.fd10 = FdT(gen_pca, rp, 10, max_clips_, &rng_);
  r.vel5 = FdT(Differences(gen_pca), Differences(rp), 5, max_clips_, &rng_);
  if (raw_) {
    r.raw5 = FdT(generated, rr, 5, max_clips_, &rng_);
    r.raw10 = FdT(generated, rr, 10, max_clips_, &rng_);
  }
  r.div = ClusterEntropyBits(kmeans_, Concat(gen_pca));
  if (!groups_.empty()) {
    const std::vector<GroupFit> gen = FitGroups(generated);
    const std::vector<GroupFit> ref = reference_raw ? FitGroups(*reference_raw) : ref_groups_;
    for (size_t i = 0; i < groups_.size(); ++i) {
      const FdParts pose = FrechetParts(gen[i].pose, ref[i].pose);
      r.group_pose.push_back(std::max(0.0, pose.mean + pose.spread));
      r.group_pose_mean.push_back(pose.mean);
      const double ref_trace = ref[i].pose.cov.trace();
      r.group_pose_scale.push_back(ref_trace > 0 ? std::sqrt(gen[i].pose.cov.trace() / ref_trace)
                                                 : -1);
      r.group_vel.push_back(FrechetDistance(gen[i].vel, ref[i].vel));
    }
  }
  return r;
}

void QualityEvaluator::SetGroups(std::vector<FeatureGroup> groups) {
  groups_ = std::move(groups);
  ref_groups_ = FitGroups(ref_raw_);
}

std::vector<QualityEvaluator::GroupFit> QualityEvaluator::FitGroups(
    const std::vector<Eigen::MatrixXd>& seqs) const {
  std::vector<Eigen::MatrixXd> st;
  for (const Eigen::MatrixXd& s : seqs) st.push_back(pca_.Standardize(s));
  const Eigen::MatrixXd frames = Concat(st), diffs = Concat(Differences(st));
  std::vector<GroupFit> out;
  for (const FeatureGroup& g : groups_)
    out.push_back({FitGaussian(Rows(frames, g.channels)), FitGaussian(Rows(diffs, g.channels))});
  return out;
}

double QualityEvaluator::Drift(const std::vector<Eigen::MatrixXd>& long_runs, int span) {
  for (const auto& s : long_runs) {
    if (Diverged(s)) return std::numeric_limits<double>::infinity();
  }
  std::vector<Eigen::MatrixXd> head, tail;
  for (const auto& s : long_runs) {
    head.push_back(pca_.Project(s.leftCols(span)));
    tail.push_back(pca_.Project(s.rightCols(span)));
  }
  return FdT(head, tail, 5, max_clips_, &rng_);
}

double QualityEvaluator::Periodicity(const std::vector<Eigen::MatrixXd>& seqs) const {
  double sum = 0;
  int n = 0;
  for (const auto& s : seqs) {
    const int max_lag = std::min(500, static_cast<int>(s.cols()) / 2);
    if (max_lag <= 21) continue;
    sum += AutocorrelationPeak(pca_.Project(s).row(0).transpose(), max_lag);
    ++n;
  }
  return n ? sum / n : -1;
}

}  // namespace undriven
