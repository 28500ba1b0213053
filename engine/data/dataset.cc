#include "engine/data/dataset.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <map>
#include <string_view>
#include <system_error>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "engine/data/body_features.h"
#include "engine/data/bvh.h"
#include "engine/data/face_features.h"
#include "engine/data/labels.h"
#include "engine/data/livelink.h"
#include "engine/util/file.h"

namespace undriven {
namespace {

namespace fs = std::filesystem;

absl::StatusOr<std::vector<std::string>> ListFiles(const std::vector<std::string>& paths,
                                                   absl::string_view ext) {
  std::vector<std::string> files;
  for (const std::string& p : paths) {
    std::error_code ec;
    if (fs::is_directory(p, ec)) {
      for (fs::recursive_directory_iterator it(p, ec), end; !ec && it != end; it.increment(ec)) {
        if (it->is_regular_file() && absl::EndsWithIgnoreCase(it->path().string(), ext)) {
          files.push_back(it->path().string());
        }
      }
      if (ec) return absl::NotFoundError(absl::StrCat("cannot list ", p, ": ", ec.message()));
    } else if (fs::is_regular_file(p, ec)) {
      files.push_back(p);
    } else {
      return absl::NotFoundError(absl::StrCat("no such file or folder: ", p));
    }
  }
  std::sort(files.begin(), files.end());
  files.erase(std::unique(files.begin(), files.end()), files.end());
  if (files.empty()) {
    return absl::NotFoundError(absl::StrCat("no ", ext, " files under the given paths"));
  }
  return files;
}

}  // namespace

int64_t Dataset::TotalFrames() const {
  int64_t n = 0;
  for (const MotionClip& c : clips) n += c.num_frames();
  return n;
}

absl::StatusOr<Dataset> LoadDataset(const LoadOptions& options) {
  const bool body = options.kind == MotionKind::kBody;
  absl::StatusOr<std::vector<std::string>> files = ListFiles(options.paths, body ? ".bvh" : ".csv");
  if (!files.ok()) return files.status();
  Dataset ds;
  ds.spec.kind = options.kind;
  ds.spec.fps = options.fps;
  BodyRig rig;
  for (size_t i = 0; i < files->size(); ++i) {
    const std::string& path = (*files)[i];
    absl::StatusOr<std::string> text = ReadFile(path);
    if (!text.ok()) return text.status();
    absl::StatusOr<MotionClip> clip;
    if (body) {
      absl::StatusOr<BvhClip> bvh = ParseBvh(*text, path);
      if (!bvh.ok()) return bvh.status();
      if (i == 0) {
        absl::StatusOr<BodyRig> r = MakeBodyRig(*bvh, options.motion_root);
        if (!r.ok()) return r.status();
        rig = *std::move(r);
        ds.spec = BodySpecFromRig(rig, options.fps);
      }
      clip = BodyClipFromBvh(*bvh, rig, path, options.fps);
    } else {
      absl::StatusOr<LiveLinkTake> take = ParseLiveLinkCsv(*text, path);
      if (!take.ok()) return take.status();
      ds.lost_rows += take->lost_rows;
      clip = FaceClipFromTake(*take, path, &ds.spec);
    }
    if (!clip.ok()) return clip.status();
    if (body) {
      absl::StatusOr<ClipLabels> labels = ReadBodyLabels(path);
      if (!labels.ok()) return labels.status();
      clip->action = std::move(labels->action);
      clip->style = std::move(labels->style);
    } else {
      clip->style = FaceEmotionFromPath(path);
    }
    if (clip->num_frames() < options.min_frames) {
      ++ds.skipped_clips;
      continue;
    }
    ds.clips.push_back(*std::move(clip));
  }
  if (ds.clips.empty()) return absl::InvalidArgumentError("every clip is shorter than min_frames");
  return ds;
}

NormStats NormStats::Fit(const std::vector<MotionClip>& clips, double min_std) {
  NormStats s;
  const int d = clips.empty() ? 0 : static_cast<int>(clips[0].frames.rows());
  Eigen::VectorXd sum = Eigen::VectorXd::Zero(d), sq = Eigen::VectorXd::Zero(d);
  double n = 0;
  for (const MotionClip& c : clips) {
    Eigen::MatrixXd f = c.frames.cast<double>();
    sum += f.rowwise().sum();
    n += static_cast<double>(f.cols());
  }
  Eigen::VectorXd mean = sum / std::max(1.0, n);
  for (const MotionClip& c : clips) {
    Eigen::MatrixXd f = c.frames.cast<double>().colwise() - mean;
    sq += f.array().square().matrix().rowwise().sum();
  }
  s.mean = mean.cast<float>();
  s.std.resize(d);
  s.constant.assign(d, false);
  for (int i = 0; i < d; ++i) {
    double sd = std::sqrt(sq[i] / std::max(1.0, n));
    if (sd < kMinStd) {
      s.std[i] = 1.0f;
      s.constant[i] = true;
    } else {
      s.std[i] = static_cast<float>(std::max(sd, min_std));
    }
  }
  return s;
}

void NormStats::Normalize(Eigen::MatrixXf* frames) const {
  frames->colwise() -= mean;
  frames->array().colwise() /= std.array();
}

void NormStats::Denormalize(Eigen::MatrixXf* frames) const {
  frames->array().colwise() *= std.array();
  frames->colwise() += mean;
}

namespace {

// The takes of `clips` (TakeOfSource), ordered by name and shuffled with
// `seed`, each with the indices of its clips in their order in `clips`.
std::vector<std::vector<int>> ShuffledTakes(const std::vector<MotionClip>& clips, uint64_t seed) {
  std::map<std::string_view, std::vector<int>> by_take;
  for (size_t i = 0; i < clips.size(); ++i)
    by_take[TakeOfSource(clips[i].source)].push_back(static_cast<int>(i));
  std::vector<std::vector<int>> takes;
  takes.reserve(by_take.size());
  for (auto& [name, members] : by_take) takes.push_back(std::move(members));
  Rng rng(seed);
  for (size_t i = takes.size(); i > 1; --i) std::swap(takes[i - 1], takes[rng.Below(i)]);
  return takes;
}

}  // namespace

std::string_view TakeOfSource(std::string_view source) {
  source = source.substr(0, source.find(kPairedTakeSeparator));
  return source.substr(0, source.find(kMirroredMarker));
}

Split SplitByFold(const std::vector<MotionClip>& clips, int folds, int fold, uint64_t seed) {
  const std::vector<std::vector<int>> takes = ShuffledTakes(clips, seed);
  Split split;
  for (size_t i = 0; i < takes.size(); ++i) {
    for (int c : takes[i])
      (static_cast<int>(i % folds) == fold ? split.test : split.train).push_back(clips[c]);
  }
  return split;
}

Split SplitByFile(const std::vector<MotionClip>& clips, double test_fraction, uint64_t seed) {
  const std::vector<std::vector<int>> takes = ShuffledTakes(clips, seed);
  const int n = static_cast<int>(takes.size());
  int n_test = static_cast<int>(std::ceil(test_fraction * n));
  if (n >= 2) n_test = std::min(std::max(n_test, 1), n - 1);
  Split split;
  for (int i = 0; i < n; ++i) {
    for (int c : takes[i]) (i < n_test ? split.test : split.train).push_back(clips[c]);
  }
  return split;
}

WindowSampler::WindowSampler(const std::vector<MotionClip>* clips, int length)
    : clips_(clips), length_(length) {
  for (size_t c = 0; c < clips->size(); ++c) {
    const int n = (*clips)[c].num_frames();
    for (int s = 0; s + length <= n; ++s) starts_.emplace_back(static_cast<int>(c), s);
  }
}

std::pair<int, int> WindowSampler::Sample(Rng* rng) const {
  if (cumulative_.empty()) return starts_[rng->Below(starts_.size())];
  size_t c = DrawByWeight(cumulative_, rng);
  // Only a draw rounded up to the total lands on a clip of no weight (the
  // last): step back to the last clip that has some.
  while (c > 0 && cumulative_[c] == cumulative_[c - 1]) --c;
  return starts_[clip_first_[c] + static_cast<int64_t>(rng->Below(clip_windows_[c]))];
}

void WindowSampler::SetClipWeights(const std::vector<double>& weight) {
  cumulative_.clear();
  clip_first_.clear();
  clip_windows_.clear();
  if (weight.empty()) return;
  double total = 0;
  int64_t first = 0;
  for (size_t c = 0; c < clips_->size(); ++c) {
    const int64_t w = std::max(0, (*clips_)[c].num_frames() - length_ + 1);
    clip_first_.push_back(first);
    clip_windows_.push_back(w);
    first += w;
    total += std::max(0.0, c < weight.size() ? weight[c] : 0.0) * static_cast<double>(w);
    cumulative_.push_back(total);
  }
  if (!(total > 0)) cumulative_.clear();  // nothing weighted: every window alike
}

std::vector<double> ActionBalanceWeights(const std::vector<MotionClip>& clips, double power) {
  std::map<std::string, double> frames;
  double total = 0;
  for (const MotionClip& c : clips) {
    frames[c.action] += c.num_frames();
    total += c.num_frames();
  }
  std::vector<double> w;
  w.reserve(clips.size());
  for (const MotionClip& c : clips) {
    const double share = frames[c.action] / std::max(1.0, total);
    w.push_back(power == 0 || share <= 0 ? 1.0 : std::pow(share, -power));
  }
  return w;
}

void WindowSampler::Copy(std::pair<int, int> w, Eigen::Ref<Eigen::MatrixXf> out) const {
  out = (*clips_)[w.first].frames.middleCols(w.second, length_);
}

Eigen::MatrixXf ConcatFrames(const std::vector<MotionClip>& clips) {
  int64_t n = 0;
  for (const MotionClip& c : clips) n += c.num_frames();
  const int d = clips.empty() ? 0 : static_cast<int>(clips[0].frames.rows());
  Eigen::MatrixXf out(d, n);
  int64_t k = 0;
  for (const MotionClip& c : clips) {
    out.middleCols(k, c.num_frames()) = c.frames;
    k += c.num_frames();
  }
  return out;
}

}  // namespace undriven
