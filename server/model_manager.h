// Serves the newest complete version of each model under a model root, and
// hot-loads new ones (TensorFlow Serving's source / loader / manager split,
// without the generality).
//
//   <root>/<model>/<version>/model.ckpt
//
// All loading happens on one loader thread (Start): it looks for versions
// newer than the one serving every poll period and whenever a reload is
// requested, loads the newest in turn and swaps it in only if it loaded and
// is good enough; a corrupt, truncated or incompatible version is logged,
// counted, and remembered — retried only once its file changes (size or
// mtime) — and the old one keeps serving. Only good models go live: once a
// version serves, a new one needs a recorded held-out score
// (engine/policy/heldout_score.h; finite, >= 0) no worse than the best scored
// version served so far by more than `quality_margin` (not just the last one:
// a forced or unscored version does not lower the bar); a version without a
// valid score, or worse, is rejected the same way, unless a reload is forced. Publish folders a
// trainer left behind
// (.tmp-*, older than an hour) are removed. Requests that arrive while the
// loader is busy are merged into its next pass, and each requester is told
// the outcome of that pass. Readers hold a shared_ptr to an immutable
// ServableModel, so a swap never disturbs a session mid-frame; listeners hear
// of every swap.
//
// Without Start() (tests, start-up) LoadNow() does a pass in the calling
// thread. Thread-safe.
#ifndef UNDRIVEN_SERVER_MODEL_MANAGER_H_
#define UNDRIVEN_SERVER_MODEL_MANAGER_H_

#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "engine/model/motion_model.h"
#include "server/metrics.h"

namespace undriven {

// One version of one model, as served. Immutable.
struct ServableModel {
  std::string name;
  int64_t version = 0;
  std::shared_ptr<const MotionModel> model;
  // Its held-out score, recorded by the trainer (or, for a version without
  // one, by the trainer of the next version). Lower is better.
  std::optional<double> heldout_score;

  // Running sessions may move between two versions only if their models are
  // compatible (MotionModel::CompatibleWith).
  bool CompatibleWith(const ServableModel& other) const {
    return model->CompatibleWith(*other.model);
  }
};

enum class ReloadOutcome {
  kLoaded,      // a newer version was loaded and now serves
  kUnchanged,   // nothing newer (or only versions that failed before)
  kNoVersions,  // the model's folder holds no version
  kFailed,      // the newest version did not load; `status` says why
  kRejected,    // it loaded but scores worse than the serving one; `status` says by how much
};
const char* ReloadOutcomeName(ReloadOutcome outcome);

struct ReloadResult {
  std::string model;
  int64_t version = 0;  // serving after the pass (0 = none)
  ReloadOutcome outcome = ReloadOutcome::kUnchanged;
  absl::Status status;  // why it failed (kFailed)
  // "loaded", "unchanged", "no versions", "failed: <why>" or "rejected: <why>".
  std::string Describe() const;
};

struct ModelManagerOptions {
  std::string root;
  std::vector<std::string> models;  // the first is the default
  // The precision every version's policy runs its weights at.
  PackedMlp::Precision weights = PackedMlp::Precision::kFp32;
  // A version may score at most this much worse (relative) than the serving
  // one and still go live; < 0: no quality gate.
  double quality_margin = 0.25;
  // The step's inference kernel (kAuto: the fastest this CPU runs).
  PackedMlp::Kernel kernel = PackedMlp::Kernel::kAuto;
  // The low-rank serving form of every version of a model (policy.h), by
  // model name; "" for the models not named; none: the exact step.
  std::map<std::string, PolicyLowRank> low_rank = {};
  PolicyLowRank LowRankFor(const std::string& model) const;
};

// undriven-server's --window_rank / --hidden_rank ("R", or "MODEL:R,..."; a
// bare R for the models that flag does not name) as ModelManagerOptions::
// low_rank: a model named by either flag takes the other flag's bare rank
// for its other part. InvalidArgument names the flag and the bad part.
absl::StatusOr<std::map<std::string, PolicyLowRank>> ParseLowRanks(absl::string_view window_rank,
                                                                   absl::string_view hidden_rank);

class ModelManager {
 public:
  using SwapListener = std::function<void(const ServableModel& now_serving)>;
  using ReloadDone = std::function<void(std::vector<ReloadResult>)>;

  // `metrics` may be null and must outlive the manager.
  ModelManager(ModelManagerOptions options, ServerMetrics* metrics);
  ~ModelManager();

  // One pass over every model in the calling thread. REQUIRES: not started.
  std::vector<ReloadResult> LoadNow();

  // Starts the loader thread: a pass every `period` (<= 0: only on request).
  void Start(absl::Duration period);
  // Tells the loader to stop after its current pass (does not wait).
  void RequestStop();
  // RequestStop, joins the loader; requests still pending are answered with
  // Cancelled.
  void Stop();

  // Asks for a pass over `model` (empty = all) and calls `done` with its
  // results, from the loader thread (or at once, without one). Never blocks.
  // `force`: serve the newest loadable version even if it scores worse (an
  // admin's override of the quality gate).
  void RequestReload(const std::string& model, bool force, ReloadDone done);
  void RequestReload(const std::string& model, ReloadDone done) {
    RequestReload(model, false, std::move(done));
  }
  // RequestReload, waiting for the results.
  std::vector<ReloadResult> Reload(const std::string& model, bool force = false);

  // Called on the loader thread after every swap. Add before Start().
  void AddSwapListener(SwapListener listener);

  // The serving version of `model` (empty = the first model), or null.
  std::shared_ptr<const ServableModel> Get(const std::string& model) const;
  const std::vector<std::string>& models() const { return options_.models; }
  // Why `name` has no servable model: NotFound naming the served ones (the
  // name quoted and cut short, it came from a client), or Unavailable for ""
  // (the default) before any model loads.
  absl::Status NotServed(const std::string& name) const;
  const std::string& root() const { return options_.root; }
  bool Serves(const std::string& model) const;
  bool AnyLoaded() const;

 private:
  struct Request {
    std::string model;  // empty = all
    bool force = false;
    ReloadDone done;
  };
  // What a version's file was when it last failed (retried once it changes).
  struct FileStamp {
    int64_t size = -1;
    int64_t mtime_ns = 0;
    bool operator==(const FileStamp& o) const { return size == o.size && mtime_ns == o.mtime_ns; }
  };
  static FileStamp StampOf(const std::string& path);

  ReloadResult LoadOne(const std::string& model, bool force);
  // Of `versions` (ascending), the newest above `serving` whose file is not
  // one that already failed; 0 if none.
  int64_t Candidate(const std::string& model, const std::vector<int64_t>& versions, int64_t serving,
                    bool force);
  // Why `next` must not replace `current` (no valid score, or too much worse
  // than the best scored version served), or OK.
  absl::Status QualityGate(const ServableModel& current, const Checkpoint& next_ckpt) const;
  void Swap(std::shared_ptr<const ServableModel> servable, const std::string& path, bool forced);
  std::vector<ReloadResult> Pass(const std::set<std::string>& models, bool force = false);
  void LoaderLoop(absl::Duration period);

  const ModelManagerOptions options_;
  ServerMetrics* metrics_;
  std::vector<SwapListener> listeners_;  // set before Start, read by the loader

  absl::Mutex pass_mu_;  // one pass at a time (held around Pass, before mu_)
  mutable absl::Mutex mu_;
  std::map<std::string, std::shared_ptr<const ServableModel>> serving_ ABSL_GUARDED_BY(mu_);
  // Per model, the best (lowest) held-out score of any version served, and that version.
  std::map<std::string, std::pair<double, int64_t>> best_score_ ABSL_GUARDED_BY(mu_);
  // Per model, versions that failed or were rejected, with their file then.
  std::map<std::string, std::map<int64_t, FileStamp>> failed_ ABSL_GUARDED_BY(mu_);
  std::vector<Request> pending_ ABSL_GUARDED_BY(mu_);
  bool started_ ABSL_GUARDED_BY(mu_) = false;
  bool stop_ ABSL_GUARDED_BY(mu_) = false;
  std::thread loader_;
};

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_MODEL_MANAGER_H_
