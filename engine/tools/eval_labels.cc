#include "engine/tools/eval_labels.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "engine/baselines/clip_baselines.h"
#include "engine/metrics/foot_contact.h"
#include "engine/metrics/quality.h"
#include "engine/metrics/recogniser.h"
#include "engine/model/motion_stream.h"
#include "engine/policy/generate.h"

namespace undriven {
namespace {

// Plays `first` for `at` frames, then `second` (which may end: then `first`
// again), entering it through MotionModel::TokenBridge as a session does
// with `bridge` steps (0: straight in).
class SwitchAt : public TokenSource {
 public:
  SwitchAt(const MotionModel& m, std::unique_ptr<TokenSource> first,
           std::unique_ptr<ClipTokens> second, int at, int bridge, int bridge_frames, double entry)
      : m_(m),
        entry_(entry),
        first_(std::move(first)),
        second_(std::move(second)),
        at_(at),
        bridge_(bridge),
        bridge_frames_(bridge_frames) {}
  int Next() override {
    if (t_ < at_ || done_) {
      ++t_;
      return last_ = first_->Next();
    }
    if (t_ == at_ && entry_ > 0) {
      second_->EnterNear(last_, entry_, [&](int a, int b) { return m_.TokenDistance(a, b); });
    }
    if (t_++ == at_ && bridge_ > 0) {
      for (const auto& [token, frames] :
           m_.TokenBridge(last_, second_->current_token(), bridge_, bridge_frames_))
        for (int f = 0; f < frames; ++f) way_in_.push_back(token);
    }
    if (way_in_pos_ < way_in_.size()) return way_in_[way_in_pos_++];
    const int token = second_->Next();
    if (token >= 0) return token;
    done_ = true;
    return first_->Next();
  }
  bool AtBoundary() const override { return t_ == at_ || first_->AtBoundary(); }

 private:
  const MotionModel& m_;
  double entry_;
  std::unique_ptr<TokenSource> first_;
  std::unique_ptr<ClipTokens> second_;
  int at_, bridge_, bridge_frames_, t_ = 0, last_ = 0;
  std::vector<int> way_in_;
  size_t way_in_pos_ = 0;
  bool done_ = false;
};

using Factory = std::function<std::unique_ptr<TokenSource>(int i)>;

// Streamed frames (raw units), as the server sends them.
std::vector<Eigen::MatrixXd> Generate(const MotionModel& m, const std::vector<MotionClip>& starts,
                                      int n, int len, const Factory& f, uint64_t seed,
                                      RootMotion root) {
  StreamRolloutOptions so;
  so.seqs = n;
  so.length = len;
  so.seed = seed;
  so.root_motion = root;
  std::vector<Eigen::MatrixXd> out;
  for (const Eigen::MatrixXf& x : MakeStreamRollouts(m, starts, so, f).frames)
    out.push_back(x.cast<double>());
  return out;
}

// The labels (action or style) of clips, as indices into `names`; -1 none.
std::vector<int> LabelsOf(const std::vector<MotionClip>& clips, bool action,
                          const std::vector<std::string>& names) {
  std::vector<int> out;
  for (const MotionClip& c : clips) {
    const std::string& l = action ? c.action : c.style;
    auto it = std::find(names.begin(), names.end(), l);
    out.push_back(l.empty() || it == names.end() ? -1 : static_cast<int>(it - names.begin()));
  }
  return out;
}

struct Task {
  bool action;
  std::vector<std::string> names;  // labels the held-out takes show
  std::vector<int> clip_label;     // per held-out clip
  Recogniser all;                  // trained on every held-out window
  double real_accuracy = 0;        // cross-validated by take
  double real_consistency = 0;     // consecutive windows recognised alike
  std::vector<double> real_per_label;
  // Per label: real held-out windows recognised as it (cross-validated by
  // take) and its windows.
  std::vector<double> real_hits, real_windows;
};

// Windows of labelled clips: stats rows, their labels and clips.
void LabelledWindows(const std::vector<Eigen::MatrixXd>& seqs, const std::vector<int>& label,
                     int window, Eigen::MatrixXd* x, std::vector<int>* y, std::vector<int>* clip) {
  std::vector<int> owner;
  const Eigen::MatrixXd all = SlidingWindowStats(seqs, window, window / 2, &owner);
  std::vector<int> keep;
  for (size_t r = 0; r < owner.size(); ++r)
    if (label[owner[r]] >= 0) keep.push_back(static_cast<int>(r));
  x->resize(keep.size(), all.cols());
  y->clear();
  clip->clear();
  for (size_t i = 0; i < keep.size(); ++i) {
    x->row(i) = all.row(keep[i]);
    y->push_back(label[owner[keep[i]]]);
    clip->push_back(owner[keep[i]]);
  }
}

// The share of consecutive windows (hop window / 2) of the same sequence
// recognised as the same label.
double SameAsNext(const std::vector<int>& p, const std::vector<int>& owner) {
  double same = 0, pairs = 0;
  for (size_t i = 1; i < p.size(); ++i) {
    if (owner[i] != owner[i - 1]) continue;
    same += p[i] == p[i - 1];
    pairs += 1;
  }
  return pairs > 0 ? same / pairs : -1;
}

double Consistency(const Recogniser& r, const std::vector<Eigen::MatrixXd>& seqs, int window) {
  std::vector<int> owner;
  const Eigen::MatrixXd x = SlidingWindowStats(seqs, window, window / 2, &owner);
  if (x.rows() == 0) return -1;
  const std::vector<int> p = r.Predict(x);
  return SameAsNext(p, owner);
}

Task MakeTask(bool action, const std::vector<MotionClip>& test,
              const std::vector<Eigen::MatrixXd>& test_raw, int window, uint64_t seed) {
  Task t;
  t.action = action;
  std::set<std::string> names;
  for (const MotionClip& c : test) {
    const std::string& l = action ? c.action : c.style;
    if (!l.empty()) names.insert(l);
  }
  t.names.assign(names.begin(), names.end());
  t.clip_label = LabelsOf(test, action, t.names);
  if (t.names.size() < 2) return t;
  Eigen::MatrixXd x;
  std::vector<int> y, clip;
  LabelledWindows(test_raw, t.clip_label, window, &x, &y, &clip);
  const int C = static_cast<int>(t.names.size());
  t.all = Recogniser::Train(x, y, C);
  // 5 folds by take (each held-out clip is one take; its mirror image is
  // not in the test side).
  const int folds = 5;
  std::vector<int> fold_of(test.size());
  Rng rng(seed + 77);
  for (size_t i = 0; i < test.size(); ++i) fold_of[i] = static_cast<int>(rng.Below(folds));
  double hit = 0;
  std::vector<double> per_hit(C, 0), per_n(C, 0);
  std::vector<int> cv(y.size(), -1);  // each window's prediction by the folds without its take
  for (int f = 0; f < folds; ++f) {
    std::vector<int> tr, te;
    for (size_t r = 0; r < y.size(); ++r) (fold_of[clip[r]] == f ? te : tr).push_back(r);
    if (tr.empty() || te.empty()) continue;
    Eigen::MatrixXd xtr(tr.size(), x.cols()), xte(te.size(), x.cols());
    std::vector<int> ytr;
    for (size_t i = 0; i < tr.size(); ++i) {
      xtr.row(i) = x.row(tr[i]);
      ytr.push_back(y[tr[i]]);
    }
    for (size_t i = 0; i < te.size(); ++i) xte.row(i) = x.row(te[i]);
    const std::vector<int> p = Recogniser::Train(xtr, ytr, C).Predict(xte);
    for (size_t i = 0; i < te.size(); ++i) {
      const int truth = y[te[i]];
      cv[te[i]] = p[i];
      hit += p[i] == truth;
      per_hit[truth] += p[i] == truth;
      per_n[truth] += 1;
    }
  }
  t.real_accuracy = hit / std::max<size_t>(1, y.size());
  for (int c = 0; c < C; ++c) t.real_per_label.push_back(per_n[c] > 0 ? per_hit[c] / per_n[c] : -1);
  t.real_hits = per_hit;
  t.real_windows = per_n;
  t.real_consistency = SameAsNext(cv, clip);
  return t;
}

std::vector<MotionClip> ClipsOf(const std::vector<MotionClip>& clips, bool action,
                                const std::string& name) {
  std::vector<MotionClip> out;
  for (const MotionClip& c : clips)
    if ((action ? c.action : c.style) == name) out.push_back(c);
  return out;
}

// The clips source playing a label (empty: any), as a session does.
std::unique_ptr<TokenSource> LabelClips(const MotionModel& m, const LabelReportOptions& o,
                                        const std::string& action, const std::string& style,
                                        bool once, uint64_t seed) {
  TokenSourceOptions t;
  t.kind = TokenSourceKind::kClips;
  t.action = action;
  t.style = style;
  t.seed = seed;
  t.clips.jump = o.jump;
  if (o.speed_spread) t.clips.speed_spread = *o.speed_spread;
  if (once) {
    t.clips.start_anywhere = false;
    t.clips.once = true;
  }
  return *m.MakeTokenSource(t);
}

// One label of a task measured on one split: how its generated clips, and
// its clips tokens decoded without the policy, are recognised, and the
// frames (raw units) its FD-5 and SRandom-5 are measured on.
struct LabelMeasure {
  std::string name;
  size_t held_out = 0;    // the label's held-out clips
  bool playable = false;  // the model knows it and the training takes have it
  double real_hits = 0, real_windows = 0;
  double gen_hits = 0, gen_windows = 0;
  double dec_hits = 0, dec_windows = 0;
  std::vector<Eigen::MatrixXd> gen, srand, ref;
  // The label's clips tokens decoded without the policy, and its training
  // takes played whole (real frames): the token space's and the takes' own
  // FD-5 beside the generated clips'.
  std::vector<Eigen::MatrixXd> decoded, takes;

  double real_rate() const { return real_windows > 0 ? real_hits / real_windows : 0; }
  double gen_rate() const { return gen_windows > 0 ? gen_hits / gen_windows : 0; }
  double decoded_rate() const { return dec_windows > 0 ? dec_hits / dec_windows : 0; }
};

// Every label of `task` on the split `data`, generated by `m` from the
// held-out clips' starts (normalised).
std::vector<LabelMeasure> MeasureLabels(const LabelReportOptions& o, const MotionModel& m,
                                        const LoadedSplit& data, const Task& task,
                                        const std::vector<MotionClip>& starts) {
  const bool action = task.action;
  std::vector<LabelMeasure> out;
  for (size_t c = 0; c < task.names.size(); ++c) {
    LabelMeasure l;
    l.name = task.names[c];
    const std::vector<MotionClip> ref = ClipsOf(data.split.test, action, l.name);
    const std::vector<MotionClip> train = ClipsOf(data.split.train, action, l.name);
    l.held_out = ref.size();
    l.real_hits = task.real_hits[c];
    l.real_windows = task.real_windows[c];
    l.playable = (action ? m.labels()->FindAction(l.name) : m.labels()->FindStyle(l.name)) >= 0 &&
                 !train.empty();
    if (!l.playable) {
      out.push_back(std::move(l));
      continue;
    }
    const std::string a = action ? l.name : "", s = action ? "" : l.name;
    auto source_seed = [&](int i) { return o.seed * 1000 + c * 37 + static_cast<uint64_t>(i); };
    l.gen = Generate(
        m, starts, o.seqs, o.length,
        [&](int i) { return LabelClips(m, o, a, s, false, source_seed(i)); }, o.seed + 5 + c,
        o.root_motion.value_or(DefaultRootMotion(true)));
    auto recognised = [&](const std::vector<Eigen::MatrixXd>& seqs, double* hits, double* n) {
      std::vector<int> owner;
      const std::vector<int> p =
          task.all.Predict(SlidingWindowStats(seqs, o.window, o.window / 2, &owner));
      for (int v : p) *hits += v == static_cast<int>(c);
      *n += static_cast<double>(p.size());
    };
    recognised(l.gen, &l.gen_hits, &l.gen_windows);
    l.ref = ToDouble(ref);
    Rng rng(o.seed + 3);
    for (int i = 0; i < o.seqs; ++i)
      l.srand.push_back(RandomClipSequence(train, 5, o.length, true, &rng));
    // The token space's ceiling: the label's clips tokens decoded by the
    // VQ-VAE (what a policy that hit every token would show), recognised.
    for (int i = 0; i < o.seqs; ++i) {
      std::unique_ptr<TokenSource> src = LabelClips(m, o, a, s, false, source_seed(i));
      std::vector<int> tokens(static_cast<size_t>(o.length));
      for (int& t : tokens) t = src->Next();
      Eigen::MatrixXf x = m.vqvae().DecodeTokens(tokens);
      m.norm().Denormalize(&x);
      l.decoded.push_back(x.cast<double>());
    }
    recognised(l.decoded, &l.dec_hits, &l.dec_windows);
    Rng take_rng(o.seed + 4);
    for (int i = 0; i < o.seqs; ++i)
      l.takes.push_back(WholeTakeSequence(train, o.length, &take_rng));
    out.push_back(std::move(l));
  }
  return out;
}

// Mean planar root speed (rig units / s) of body frames, from the frame
// `skip` on.
double MeanRootSpeed(const std::vector<Eigen::MatrixXd>& seqs, int skip) {
  double sum = 0;
  int64_t n = 0;
  for (const Eigen::MatrixXd& x : seqs) {
    for (Eigen::Index t = skip; t < x.cols(); ++t) {
      sum += std::hypot(x(1, t), x(2, t));
      ++n;
    }
  }
  return n > 0 ? sum / n : 0.0;
}

// Net planar root speed over windows of `window` frames (the distance from
// each window's start to its end over its duration, rig units / s): a root
// that shakes in place has a high mean speed and a low net one. Velocities
// are in the previous frame's heading frame, integrated with the yaw rate.
double NetRootSpeed(const std::vector<Eigen::MatrixXd>& seqs, int skip, int window, double fps) {
  double sum = 0;
  int64_t n = 0;
  for (const Eigen::MatrixXd& x : seqs) {
    for (Eigen::Index t0 = skip; t0 + window <= x.cols(); t0 += window) {
      double px = 0, pz = 0, yaw = 0;
      for (Eigen::Index t = t0; t < t0 + window; ++t) {
        const double c = std::cos(yaw), s = std::sin(yaw);
        px += (c * x(1, t) + s * x(2, t)) / fps;
        pz += (-s * x(1, t) + c * x(2, t)) / fps;
        yaw += x(3, t) / fps;
      }
      sum += std::hypot(px, pz) / (window / fps);
      ++n;
    }
  }
  return n > 0 ? sum / n : 0.0;
}

double PlantedSpeed(const MotionModel& m, const std::vector<Eigen::MatrixXd>& seqs, int skip) {
  std::vector<Eigen::MatrixXf> f;
  for (const Eigen::MatrixXd& x : seqs) {
    if (x.cols() > skip) f.push_back(x.rightCols(x.cols() - skip).cast<float>());
  }
  return MeasureFootContact(*m.kinematics(), f, m.spec().fps).planted_speed_mean;
}

// Per action: how fast the root goes in the label's training takes, in its
// clips tokens decoded without the policy, in the policy's own frames and
// in what is streamed (after the output stage), and how fast planted feet
// slide in each. A standing action whose root drifts is a defect FD and
// the recogniser hardly weigh.
void PrintRootSpeedReport(const LabelReportOptions& o, const MotionModel& m,
                          const LoadedSplit& data, const std::vector<MotionClip>& starts) {
  const int skip = 30;  // the start window's own motion fades out
  std::printf(
      "### Root speed per action (cm/s, planar, from frame %d on; %d x %d frames per action, clips "
      "tokens)\n\n"
      "Each speed: the mean of |velocity| (the net speed over 1-s windows).\n\n"
      "| action | training clips | takes | tokens decoded, no policy | policy | streamed, root "
      "from contacts | from tokens | from tokens when still | planted-foot speed: takes | "
      "contacts | tokens | when still |\n"
      "|---|---|---|---|---|---|---|---|---|---|---|---|\n",
      skip, o.seqs, o.length);
  const double fps = m.spec().fps;
  auto speeds = [&](const std::vector<Eigen::MatrixXd>& x, int from) {
    return absl::StrFormat("%.1f (%.1f)", MeanRootSpeed(x, from),
                           NetRootSpeed(x, from, static_cast<int>(fps), fps));
  };
  for (const std::string& name : m.labels()->actions()) {
    const std::vector<MotionClip> train = ClipsOf(data.split.train, true, name);
    if (train.empty()) continue;
    const std::vector<Eigen::MatrixXd> takes = ToDouble(train);
    auto source = [&](int i) {
      TokenSourceOptions t;
      t.kind = TokenSourceKind::kClips;
      t.action = name;
      t.seed = o.seed * 1000 + i;
      return *m.MakeTokenSource(t);
    };
    std::vector<Eigen::MatrixXd> decoded, policy;
    for (int i = 0; i < o.seqs; ++i) {
      std::unique_ptr<TokenSource> src = source(i);
      std::vector<int> tokens(o.length);
      for (int& t : tokens) t = src->Next();
      Eigen::MatrixXf x = m.vqvae().DecodeTokens(tokens);
      m.norm().Denormalize(&x);
      decoded.push_back(x.cast<double>());
    }
    Rollouts r = GeneratePolicyRollouts(*m.policy(), starts, o.seqs, o.length, source, o.seed + 9);
    for (Eigen::MatrixXf x : r.frames) {
      m.norm().Denormalize(&x);
      policy.push_back(x.cast<double>());
    }
    // The same streams made as the server makes them, under each root motion.
    const RootMotion modes[] = {RootMotion::kContacts, RootMotion::kTokens,
                                RootMotion::kTokensWhenStill};
    std::vector<Eigen::MatrixXd> streamed[3];
    for (int k = 0; k < 3; ++k) {
      streamed[k] = Generate(m, starts, o.seqs, o.length, source, o.seed + 9, modes[k]);
    }
    std::printf("| %s | %zu | %s | %s | %s | %s | %s | %s | %.1f | %.1f | %.1f | %.1f |\n",
                name.c_str(), train.size(), speeds(takes, 0).c_str(), speeds(decoded, skip).c_str(),
                speeds(policy, skip).c_str(), speeds(streamed[0], skip).c_str(),
                speeds(streamed[1], skip).c_str(), speeds(streamed[2], skip).c_str(),
                PlantedSpeed(m, takes, 0), PlantedSpeed(m, streamed[0], skip),
                PlantedSpeed(m, streamed[1], skip), PlantedSpeed(m, streamed[2], skip));
  }
  std::printf("\n");
}

}  // namespace

absl::Status PrintLabelReport(const LabelReportOptions& o, const MotionModel& m,
                              const LoadedSplit& data) {
  if (!m.has_policy()) return absl::FailedPreconditionError("the model has no low-level policy");
  if (!m.labels()) {
    return absl::FailedPreconditionError(
        "the model has no labels; add them with 'undriven-train labels'");
  }
  const bool body = m.spec().kind == MotionKind::kBody;
  const std::vector<MotionClip>& test = data.split.test;
  const std::vector<Eigen::MatrixXd> test_raw = ToDouble(test);
  std::vector<MotionClip> starts = test;
  for (MotionClip& c : starts) m.norm().Normalize(&c.frames);
  std::printf(
      "## Named control: %s model, %zu held-out clips (takes no training saw), %d x %d "
      "streamed frames per label, recogniser windows of %d frames, clips jump %.2f\n\n",
      body ? "body" : "face", test.size(), o.seqs, o.length, o.window, o.jump);

  // Per task (action, style): real accuracy, then each label generated.
  if (body && !o.jump_only && !o.default_only) PrintRootSpeedReport(o, m, data, starts);
  if (o.root_speed_only) return absl::OkStatus();
  for (bool action : {true, false}) {
    if (o.jump_only) break;
    // The default is recognised by action (faces: emotion).
    if (o.default_only && action != body) continue;
    Task task = MakeTask(action, test, test_raw, o.window, o.seed);
    const char* what = action ? "action" : (body ? "style" : "emotion");
    if (task.names.size() < 2) {
      std::printf("%s: fewer than two labels in the held-out takes, not measured\n\n", what);
      continue;
    }
    if (!o.default_only) {
      std::printf("### %s (%zu labels in the held-out takes)\n\n", what, task.names.size());
      std::printf(
          "| %s | held-out clips | recogniser on real held-out clips (by take) | on "
          "generated clips of the label | ratio | the same tokens decoded (no policy) | FD-5 "
          "generated | SRandom-5 (label's training clips) | Div |\n"
          "|---|---|---|---|---|---|---|---|---|\n",
          what);
      QualityEvaluator label_ev(test_raw, o.pca, o.clusters, o.max_clips, body, o.seed);
      double gen_sum = 0, real_sum = 0, fd_below = 0, n = 0, dec_sum = 0;
      for (const LabelMeasure& l : MeasureLabels(o, m, data, task, starts)) {
        if (!l.playable) {
          std::printf("| %s | %zu | %.2f | not in the training takes | | | | | |\n", l.name.c_str(),
                      l.held_out, l.real_rate());
          continue;
        }
        // In the space of all held-out takes (PCA and scales fitted on them),
        // against the label's: a label's own near-constant channels (a wave's
        // root speed) do not blow the distance up.
        const QualityRow g = label_ev.Score(l.name, l.gen, &l.ref);
        const QualityRow sr = label_ev.Score("SRandom-5", l.srand, &l.ref);
        std::printf("| %s | %zu | %.2f | %.2f | %.2f | %.2f | %.2f | %.2f | %.2f |\n",
                    l.name.c_str(), l.held_out, l.real_rate(), l.gen_rate(),
                    l.real_rate() > 0 ? l.gen_rate() / l.real_rate() : 0.0, l.decoded_rate(), g.fd5,
                    sr.fd5, g.div);
        dec_sum += l.decoded_rate();
        gen_sum += l.gen_rate();
        real_sum += l.real_rate();
        fd_below += g.fd5 < sr.fd5;
        n += 1;
      }
      std::printf(
          "\n%s: recognised %.3f on generated clips (mean over %.0f labels) vs %.3f on real "
          "held-out clips of the same labels (%.3f of all real windows) = %.2fx; their tokens "
          "decoded without the policy %.3f; FD-5 below the "
          "label's SRandom-5 for %.0f of %.0f labels; real held-out consecutive windows "
          "recognised alike %.2f\n\n",
          what, gen_sum / std::max(1.0, n), n, real_sum / std::max(1.0, n), task.real_accuracy,
          real_sum > 0 ? gen_sum / real_sum : 0.0, dec_sum / std::max(1.0, n), fd_below, n,
          task.real_consistency);
    }
    if (action != body) continue;  // the default, recognised by action (faces: emotion)
    // The default: what each unlabelled source makes, recognised.
    QualityEvaluator ev(test_raw, o.pca, o.clusters, o.max_clips, body, o.seed);
    std::vector<std::vector<double>> spreads;
    const std::vector<double> train_spread =
        body ? JointSpread(m.spec(), ToDouble(data.split.train), o.spread_window)
             : std::vector<double>();
    const std::vector<double> test_spread =
        body ? JointSpread(m.spec(), test_raw, o.spread_window) : std::vector<double>();
    if (body) {
      std::printf(
          "joint spread (RMS angle from the %d-frame window's mean, degrees): training "
          "clips %.2f / %.2f / %.2f, held-out %.2f / %.2f / %.2f (%s / %s / %s)\n\n",
          o.spread_window, train_spread[0] * 57.2958, train_spread[1] * 57.2958,
          train_spread[2] * 57.2958, test_spread[0] * 57.2958, test_spread[1] * 57.2958,
          test_spread[2] * 57.2958, JointGroupName(0), JointGroupName(1), JointGroupName(2));
    }
    std::printf(
        "| default source (no label) | FD-5 vs held-out | consecutive windows alike | "
        "top recognised actions |%s\n|---|---|---|---|%s\n",
        body ? " spread / training: upper body | arms | legs |" : "", body ? "---|---|---|" : "");
    // One row: FD-5, consecutive windows alike, the top actions, the spread.
    auto print_row = [&](const std::string& name, const std::vector<Eigen::MatrixXd>& gen) {
      const QualityRow row = ev.Score(name, gen);
      std::vector<int> owner;
      const std::vector<int> p =
          task.all.Predict(SlidingWindowStats(gen, o.window, o.window / 2, &owner));
      std::map<int, double> counts;
      for (int v : p) counts[v] += 1;
      std::vector<std::pair<double, int>> top;
      for (auto [c, k] : counts) top.emplace_back(-k, c);
      std::sort(top.begin(), top.end());
      std::string tops;
      for (size_t i = 0; i < std::min<size_t>(3, top.size()); ++i)
        absl::StrAppendFormat(&tops, "%s%s %.0f %%", i ? ", " : "", task.names[top[i].second],
                              -100 * top[i].first / p.size());
      std::string sp;
      if (body) {
        const std::vector<double> s = JointSpread(m.spec(), gen, o.spread_window);
        for (int g = 0; g < kJointGroups; ++g)
          absl::StrAppendFormat(&sp, " %.2f |", s[g] / train_spread[g]);
      }
      std::printf("| %s | %.2f | %.2f | %s |%s\n", name.c_str(), row.fd5,
                  Consistency(task.all, gen, o.window), tops.c_str(), sp.c_str());
    };
    const int default_length = std::max(o.length, 900);
    auto clips_options = [&](int i) {
      TokenSourceOptions t;
      t.kind = TokenSourceKind::kClips;
      t.seed = o.seed * 51 + i;
      t.clips.jump = o.jump;
      if (o.stay) t.clips.stay = *o.stay;
      if (o.speed_spread) t.clips.speed_spread = *o.speed_spread;
      return t;
    };
    std::vector<Eigen::MatrixXd> clips_gen;  // the clips source's streams
    for (TokenSourceKind kind : m.SupportedTokenSources()) {
      if (kind == TokenSourceKind::kDataFrequency) continue;
      std::vector<Eigen::MatrixXd> gen = Generate(
          m, starts, o.seqs, default_length,
          [&](int i) {
            TokenSourceOptions t = clips_options(i);
            t.kind = kind;
            t.top_k = m.default_top_k();
            t.temperature = m.default_temperature();
            t.first_token = i % m.codebook_size();
            return *m.MakeTokenSource(t);
          },
          o.seed + 99, o.root_motion.value_or(DefaultRootMotion(kind == TokenSourceKind::kClips)));
      print_row(absl::StrCat(TokenSourceKindName(kind),
                             kind == m.default_source() ? " (the model's default)" : ""),
                gen);
      if (kind == TokenSourceKind::kClips) clips_gen = std::move(gen);
    }
    if (m.labels() != nullptr) {
      // Where the clips source's numbers come from: its tokens decoded
      // without the policy, and the training takes it draws, in real frames.
      std::vector<Eigen::MatrixXd> decoded, takes;
      // Per stream, the frames where a new take starts (the same tokens as
      // the clips streams above: the same seeds).
      std::vector<std::vector<int>> seams(static_cast<size_t>(o.seqs));
      Rng rng(o.seed + 98);
      for (int i = 0; i < o.seqs; ++i) {
        std::unique_ptr<TokenSource> src = *m.MakeTokenSource(clips_options(i));
        const auto* clips = dynamic_cast<const ClipTokens*>(src.get());
        std::vector<int> tokens(default_length);
        int64_t started = clips ? clips->clips_started() : 0;
        for (int f = 0; f < default_length; ++f) {
          tokens[static_cast<size_t>(f)] = src->Next();
          if (clips && clips->clips_started() != started) {
            started = clips->clips_started();
            seams[static_cast<size_t>(i)].push_back(f);
          }
        }
        Eigen::MatrixXf x = m.vqvae().DecodeTokens(tokens);
        m.norm().Denormalize(&x);
        decoded.push_back(x.cast<double>());
        takes.push_back(WholeTakeSequence(data.split.train, default_length, &rng,
                                          o.stay.value_or(IdleClipOptions().stay)));
      }
      print_row("clips tokens decoded (no policy)", decoded);
      print_row("training takes played whole (real frames)", takes);
      if (body) {
        // The spread as the training clips' is measured: over windows that
        // lie within one take (a window across a seam spans two actions).
        auto within_takes = [&](const std::vector<Eigen::MatrixXd>& seqs) {
          std::vector<Eigen::MatrixXd> pieces;
          for (size_t i = 0; i < seqs.size() && i < seams.size(); ++i) {
            int from = 0;
            std::vector<int> cuts = seams[i];
            cuts.push_back(static_cast<int>(seqs[i].cols()));
            for (int cut : cuts) {
              if (cut > from) pieces.push_back(seqs[i].middleCols(from, cut - from));
              from = cut;
            }
          }
          const std::vector<double> sp = JointSpread(m.spec(), pieces, o.spread_window);
          std::string out;
          for (int g = 0; g < kJointGroups; ++g)
            absl::StrAppendFormat(&out, " %.2f |", sp[g] / train_spread[g]);
          return out;
        };
        if (!clips_gen.empty()) {
          std::printf("| clips, windows within one take | | | |%s\n",
                      within_takes(clips_gen).c_str());
        }
        std::printf("| clips tokens decoded, windows within one take | | | |%s\n",
                    within_takes(decoded).c_str());
      }
    }
    std::printf("\n");
  }
  if (o.default_only) return absl::OkStatus();

  // The jump at a pushed action: idle clips tokens, then an action played
  // once from its start, at frame 90.
  const std::vector<std::string>& pushable =
      m.labels()->actions().empty() ? m.labels()->styles() : m.labels()->actions();
  const bool by_action = !m.labels()->actions().empty();
  std::vector<float> stds(m.norm().std.data(), m.norm().std.data() + m.norm().std.size());
  std::nth_element(stds.begin(), stds.begin() + stds.size() / 2, stds.end());
  const float std_floor = 0.1f * stds[stds.size() / 2];
  for (double entry : o.entries)
    for (int bridge : o.bridges) {
      if (pushable.empty()) break;
      const int at = 90, len = 200;
      std::vector<double> normal, jumps, first, idle_windows;
      for (size_t a = 0; a < pushable.size(); ++a) {
        std::vector<Eigen::MatrixXd> gen = Generate(
            m, starts, 2, len,
            [&](int i) {
              TokenSourceOptions idle;
              idle.kind = TokenSourceKind::kClips;
              idle.seed = o.seed * 7 + a * 3 + i;
              ClipTokenOptions once;
              once.once = true;
              once.seed = o.seed * 11 + a * 5 + i;
              absl::StatusOr<std::vector<int>> pool =
                  m.labels()->Select(by_action ? pushable[a] : "", by_action ? "" : pushable[a]);
              return std::unique_ptr<TokenSource>(
                  new SwitchAt(m, *m.MakeTokenSource(idle),
                               std::make_unique<ClipTokens>(m.labels(), *std::move(pool), once), at,
                               bridge, o.bridge_frames, entry));
            },
            o.seed + 300 + a, o.root_motion.value_or(DefaultRootMotion(true)));
        for (const Eigen::MatrixXd& g : gen) {
          Eigen::MatrixXd z = g;
          // In the model's normalised units, so that channels weigh alike;
          // a near-constant channel (a knee's twist) counts at a tenth of
          // the median channel's spread, so that its 0.003 does not read
          // as a jump of 100.
          for (Eigen::Index r = 0; r < z.rows(); ++r)
            z.row(r) = (z.row(r).array() - m.norm().mean[r]) / std::max(m.norm().std[r], std_floor);
          // The way in and the take's first 5 frames, and idle windows as
          // long before the push: a push is compared with the idle's own.
          const int span = bridge * o.bridge_frames + 5;
          for (int t = 1; t < z.cols(); ++t) {
            const double d = (z.col(t) - z.col(t - 1)).norm();
            if (t == at) first.push_back(d);
            if (t >= at && t < at + span) {
              if (t == at)
                jumps.push_back(d);
              else
                jumps.back() = std::max(jumps.back(), d);
            } else if (t < at) {
              normal.push_back(d);
              if ((t - 1) % span == 0 && t + span <= at)
                idle_windows.push_back(d);
              else if (t + span - 1 - ((t - 1) % span) < at && !idle_windows.empty())
                idle_windows.back() = std::max(idle_windows.back(), d);
            }
          }
        }
      }
      std::sort(idle_windows.begin(), idle_windows.end());
      const double window_p95 =
          idle_windows.empty()
              ? 0
              : idle_windows[static_cast<size_t>(0.95 * (idle_windows.size() - 1))];
      size_t first_over = 0, windows_over = 0;
      std::sort(normal.begin(), normal.end());
      std::sort(jumps.begin(), jumps.end());
      const double p99 = normal[static_cast<size_t>(0.99 * (normal.size() - 1))];
      const double p50 = normal[normal.size() / 2];
      size_t over = 0;
      for (double j : jumps) over += j > p99;
      for (double j : first) first_over += j > p99;
      for (double j : jumps) windows_over += j > window_p95;
      std::printf(
          "pushed %s, %s%s: the largest frame-to-frame change until 5 frames into the take, over "
          "%zu pushes: median %.3f, max %.3f; idle frames' median %.3f, p99 %.3f "
          "(normalised units): max / p99 = %.2f, %zu of %zu pushes above the p99; the push's "
          "first frame above the p99 in %zu of %zu; %zu of %zu above the 95th percentile of idle "
          "windows as long (%.3f, %zu windows)\n\n",
          by_action ? "actions" : "styles",
          bridge > 0 ? absl::StrCat("entered through ", bridge, " bridge tokens of ",
                                    o.bridge_frames, " frames")
                           .c_str()
                     : "straight in",
          entry > 0 ? absl::StrFormat(", entered at the nearest of its first %.0f %% of segments",
                                      100 * entry)
                          .c_str()
                    : "",
          jumps.size(), jumps[jumps.size() / 2], jumps.back(), p50, p99, jumps.back() / p99, over,
          jumps.size(), first_over, first.size(), windows_over, jumps.size(), window_p95,
          idle_windows.size());
    }
  return absl::OkStatus();
}

absl::Status PrintPooledLabelReport(const LabelReportOptions& o,
                                    const std::vector<LabelFold>& folds) {
  if (folds.empty()) return absl::InvalidArgumentError("no fold models to pool");
  const MotionKind kind = folds[0].model->spec().kind;
  for (const LabelFold& f : folds) {
    if (!f.model->has_policy())
      return absl::FailedPreconditionError("a fold's model has no low-level policy");
    if (!f.model->labels()) {
      return absl::FailedPreconditionError(
          "a fold's model has no labels; add them with 'undriven-train labels'");
    }
    if (f.model->spec().kind != kind)
      return absl::InvalidArgumentError("the fold models are not all of one kind");
  }
  const bool body = kind == MotionKind::kBody;
  std::vector<Eigen::MatrixXd> all_test;
  for (const LabelFold& f : folds)
    for (const Eigen::MatrixXd& x : ToDouble(f.data->split.test)) all_test.push_back(x);
  std::printf(
      "## Named control pooled over %zu folds: %s models, %zu held-out clips in all, %d x %d "
      "streamed frames per label and fold, recogniser windows of %d frames\n\n",
      folds.size(), body ? "body" : "face", all_test.size(), o.seqs, o.length, o.window);
  QualityEvaluator ev(all_test, o.pca, o.clusters, o.max_clips, body, o.seed);
  for (bool action : {true, false}) {
    const char* what = action ? "action" : (body ? "style" : "emotion");
    std::map<std::string, LabelMeasure> pooled;
    std::map<std::string, int> folds_played;
    std::map<std::string, size_t> not_played;  // held-out clips in folds that cannot play it
    int measured = 0;
    for (size_t k = 0; k < folds.size(); ++k) {
      const MotionModel& m = *folds[k].model;
      const std::vector<MotionClip>& test = folds[k].data->split.test;
      const Task task = MakeTask(action, test, ToDouble(test), o.window, o.seed);
      if (task.names.size() < 2) {
        std::printf("fold model %zu: fewer than two %s labels in its held-out takes, skipped\n",
                    k + 1, what);
        continue;
      }
      ++measured;
      std::vector<MotionClip> starts = test;
      for (MotionClip& c : starts) m.norm().Normalize(&c.frames);
      for (LabelMeasure& l : MeasureLabels(o, m, *folds[k].data, task, starts)) {
        if (!l.playable) {
          not_played[l.name] += l.held_out;
          continue;
        }
        LabelMeasure& p = pooled[l.name];
        p.name = l.name;
        p.playable = true;
        p.held_out += l.held_out;
        p.real_hits += l.real_hits;
        p.real_windows += l.real_windows;
        p.gen_hits += l.gen_hits;
        p.gen_windows += l.gen_windows;
        p.dec_hits += l.dec_hits;
        p.dec_windows += l.dec_windows;
        auto append = [](std::vector<Eigen::MatrixXd>* from, std::vector<Eigen::MatrixXd>* to) {
          for (Eigen::MatrixXd& x : *from) to->push_back(std::move(x));
        };
        append(&l.gen, &p.gen);
        append(&l.srand, &p.srand);
        append(&l.ref, &p.ref);
        append(&l.decoded, &p.decoded);
        append(&l.takes, &p.takes);
        ++folds_played[l.name];
      }
    }
    if (measured == 0) {
      std::printf("%s: no fold holds out two labels, not measured\n\n", what);
      continue;
    }
    std::printf("### %s (%zu labels played, %d folds measured)\n\n", what, pooled.size(), measured);
    std::printf(
        "| %s | folds | held-out clips | recogniser on real held-out clips (by take) | on "
        "generated clips of the label | ratio | the same tokens decoded (no policy) | FD-5 "
        "generated | SRandom-5 (label's training clips) | FD-5 of the tokens decoded | FD-5 of "
        "the training takes played whole | Div |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|\n",
        what);
    double gen_sum = 0, real_sum = 0, dec_sum = 0, fd_below = 0, n = 0;
    double dec_below = 0, takes_below = 0;
    double weighted_gen = 0, real_hits = 0, real_windows = 0;
    for (const auto& [name, l] : pooled) {
      const QualityRow g = ev.Score(name, l.gen, &l.ref);
      const QualityRow sr = ev.Score("SRandom-5", l.srand, &l.ref);
      const QualityRow dec = ev.Score("decoded", l.decoded, &l.ref);
      const QualityRow takes = ev.Score("takes", l.takes, &l.ref);
      std::printf(
          "| %s | %d | %zu | %.2f | %.2f | %.2f | %.2f | %.2f | %.2f | %.2f | %.2f | %.2f |\n",
          name.c_str(), folds_played[name], l.held_out, l.real_rate(), l.gen_rate(),
          l.real_rate() > 0 ? l.gen_rate() / l.real_rate() : 0.0, l.decoded_rate(), g.fd5, sr.fd5,
          dec.fd5, takes.fd5, g.div);
      gen_sum += l.gen_rate();
      real_sum += l.real_rate();
      dec_sum += l.decoded_rate();
      fd_below += g.fd5 < sr.fd5;
      dec_below += dec.fd5 < sr.fd5;
      takes_below += takes.fd5 < sr.fd5;
      n += 1;
      // Weighted by the label's held-out windows: as if the generated clips
      // came in the held-out takes' proportions of labels.
      weighted_gen += l.real_windows * l.gen_rate();
      real_hits += l.real_hits;
      real_windows += l.real_windows;
    }
    for (const auto& [name, clips] : not_played) {
      std::printf("| %s | | %zu held out where the fold's training takes lack it | | | | | | | |\n",
                  name.c_str(), clips);
    }
    std::printf(
        "\n%s, pooled: recognised %.3f on generated clips (mean over %.0f labels) vs %.3f on "
        "real held-out clips of the same labels = %.2fx (weighted by the labels' held-out "
        "windows: %.3f vs %.3f = %.2fx); their tokens decoded without the policy %.3f; FD-5 below "
        "the label's "
        "SRandom-5 for %.0f of %.0f labels (the tokens decoded: %.0f, the training takes "
        "played whole: %.0f)\n\n",
        what, gen_sum / std::max(1.0, n), n, real_sum / std::max(1.0, n),
        real_sum > 0 ? gen_sum / real_sum : 0.0,
        real_windows > 0 ? weighted_gen / real_windows : 0.0,
        real_windows > 0 ? real_hits / real_windows : 0.0,
        real_hits > 0 ? weighted_gen / real_hits : 0.0, dec_sum / std::max(1.0, n), fd_below, n,
        dec_below, takes_below);
  }
  return absl::OkStatus();
}

}  // namespace undriven
