// Serves the newest complete version of each model under a model root, and
// hot-loads new ones (TensorFlow Serving's source / loader / manager split,
// without the generality).
//
//   <root>/<model>/<version>/model.ckpt
//
// Poll() looks for versions newer than the one serving, loads the newest in
// the calling thread and swaps it in only if it loaded; a corrupt, truncated
// or incompatible version is logged, counted, remembered (not retried) and the
// old one keeps serving. Readers hold a shared_ptr to an immutable
// ServableModel, so a swap never disturbs a session mid-frame.
//
// Thread-safe.
#ifndef UNDRIVEN_SERVER_MODEL_MANAGER_H_
#define UNDRIVEN_SERVER_MODEL_MANAGER_H_

#include <cstdint>
#include <map>
#include <memory>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "engine/checkpoint/checkpoint.h"
#include "engine/policy/policy.h"
#include "engine/tokens/token_source.h"
#include "server/metrics.h"

namespace undriven {

// Everything a session needs from a model version. Immutable.
struct ServableModel {
  std::string name;
  int64_t version = 0;
  FeatureSpec spec;
  NormStats norm;
  std::shared_ptr<const LowLevelPolicy> policy;
  std::shared_ptr<const TokenPrior> prior;  // null when the checkpoint has none

  int codebook_size() const { return policy->vqvae().codebook_size(); }
  // Running sessions may move between two versions only if these match.
  bool CompatibleWith(const ServableModel& other) const;
};

// Builds a servable from a checkpoint; fails if it has no policy. `weights`:
// the precision the policy's step runs its weights at.
absl::StatusOr<std::shared_ptr<const ServableModel>> MakeServable(
    const std::string& name, int64_t version, const Checkpoint& ckpt,
    PackedMlp::Precision weights = PackedMlp::Precision::kFp32);

class ModelManager {
 public:
  struct ReloadResult {
    std::string model;
    int64_t version = 0;   // serving after the poll (0 = none)
    std::string outcome;   // "loaded", "unchanged", or the failure
  };

  // `metrics` may be null and must outlive the manager. Every version is
  // served with its policy's weights at `weights` precision.
  ModelManager(std::string root, std::vector<std::string> models, ServerMetrics* metrics,
               PackedMlp::Precision weights = PackedMlp::Precision::kFp32);
  ~ModelManager();

  std::vector<ReloadResult> Poll();
  std::vector<ReloadResult> Poll(const std::string& model);

  // The serving version of `model` (empty = the first model), or null.
  std::shared_ptr<const ServableModel> Get(const std::string& model) const;
  const std::vector<std::string>& models() const { return models_; }
  bool AnyLoaded() const;

  // Polls every `period` on a thread of its own until Stop().
  void StartPolling(absl::Duration period);
  void Stop();

 private:
  ReloadResult PollOne(const std::string& model);

  const std::string root_;
  const std::vector<std::string> models_;
  ServerMetrics* metrics_;
  const PackedMlp::Precision weights_;
  mutable absl::Mutex mu_;
  std::map<std::string, std::shared_ptr<const ServableModel>> serving_ ABSL_GUARDED_BY(mu_);
  std::map<std::string, std::set<int64_t>> failed_ ABSL_GUARDED_BY(mu_);
  absl::Mutex poll_mu_;  // one poll at a time
  absl::Mutex stop_mu_;
  bool stop_ ABSL_GUARDED_BY(stop_mu_) = false;
  std::thread poller_;
};

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_MODEL_MANAGER_H_
