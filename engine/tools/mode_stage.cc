// undriven-train mode: the default token source, measured on held-out takes.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <iterator>
#include <memory>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "engine/checkpoint/checkpoint.h"
#include "engine/model/motion_model.h"
#include "engine/tools/stage_util.h"
#include "engine/tools/streamed_scorer.h"
#include "engine/tools/train_stages.h"

namespace undriven {

absl::Status RunModeStage(const ModeStageOptions& o) {
  absl::StatusOr<Base> base = LoadBase(o.common);
  if (!base.ok()) return base.status();
  Checkpoint ckpt = base->loaded.checkpoint;
  ckpt.config.erase(kDefaultSourceKey);  // measured afresh, never inherited
  ckpt.config.erase(kDefaultTopKKey);
  ckpt.config.erase(kDefaultTemperatureKey);
  ckpt.config.erase(kDefaultSegmentsKey);
  MotionModelOptions mo;
  mo.require_policy = true;
  absl::StatusOr<std::shared_ptr<const MotionModel>> loaded = LoadMotionModel(ckpt, mo);
  if (!loaded.ok()) return loaded.status();
  const MotionModel& m = **loaded;
  const std::vector<MotionClip>& test = base->data.split.test;
  absl::StatusOr<StreamedScorer> scorer = StreamedScorer::Make(m, test, o.seqs, o.length);
  if (!scorer.ok()) return scorer.status();
  const int K = m.codebook_size();
  // The records are this run's: an earlier run's (other top-k, other
  // temperatures) would read as current.
  for (auto it = ckpt.config.begin(); it != ckpt.config.end();) {
    it = absl::StartsWith(it->first, "eval.source.") ? ckpt.config.erase(it) : std::next(it);
  }
  auto score = [&](TokenSourceKind kind, int top_k, double temperature, SegmentLengths segments,
                   uint64_t seed, double* fd5, double* fd10) {
    return scorer->Score(kind, top_k, temperature, segments, seed, fd5, fd10);
  };
  // Every source is scored on two rollout seeds: its FD is their mean, and
  // their difference is what this measurement cannot tell apart. Simplest
  // first (uniform, data-frequency, AR), a source replaces the choice so far
  // only by beating it by more than both sources' seed-to-seed difference
  // (ChooseDefaultSource): on body fold 3 `mode` chose AR by 1 % on one seed
  // and AR then lost to uniform by 14 % on undriven-eval's (RESULTS §7.5).
  std::vector<SourceScore> scored;
  for (TokenSourceKind kind : m.SupportedTokenSources()) {
    auto t0 = std::chrono::steady_clock::now();
    const std::string name = TokenSourceKindName(kind);
    double fd5 = 0, fd10 = 0;
    int top_k = 5;
    double temperature = 1;
    SegmentLengths segments = SegmentLengths::kData;
    if (kind == TokenSourceKind::kAutoregressive) {
      // The temperature is part of the source: the best of a few, sampling
      // among all K tokens. A body prior sampled among its 10 likeliest at
      // temperature 1 replays the training takes' sequences (FD-5 3x uniform
      // tokens' on a held-out fold); narrower top-k won this measurement on
      // two face folds by noise and lost by 1.3x in undriven-eval's own
      // seeds, while all K tokens stayed within a few percent of uniform
      // tokens on every fold (RESULTS §7.1).
      // How long each token lasts is part of it too: the data's segment
      // durations, or the 20-frame clip the policy trains on (the 256-token
      // body's prior scores 1.12x lower FD with the clip: RESULTS §7.5).
      // The 256-token body chose the hottest of 1..5 (5) and stayed 1.04x
      // uniform tokens' FD, so the grid goes on to 8 and 13 (RESULTS §7.7).
      top_k = K;
      bool first_t = true;
      for (SegmentLengths seg : {SegmentLengths::kData, SegmentLengths::kClip}) {
        for (double temp : {1.0, 2.0, 3.0, 5.0, 8.0, 13.0}) {
          double a = 0, b = 0;
          if (absl::Status s = score(kind, K, temp, seg, 1, &a, &b); !s.ok()) return s;
          std::string key = temp == 1.0 ? absl::StrCat("eval.source.autoregressive.top_k.", K)
                                        : absl::StrCat("eval.source.autoregressive.top_k.", K,
                                                       ".temperature.", temp);
          if (seg == SegmentLengths::kClip) absl::StrAppend(&key, ".segments.clip");
          ckpt.config[key + ".fd5"] = absl::StrCat(a);
          ckpt.config[key + ".fd10"] = absl::StrCat(b);
          Say("mode: autoregressive top-%-3d T %.0f %s segments FD-5 %.4f FD-10 %.4f\n", K, temp,
              SegmentLengthsName(seg), a, b);
          if (first_t || a + b < fd5 + fd10) {
            fd5 = a;
            fd10 = b;
            temperature = temp;
            segments = seg;
            first_t = false;
          }
        }
      }
      ckpt.config[kDefaultTopKKey] = absl::StrCat(top_k);
      ckpt.config[kDefaultTemperatureKey] = absl::StrCat(temperature);
      ckpt.config[kDefaultSegmentsKey] = SegmentLengthsName(segments);
    } else if (absl::Status s = score(kind, 5, 1, segments, 1, &fd5, &fd10); !s.ok()) {
      return s;
    }
    // The second seed, at the settings the first chose.
    double fd5b = 0, fd10b = 0;
    if (absl::Status s = score(kind, top_k, temperature, segments, 2, &fd5b, &fd10b); !s.ok())
      return s;
    const SourceScore sc{kind, fd5 + fd10, fd5b + fd10b};
    scored.push_back(sc);
    ckpt.config["eval.source." + name + ".fd5"] = absl::StrCat((fd5 + fd5b) / 2);
    ckpt.config["eval.source." + name + ".fd10"] = absl::StrCat((fd10 + fd10b) / 2);
    ckpt.config["eval.source." + name + ".seed_spread"] = absl::StrCat(sc.spread());
    Say("mode: %-15s FD-5 %.4f FD-10 %.4f%s (mean of 2 seeds, FD-5 + FD-10 %.2f / %.2f; held-out, "
        "%d x %d streamed frames each, %.1fs)\n",
        name.c_str(), (fd5 + fd5b) / 2, (fd10 + fd10b) / 2,
        kind == TokenSourceKind::kAutoregressive
            ? absl::StrCat(" at top-", top_k, ", temperature ", temperature, ", ",
                           SegmentLengthsName(segments), " segments")
                  .c_str()
            : "",
        fd5 + fd10, fd5b + fd10b, o.seqs, o.length, SecondsSince(t0));
  }
  const SourceChoice best = ChooseDefaultSource(scored);
  ckpt.config[kDefaultSourceKey] = TokenSourceKindName(best.kind);
  Say("mode: default token source %s (%s; on %zu held-out clips)\n", TokenSourceKindName(best.kind),
      best.why.c_str(), test.size());
  RecordFlags(o.common, "train.mode.flag.", &ckpt);
  return Publish(o.common.out, o.common.model, ckpt);
}

}  // namespace undriven
