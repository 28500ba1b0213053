#include "server/model_manager.h"

#include <utility>

#include "absl/strings/str_cat.h"
#include "engine/checkpoint/model_dir.h"
#include "server/log.h"
#include "server/thread_priority.h"

namespace undriven {

const char* ReloadOutcomeName(ReloadOutcome outcome) {
  switch (outcome) {
    case ReloadOutcome::kLoaded:
      return "loaded";
    case ReloadOutcome::kUnchanged:
      return "unchanged";
    case ReloadOutcome::kNoVersions:
      return "no versions";
    case ReloadOutcome::kFailed:
      return "failed";
  }
  return "?";
}

std::string ReloadResult::Describe() const {
  if (outcome != ReloadOutcome::kFailed) return ReloadOutcomeName(outcome);
  return absl::StrCat("failed: ", status.message());
}

ModelManager::ModelManager(ModelManagerOptions options, ServerMetrics* metrics)
    : options_(std::move(options)), metrics_(metrics) {}

ModelManager::~ModelManager() { Stop(); }

void ModelManager::AddSwapListener(SwapListener listener) {
  listeners_.push_back(std::move(listener));
}

std::vector<ReloadResult> ModelManager::LoadNow() {
  return Pass(std::set<std::string>(options_.models.begin(), options_.models.end()));
}

std::vector<ReloadResult> ModelManager::Pass(const std::set<std::string>& models) {
  absl::MutexLock pass_lock(&pass_mu_);
  std::vector<ReloadResult> out;
  // In the order the models were configured.
  for (const std::string& m : options_.models) {
    if (models.count(m)) out.push_back(LoadOne(m));
  }
  return out;
}

ReloadResult ModelManager::LoadOne(const std::string& model) {
  ReloadResult r;
  r.model = model;
  std::shared_ptr<const ServableModel> current = Get(model);
  r.version = current ? current->version : 0;
  const std::vector<int64_t> versions = ListVersions(options_.root, model);
  std::set<int64_t> failed;
  {
    absl::MutexLock l(&mu_);
    failed = failed_[model];
  }
  // The newest version that has not failed before and is newer than the one serving.
  int64_t candidate = 0;
  for (auto it = versions.rbegin(); it != versions.rend() && *it > r.version; ++it) {
    if (failed.count(*it) == 0) {
      candidate = *it;
      break;
    }
  }
  if (candidate == 0) {
    r.outcome = versions.empty() ? ReloadOutcome::kNoVersions : ReloadOutcome::kUnchanged;
    return r;
  }
  const std::string path = VersionPath(options_.root, model, candidate) + "/" + kCheckpointFileName;
  MotionModelOptions mo;
  mo.weights = options_.weights;
  mo.require_policy = true;
  absl::StatusOr<std::shared_ptr<const MotionModel>> loaded = LoadMotionModel(path, mo);
  if (!loaded.ok()) {
    LogWarning(absl::StrCat(
        "model ", model, " version ", candidate, " rejected: ", loaded.status().message(),
        current ? absl::StrCat("; still serving version ", current->version) : ""));
    if (metrics_) metrics_->Reloads(model, "failed").Increment();
    absl::MutexLock l(&mu_);
    failed_[model].insert(candidate);
    r.outcome = ReloadOutcome::kFailed;
    r.status = loaded.status();
    return r;
  }
  auto servable =
      std::make_shared<const ServableModel>(ServableModel{model, candidate, *std::move(loaded)});
  if (current && !servable->CompatibleWith(*current)) {
    // Still served to new sessions; running sessions stay on their version.
    LogInfo(absl::StrCat("model ", model, " version ", candidate,
                         " has other features, codebook or window than version ", current->version,
                         ": running sessions keep their version"));
  }
  {
    absl::MutexLock l(&mu_);
    serving_[model] = servable;
  }
  if (metrics_) {
    metrics_->Reloads(model, "loaded").Increment();
    metrics_->ModelVersion(model).Set(static_cast<double>(candidate));
  }
  const LowLevelPolicy& policy = *servable->model->policy();
  LogInfo(absl::StrCat("model ", model, " version ", candidate, " loaded from ", path,
                       " (inference kernel ", PackedMlp::KernelName(policy.kernel()), ", ",
                       PackedMlp::PrecisionName(policy.precision()), " weights)"));
  for (const SwapListener& listener : listeners_) listener(*servable);
  r.version = candidate;
  r.outcome = ReloadOutcome::kLoaded;
  return r;
}

void ModelManager::Start(absl::Duration period) {
  {
    absl::MutexLock l(&mu_);
    if (started_) return;
    started_ = true;
  }
  loader_ = std::thread([this, period] { LoaderLoop(period); });
}

void ModelManager::LoaderLoop(absl::Duration period) {
  LowerThisThreadPriority();  // loading a checkpoint must not delay frames
  const absl::Duration wait = period > absl::ZeroDuration() ? period : absl::InfiniteDuration();
  for (;;) {
    std::vector<Request> batch;
    {
      absl::MutexLock l(&mu_);
      auto woken = [this]() ABSL_SHARED_LOCKS_REQUIRED(mu_) { return stop_ || !pending_.empty(); };
      mu_.AwaitWithTimeout(absl::Condition(&woken), wait);
      if (stop_) return;
      batch.swap(pending_);
    }
    // One pass for every request that arrived meanwhile (a periodic pass
    // when none did): the union of the models they name.
    std::set<std::string> models;
    for (const Request& r : batch) {
      if (r.model.empty()) {
        models.insert(options_.models.begin(), options_.models.end());
      } else {
        models.insert(r.model);
      }
    }
    if (batch.empty()) models.insert(options_.models.begin(), options_.models.end());
    const std::vector<ReloadResult> results = Pass(models);
    for (Request& r : batch) {
      std::vector<ReloadResult> mine;
      for (const ReloadResult& x : results) {
        if (r.model.empty() || r.model == x.model) mine.push_back(x);
      }
      r.done(std::move(mine));
    }
  }
}

void ModelManager::RequestReload(const std::string& model, ReloadDone done) {
  {
    absl::MutexLock l(&mu_);
    if (started_ && !stop_) {
      pending_.push_back(Request{model, std::move(done)});
      return;
    }
  }
  // No loader thread: the caller's thread does the pass.
  done(model.empty() ? LoadNow() : Pass({model}));
}

std::vector<ReloadResult> ModelManager::Reload(const std::string& model) {
  absl::Mutex done_mu;
  bool finished = false;
  std::vector<ReloadResult> out;
  RequestReload(model, [&](std::vector<ReloadResult> r) {
    absl::MutexLock l(&done_mu);
    out = std::move(r);
    finished = true;
  });
  absl::MutexLock l(&done_mu);
  done_mu.Await(absl::Condition(&finished));
  return out;
}

void ModelManager::RequestStop() {
  absl::MutexLock l(&mu_);
  stop_ = true;
}

void ModelManager::Stop() {
  RequestStop();
  if (loader_.joinable()) loader_.join();
  std::vector<Request> orphans;
  {
    absl::MutexLock l(&mu_);
    orphans.swap(pending_);
  }
  for (Request& r : orphans) {
    ReloadResult x;
    x.model = r.model;
    x.outcome = ReloadOutcome::kFailed;
    x.status = absl::CancelledError("the server is shutting down");
    r.done({x});
  }
}

std::shared_ptr<const ServableModel> ModelManager::Get(const std::string& model) const {
  absl::MutexLock l(&mu_);
  const std::string& name =
      model.empty() && !options_.models.empty() ? options_.models.front() : model;
  auto it = serving_.find(name);
  return it == serving_.end() ? nullptr : it->second;
}

bool ModelManager::Serves(const std::string& model) const {
  for (const std::string& m : options_.models) {
    if (m == model) return true;
  }
  return false;
}

bool ModelManager::AnyLoaded() const {
  absl::MutexLock l(&mu_);
  return !serving_.empty();
}

}  // namespace undriven
