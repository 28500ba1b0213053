#include "engine/tokens/label_library.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <set>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"

namespace undriven {
namespace {

constexpr char kActions[] = "labels.actions";
constexpr char kStyles[] = "labels.styles";
constexpr char kActionShares[] = "labels.action_shares";
constexpr char kStyleShares[] = "labels.style_shares";
constexpr char kSequences[] = "labels.sequences";  // 3 x N: action, style, segments
constexpr char kSegments[] = "labels.segments";    // 2 x M: token, frames

std::vector<std::string> SplitNames(const std::string& s) {
  if (s.empty()) return {};
  return absl::StrSplit(s, ',');
}

absl::StatusOr<std::vector<double>> SplitShares(const std::string& s, size_t n, const char* key) {
  std::vector<double> out;
  if (!s.empty()) {
    for (absl::string_view part : absl::StrSplit(s, ',')) {
      double v = 0;
      if (!absl::SimpleAtod(part, &v) || !std::isfinite(v) || v < 0 || v > 1) {
        return absl::InvalidArgumentError(absl::StrCat(key, ": a share is not in [0, 1]"));
      }
      out.push_back(v);
    }
  }
  if (out.size() != n) {
    return absl::InvalidArgumentError(
        absl::StrCat(key, " has ", out.size(), " shares for ", n, " labels"));
  }
  return out;
}

int Find(const std::vector<std::string>& names, absl::string_view name) {
  auto it = std::lower_bound(names.begin(), names.end(), name);
  return it != names.end() && *it == name ? static_cast<int>(it - names.begin()) : -1;
}

}  // namespace

bool CheckpointHasLabels(const Checkpoint& ckpt) { return ckpt.tensors.count(kSequences) > 0; }

absl::StatusOr<LabelLibrary> LabelLibrary::Build(const std::vector<MotionClip>& clips,
                                                 const std::vector<std::vector<int>>& tokens,
                                                 int codebook_size, int min_duration) {
  if (clips.size() != tokens.size()) {
    return absl::InvalidArgumentError(
        absl::StrCat(clips.size(), " clips but ", tokens.size(), " token sequences"));
  }
  LabelLibrary lib;
  lib.k_ = codebook_size;
  std::map<std::string, double> action_frames, style_frames;
  double total = 0;
  for (size_t i = 0; i < clips.size(); ++i) {
    if (static_cast<int>(tokens[i].size()) != clips[i].num_frames()) {
      return absl::InvalidArgumentError(absl::StrCat("clip ", clips[i].source, " has ",
                                                     clips[i].num_frames(), " frames but ",
                                                     tokens[i].size(), " tokens"));
    }
    total += clips[i].num_frames();
    if (!clips[i].action.empty()) action_frames[clips[i].action] += clips[i].num_frames();
    if (!clips[i].style.empty()) style_frames[clips[i].style] += clips[i].num_frames();
  }
  for (const auto& [name, f] : action_frames) {
    lib.actions_.push_back(name);
    lib.action_shares_.push_back(f / std::max(1.0, total));
  }
  for (const auto& [name, f] : style_frames) {
    lib.styles_.push_back(name);
    lib.style_shares_.push_back(f / std::max(1.0, total));
  }
  for (size_t i = 0; i < clips.size(); ++i) {
    if (tokens[i].empty()) continue;
    Sequence s;
    s.action = clips[i].action.empty() ? -1 : Find(lib.actions_, clips[i].action);
    s.style = clips[i].style.empty() ? -1 : Find(lib.styles_, clips[i].style);
    for (int t : tokens[i]) {
      if (t < 0 || t >= codebook_size) {
        return absl::InvalidArgumentError(absl::StrCat("clip ", clips[i].source, ": token ", t,
                                                       " is outside [0, ", codebook_size, ")"));
      }
    }
    s.segments = SegmentsWithoutFlicker(tokens[i], min_duration);
    s.frames = static_cast<int>(tokens[i].size());
    lib.sequences_.push_back(std::move(s));
  }
  lib.Index();
  return lib;
}

void LabelLibrary::Index() {
  occurrences_.assign(k_, {});
  for (size_t i = 0; i < sequences_.size(); ++i) {
    const auto& segs = sequences_[i].segments;
    for (size_t j = 0; j < segs.size(); ++j)
      occurrences_[segs[j].first].emplace_back(static_cast<int>(i), static_cast<int>(j));
  }
}

void LabelLibrary::SaveTo(Checkpoint* ckpt) const {
  auto join = [](const std::vector<double>& v) {
    return absl::StrJoin(v, ",",
                         [](std::string* out, double d) { absl::StrAppendFormat(out, "%.6g", d); });
  };
  ckpt->config[kActions] = absl::StrJoin(actions_, ",");
  ckpt->config[kStyles] = absl::StrJoin(styles_, ",");
  ckpt->config[kActionShares] = join(action_shares_);
  ckpt->config[kStyleShares] = join(style_shares_);
  size_t m = 0;
  for (const Sequence& s : sequences_) m += s.segments.size();
  Eigen::MatrixXf seq(3, sequences_.size()), seg(2, m);
  size_t at = 0;
  for (size_t i = 0; i < sequences_.size(); ++i) {
    const Sequence& s = sequences_[i];
    seq(0, i) = static_cast<float>(s.action);
    seq(1, i) = static_cast<float>(s.style);
    seq(2, i) = static_cast<float>(s.segments.size());
    for (const auto& [token, frames] : s.segments) {
      seg(0, at) = static_cast<float>(token);
      seg(1, at) = static_cast<float>(frames);
      ++at;
    }
  }
  ckpt->tensors[kSequences] = std::move(seq);
  ckpt->tensors[kSegments] = std::move(seg);
}

absl::StatusOr<std::shared_ptr<const LabelLibrary>> LabelLibrary::FromCheckpoint(
    const Checkpoint& ckpt, int codebook_size) {
  if (!CheckpointHasLabels(ckpt)) return std::shared_ptr<const LabelLibrary>();
  auto lib = std::make_shared<LabelLibrary>();
  lib->k_ = codebook_size;
  auto get = [&](const char* key) {
    auto it = ckpt.config.find(key);
    return it == ckpt.config.end() ? std::string() : it->second;
  };
  lib->actions_ = SplitNames(get(kActions));
  lib->styles_ = SplitNames(get(kStyles));
  for (const auto* names : {&lib->actions_, &lib->styles_}) {
    if (!std::is_sorted(names->begin(), names->end()) ||
        std::adjacent_find(names->begin(), names->end()) != names->end()) {
      return absl::InvalidArgumentError("labels.actions / labels.styles are not sorted and unique");
    }
  }
  absl::StatusOr<std::vector<double>> as =
      SplitShares(get(kActionShares), lib->actions_.size(), kActionShares);
  if (!as.ok()) return as.status();
  absl::StatusOr<std::vector<double>> ss =
      SplitShares(get(kStyleShares), lib->styles_.size(), kStyleShares);
  if (!ss.ok()) return ss.status();
  lib->action_shares_ = *std::move(as);
  lib->style_shares_ = *std::move(ss);
  absl::StatusOr<const Eigen::MatrixXf*> seq = ckpt.GetTensor(kSequences);
  absl::StatusOr<const Eigen::MatrixXf*> seg = ckpt.GetTensor(kSegments);
  if (!seq.ok()) return seq.status();
  if (!seg.ok()) return seg.status();
  if ((*seq)->rows() != 3 || (*seg)->rows() != 2) {
    return absl::InvalidArgumentError("labels.sequences must be 3 x N and labels.segments 2 x M");
  }
  const int A = static_cast<int>(lib->actions_.size()), S = static_cast<int>(lib->styles_.size());
  Eigen::Index at = 0;
  auto whole = [](float v, float lo, float hi) {
    return std::isfinite(v) && v >= lo && v <= hi && v == std::floor(v);
  };
  for (Eigen::Index i = 0; i < (*seq)->cols(); ++i) {
    Sequence s;
    const float a = (**seq)(0, i), st = (**seq)(1, i), n = (**seq)(2, i);
    if (!whole(a, -1, A - 1) || !whole(st, -1, S - 1) || !whole(n, 1, 1e7f) ||
        at + static_cast<Eigen::Index>(n) > (*seg)->cols()) {
      return absl::InvalidArgumentError(
          absl::StrCat("labels.sequences: sequence ", i, " has a label or length out of range"));
    }
    s.action = static_cast<int>(a);
    s.style = static_cast<int>(st);
    for (int j = 0; j < static_cast<int>(n); ++j, ++at) {
      const float t = (**seg)(0, at), f = (**seg)(1, at);
      if (!whole(t, 0, static_cast<float>(codebook_size - 1)) || !whole(f, 1, 1e7f)) {
        return absl::InvalidArgumentError(absl::StrCat("labels.segments: segment ", at,
                                                       " has a token outside [0, ", codebook_size,
                                                       ") or a length < 1"));
      }
      s.segments.emplace_back(static_cast<int>(t), static_cast<int>(f));
      s.frames += static_cast<int>(f);
    }
    lib->sequences_.push_back(std::move(s));
  }
  if (at != (*seg)->cols()) {
    return absl::InvalidArgumentError("labels.segments has segments no sequence uses");
  }
  if (lib->sequences_.empty()) return absl::InvalidArgumentError("labels.sequences is empty");
  lib->Index();
  return std::shared_ptr<const LabelLibrary>(std::move(lib));
}

int LabelLibrary::FindAction(absl::string_view name) const { return Find(actions_, name); }
int LabelLibrary::FindStyle(absl::string_view name) const { return Find(styles_, name); }

std::string LabelLibrary::Describe(const std::vector<std::string>& names,
                                   const std::vector<double>& shares) {
  std::string out;
  for (size_t i = 0; i < names.size(); ++i) {
    absl::StrAppendFormat(&out, "%s%s (%.1f %%)", i ? ", " : "", names[i],
                          i < shares.size() ? 100 * shares[i] : 0.0);
  }
  return out.empty() ? "none" : out;
}

absl::StatusOr<std::vector<int>> LabelLibrary::Select(absl::string_view action,
                                                      absl::string_view style) const {
  const int a = action.empty() ? -1 : FindAction(action);
  const int s = style.empty() ? -1 : FindStyle(style);
  if (!action.empty() && a < 0) {
    return absl::InvalidArgumentError(absl::StrCat(
        "unknown action '", action.substr(0, 64), "'; this model's actions: ",
        actions_.empty() ? "none (its data has no action labels)" : absl::StrJoin(actions_, ", ")));
  }
  if (!style.empty() && s < 0) {
    return absl::InvalidArgumentError(absl::StrCat(
        "unknown style '", style.substr(0, 64), "'; this model's styles: ",
        styles_.empty() ? "none (its data has no style labels)" : absl::StrJoin(styles_, ", ")));
  }
  std::vector<int> pool;
  for (size_t i = 0; i < sequences_.size(); ++i) {
    const Sequence& q = sequences_[i];
    if ((a < 0 || q.action == a) && (s < 0 || q.style == s)) pool.push_back(static_cast<int>(i));
  }
  if (!pool.empty()) return pool;
  // Both names are known but no take has the pair: say which styles it has.
  std::set<std::string> styles_of_action;
  for (const Sequence& q : sequences_) {
    if (q.action == a && q.style >= 0) styles_of_action.insert(styles_[q.style]);
  }
  return absl::InvalidArgumentError(
      absl::StrCat("no take shows ", action, " in style ", style, "; ", action, " comes in: ",
                   styles_of_action.empty() ? "no style" : absl::StrJoin(styles_of_action, ", ")));
}

ClipTokens::ClipTokens(std::shared_ptr<const LabelLibrary> library, std::vector<int> pool,
                       const ClipTokenOptions& options)
    : lib_(std::move(library)), pool_(std::move(pool)), options_(options), rng_(options.seed) {
  in_pool_.assign(lib_->sequences().size(), false);
  double acc = 0;
  for (int i : pool_) {
    in_pool_[i] = true;
    cumulative_.push_back(acc += lib_->sequences()[i].frames);
  }
  if (options_.stay > 0) {
    action_pool_.assign(lib_->actions().size(), {});
    action_cumulative_.assign(lib_->actions().size(), {});
    int actions = 0;
    for (int i : pool_) {
      const int a = lib_->sequences()[i].action;
      if (a < 0) continue;
      actions += action_pool_[a].empty();
      action_pool_[a].push_back(i);
      const double before = action_cumulative_[a].empty() ? 0 : action_cumulative_[a].back();
      action_cumulative_[a].push_back(before + lib_->sequences()[i].frames);
    }
    if (actions < 2) action_pool_.clear();
  }
  StartClip(options_.start_anywhere);
}

void ClipTokens::StartClip(bool anywhere) {
  ++clips_started_;
  const int action = seq_ >= 0 ? lib_->sequences()[seq_].action : -1;
  if (!action_pool_.empty() && action >= 0 && rng_.Uniform() < options_.stay) {
    seq_ = action_pool_[action][DrawByWeight(action_cumulative_[action], &rng_)];
  } else {
    seq_ = pool_[DrawByWeight(cumulative_, &rng_)];
  }
  const auto& segs = lib_->sequences()[seq_].segments;
  seg_ = anywhere ? static_cast<int>(rng_.Below(segs.size())) : 0;
  const double spread = std::clamp(options_.speed_spread, 0.0, 0.9);
  speed_ = 1 + spread * (2 * rng_.Uniform() - 1);
  carry_ = 0;
  StartSegment();
}

void ClipTokens::StartSegment() {
  const auto& [token, frames] = lib_->sequences()[seq_].segments[seg_];
  // Played at speed_: a segment lasts frames / speed, the fractions carried
  // so that the clip as a whole keeps its length.
  const double want = frames / speed_ + carry_;
  left_ = std::max(1, static_cast<int>(std::lround(want)));
  carry_ = want - left_;
  token_ = token;
}

void ClipTokens::EnterNear(int token, double fraction,
                           const std::function<double(int, int)>& distance) {
  const auto& segs = lib_->sequences()[seq_].segments;
  const int n = std::max(
      1, std::min(static_cast<int>(segs.size()),
                  static_cast<int>(std::ceil(fraction * static_cast<double>(segs.size())))));
  int best = 0;
  double best_d = distance(token, segs[0].first);
  for (int i = 1; i < n; ++i) {
    const double d = distance(token, segs[i].first);
    if (d < best_d) {
      best_d = d;
      best = i;
    }
  }
  seg_ = best;
  carry_ = 0;
  StartSegment();
}

int ClipTokens::Next() {
  if (finished_) return -1;
  if (left_ == 0) {
    if (options_.jump > 0 && rng_.Uniform() < options_.jump) {
      // Continue after another occurrence of this token in a matching clip.
      const auto& occ = lib_->Occurrences(token_);
      for (int tries = 0; tries < 8 && !occ.empty(); ++tries) {
        const auto& [s, g] = occ[rng_.Below(occ.size())];
        if (!in_pool_[s] || g + 1 >= static_cast<int>(lib_->sequences()[s].segments.size()))
          continue;
        seq_ = s;
        seg_ = g;
        break;
      }
    }
    if (seg_ + 1 < static_cast<int>(lib_->sequences()[seq_].segments.size())) {
      ++seg_;
      StartSegment();
    } else if (options_.once) {
      finished_ = true;
      return -1;
    } else {
      StartClip(false);
    }
  }
  --left_;
  return token_;
}

}  // namespace undriven
