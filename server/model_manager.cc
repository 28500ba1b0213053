#include "server/model_manager.h"

#include <cstdio>

#include "absl/strings/str_cat.h"
#include "engine/checkpoint/model_dir.h"
#include "server/log.h"
#include "server/thread_priority.h"

namespace undriven {

bool ServableModel::CompatibleWith(const ServableModel& other) const {
  return spec.names == other.spec.names && spec.fps == other.spec.fps && codebook_size() == other.codebook_size() &&
         policy->config().window == other.policy->config().window;
}

absl::StatusOr<std::shared_ptr<const ServableModel>> MakeServable(const std::string& name, int64_t version,
                                                                   const Checkpoint& ckpt,
                                                                   PackedMlp::Precision weights) {
  if (ckpt.config.count("policy.dim") == 0) {
    return absl::FailedPreconditionError(
        absl::StrCat("model ", name, " version ", version, " has no low-level policy (model type '",
                     ckpt.model_type, "'); train one with 'undriven-train policy'"));
  }
  auto m = std::make_shared<ServableModel>();
  m->name = name;
  m->version = version;
  m->spec = ckpt.spec;
  m->norm = ckpt.norm;
  absl::StatusOr<std::shared_ptr<const LowLevelPolicy>> p =
      LowLevelPolicy::FromCheckpoint(ckpt, PackedMlp::Kernel::kAuto, weights);
  if (!p.ok()) return p.status();
  m->policy = *std::move(p);
  if (ckpt.config.count("prior.codebook_size") != 0) {
    absl::StatusOr<std::shared_ptr<const TokenPrior>> prior = TokenPrior::FromCheckpoint(ckpt);
    if (!prior.ok()) return prior.status();
    if ((*prior)->codebook_size() != m->codebook_size()) {
      return absl::InvalidArgumentError("token prior and VQ-VAE disagree on the codebook size");
    }
    m->prior = *std::move(prior);
  }
  return std::shared_ptr<const ServableModel>(std::move(m));
}

ModelManager::ModelManager(std::string root, std::vector<std::string> models, ServerMetrics* metrics,
                           PackedMlp::Precision weights)
    : root_(std::move(root)), models_(std::move(models)), metrics_(metrics), weights_(weights) {}

ModelManager::~ModelManager() { Stop(); }

std::vector<ModelManager::ReloadResult> ModelManager::Poll() {
  std::vector<ReloadResult> out;
  for (const std::string& m : models_) out.push_back(PollOne(m));
  return out;
}

std::vector<ModelManager::ReloadResult> ModelManager::Poll(const std::string& model) {
  return {PollOne(model)};
}

ModelManager::ReloadResult ModelManager::PollOne(const std::string& model) {
  absl::MutexLock poll_lock(&poll_mu_);
  ReloadResult r;
  r.model = model;
  std::shared_ptr<const ServableModel> current = Get(model);
  r.version = current ? current->version : 0;
  std::vector<int64_t> versions = ListVersions(root_, model);
  std::set<int64_t> failed;
  {
    absl::MutexLock l(&mu_);
    failed = failed_[model];
  }
  // The newest version that has not failed before and is newer than the one serving.
  int64_t candidate = 0;
  for (auto it = versions.rbegin(); it != versions.rend(); ++it) {
    if (*it <= r.version) break;
    if (failed.count(*it) == 0) {
      candidate = *it;
      break;
    }
  }
  if (candidate == 0) {
    r.outcome = versions.empty() ? "no versions" : "unchanged";
    return r;
  }
  const std::string path = VersionPath(root_, model, candidate) + "/" + kCheckpointFileName;
  absl::StatusOr<std::shared_ptr<const ServableModel>> loaded = absl::UnknownError("");
  absl::StatusOr<Checkpoint> ckpt = ReadCheckpointFile(path);
  loaded = ckpt.ok() ? MakeServable(model, candidate, *ckpt, weights_) : ckpt.status();
  if (loaded.ok() && current && !(*loaded)->CompatibleWith(*current)) {
    // Still served to new sessions; running sessions stay on their version.
    LogInfo(absl::StrCat("model ", model, " version ", candidate,
                         " has other features, codebook or window than version ", current->version,
                         ": running sessions keep their version"));
  }
  if (!loaded.ok()) {
    LogWarning(absl::StrCat("model ", model, " version ", candidate, " rejected: ", loaded.status().message(),
                            current ? absl::StrCat("; still serving version ", current->version) : ""));
    if (metrics_) metrics_->Reloads(model, "failed").Increment();
    absl::MutexLock l(&mu_);
    failed_[model].insert(candidate);
    r.outcome = std::string(loaded.status().message());
    return r;
  }
  {
    absl::MutexLock l(&mu_);
    serving_[model] = *loaded;
  }
  if (metrics_) {
    metrics_->Reloads(model, "loaded").Increment();
    metrics_->ModelVersion(model).Set(static_cast<double>(candidate));
  }
  LogInfo(absl::StrCat("model ", model, " version ", candidate, " loaded from ", path, " (inference kernel ",
                       PackedMlp::KernelName((*loaded)->policy->kernel()), ", ",
                       PackedMlp::PrecisionName((*loaded)->policy->precision()), " weights)"));
  r.version = candidate;
  r.outcome = "loaded";
  return r;
}

std::shared_ptr<const ServableModel> ModelManager::Get(const std::string& model) const {
  absl::MutexLock l(&mu_);
  const std::string& name = model.empty() && !models_.empty() ? models_.front() : model;
  auto it = serving_.find(name);
  return it == serving_.end() ? nullptr : it->second;
}

bool ModelManager::AnyLoaded() const {
  absl::MutexLock l(&mu_);
  return !serving_.empty();
}

void ModelManager::StartPolling(absl::Duration period) {
  poller_ = std::thread([this, period] {
    LowerThisThreadPriority();  // loading a checkpoint must not delay frames
    for (;;) {
      {
        absl::MutexLock l(&stop_mu_);
        auto stopping = [this]() ABSL_SHARED_LOCKS_REQUIRED(stop_mu_) { return stop_; };
        if (stop_mu_.AwaitWithTimeout(absl::Condition(&stopping), period)) return;
      }
      Poll();
    }
  });
}

void ModelManager::Stop() {
  {
    absl::MutexLock l(&stop_mu_);
    stop_ = true;
  }
  if (poller_.joinable()) poller_.join();
}

}  // namespace undriven
