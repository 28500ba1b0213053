#include "server/model_manager.h"

#include <sys/stat.h>

#include <utility>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "engine/checkpoint/model_dir.h"
#include "engine/policy/heldout_score.h"
#include "server/log.h"
#include "server/request_validation.h"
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
    case ReloadOutcome::kRejected:
      return "rejected";
  }
  return "?";
}

std::string ReloadResult::Describe() const {
  if (outcome != ReloadOutcome::kFailed && outcome != ReloadOutcome::kRejected) {
    return ReloadOutcomeName(outcome);
  }
  return absl::StrCat(ReloadOutcomeName(outcome), ": ", status.message());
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

std::vector<ReloadResult> ModelManager::Pass(const std::set<std::string>& models, bool force) {
  absl::MutexLock pass_lock(&pass_mu_);
  std::vector<ReloadResult> out;
  // In the order the models were configured.
  for (const std::string& m : options_.models) {
    if (models.count(m)) out.push_back(LoadOne(m, force));
  }
  return out;
}

ModelManager::FileStamp ModelManager::StampOf(const std::string& path) {
  struct stat st;
  if (::stat(path.c_str(), &st) != 0) return {};
  return FileStamp{static_cast<int64_t>(st.st_size),
                   static_cast<int64_t>(st.st_mtim.tv_sec) * 1000000000 + st.st_mtim.tv_nsec};
}

int64_t ModelManager::Candidate(const std::string& model, const std::vector<int64_t>& versions,
                                int64_t serving, bool force) {
  absl::MutexLock l(&mu_);
  std::map<int64_t, FileStamp>& failed = failed_[model];
  for (auto it = versions.rbegin(); it != versions.rend() && *it > serving; ++it) {
    auto f = failed.find(*it);
    if (f == failed.end() || force) return *it;
    // A version that failed is tried again once its file changed.
    const std::string path = VersionPath(options_.root, model, *it) + "/" + kCheckpointFileName;
    if (!(StampOf(path) == f->second)) {
      failed.erase(f);
      return *it;
    }
  }
  return 0;
}

absl::Status ModelManager::QualityGate(const ServableModel& current, const Checkpoint& next) const {
  if (options_.quality_margin < 0) return absl::OkStatus();
  // No score, no service: an unscored or forged version could be anything.
  absl::StatusOr<double> mine = RecordedHeldOutScore(next);
  if (mine.ok() && !(*mine >= 0)) {
    mine = absl::InvalidArgumentError(absl::StrCat("eval.heldout.score ", *mine, " is negative"));
  }
  if (!mine.ok()) {
    return absl::FailedPreconditionError(
        absl::StrCat("it has no valid held-out score (", mine.status().message(),
                     "); the trainer records one (a forced reload serves it anyway)"));
  }
  // The bar: the best scored version served, else what the new version's
  // trainer measured for the one it started from.
  std::optional<std::pair<double, int64_t>> bar;
  {
    absl::MutexLock l(&mu_);
    if (auto it = best_score_.find(current.name); it != best_score_.end()) bar = it->second;
  }
  if (!bar) {
    absl::StatusOr<int64_t> base = next.GetInt("eval.base.version");
    absl::StatusOr<double> s = next.GetDouble("eval.base.heldout_score");
    if (base.ok() && s.ok() && *base == current.version && *s >= 0) bar = {{*s, *base}};
  }
  if (!bar) return absl::OkStatus();  // nothing to compare against
  if (*mine <= bar->first * (1 + options_.quality_margin)) return absl::OkStatus();
  return absl::FailedPreconditionError(absl::StrCat(
      "held-out score ", *mine, " is worse than version ", bar->second, "'s ", bar->first,
      bar->second == current.version ? "" : " (the best served)", " by more than ",
      100 * options_.quality_margin, " % (a forced reload serves it anyway)"));
}

namespace {

// One flag's "R" or "MODEL:R,..." by model ("": the bare R).
absl::Status ParseRanks(const char* flag, absl::string_view value,
                        std::map<std::string, int>* ranks) {
  for (absl::string_view part : absl::StrSplit(value, ',')) {
    const size_t colon = part.find(':');
    const std::string model(colon == absl::string_view::npos ? "" : part.substr(0, colon));
    int r = 0;
    if (!absl::SimpleAtoi(colon == absl::string_view::npos ? part : part.substr(colon + 1), &r) ||
        r < 0 || (colon != absl::string_view::npos && model.empty())) {
      return absl::InvalidArgumentError(
          absl::StrCat("--", flag, "=", value, ": '", part, "' is not R or MODEL:R with R >= 0"));
    }
    (*ranks)[model] = r;
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<std::map<std::string, PolicyLowRank>> ParseLowRanks(absl::string_view window_rank,
                                                                   absl::string_view hidden_rank) {
  std::map<std::string, int> window, hidden;
  if (absl::Status s = ParseRanks("window_rank", window_rank, &window); !s.ok()) return s;
  if (absl::Status s = ParseRanks("hidden_rank", hidden_rank, &hidden); !s.ok()) return s;
  auto rank = [](const std::map<std::string, int>& m, const std::string& model) {
    auto it = m.find(model);
    if (it == m.end()) it = m.find("");
    return it == m.end() ? 0 : it->second;
  };
  std::map<std::string, PolicyLowRank> out;
  for (const std::map<std::string, int>* m : {&window, &hidden}) {
    for (const auto& [model, r] : *m) out[model] = {rank(window, model), rank(hidden, model)};
  }
  out[""] = {rank(window, ""), rank(hidden, "")};
  return out;
}

PolicyLowRank ModelManagerOptions::LowRankFor(const std::string& model) const {
  auto it = low_rank.find(model);
  if (it == low_rank.end()) it = low_rank.find("");
  return it == low_rank.end() ? PolicyLowRank{} : it->second;
}

ReloadResult ModelManager::LoadOne(const std::string& model, bool force) {
  ReloadResult r;
  r.model = model;
  std::shared_ptr<const ServableModel> current = Get(model);
  r.version = current ? current->version : 0;
  if (const int n = RemoveStaleTemporaries(options_.root, model, absl::Hours(1)); n > 0) {
    LogInfo(
        absl::StrCat("model ", model, ": removed ", n, " publish folder(s) older than an hour"));
  }
  const std::vector<int64_t> versions = ListVersions(options_.root, model);
  const int64_t candidate = Candidate(model, versions, r.version, force);
  if (candidate == 0) {
    r.outcome = versions.empty() ? ReloadOutcome::kNoVersions : ReloadOutcome::kUnchanged;
    return r;
  }
  const std::string path = VersionPath(options_.root, model, candidate) + "/" + kCheckpointFileName;
  const FileStamp stamp = StampOf(path);
  MotionModelOptions mo;
  mo.weights = options_.weights;
  mo.kernel = options_.kernel;
  mo.low_rank = options_.LowRankFor(model);
  mo.require_policy = true;
  absl::StatusOr<Checkpoint> ckpt = ReadCheckpointFile(path);
  absl::StatusOr<std::shared_ptr<const MotionModel>> loaded =
      ckpt.ok() ? LoadMotionModel(*ckpt, mo) : ckpt.status();
  absl::Status gate =
      loaded.ok() && current && !force ? QualityGate(*current, *ckpt) : absl::OkStatus();
  if (!loaded.ok() || !gate.ok()) {
    const bool rejected = loaded.ok();
    const absl::Status why = rejected ? gate : loaded.status();
    LogWarning(absl::StrCat(
        "model ", model, " version ", candidate, rejected ? " not served: " : " rejected: ",
        why.message(), current ? absl::StrCat("; still serving version ", current->version) : ""));
    if (metrics_) metrics_->Reloads(model, rejected ? "rejected_quality" : "failed").Increment();
    absl::MutexLock l(&mu_);
    failed_[model][candidate] = stamp;
    r.outcome = rejected ? ReloadOutcome::kRejected : ReloadOutcome::kFailed;
    r.status = why;
    return r;
  }
  auto servable = std::make_shared<ServableModel>();
  servable->name = model;
  servable->version = candidate;
  servable->model = *std::move(loaded);
  if (absl::StatusOr<double> s = RecordedHeldOutScore(*ckpt); s.ok() && *s >= 0)
    servable->heldout_score = *s;
  if (current && !servable->CompatibleWith(*current)) {
    // Still served to new sessions; running sessions stay on their version.
    LogInfo(absl::StrCat("model ", model, " version ", candidate,
                         " has other features, codebook or window than version ", current->version,
                         ": running sessions keep their version"));
  }
  Swap(std::move(servable), path, force);
  r.version = candidate;
  r.outcome = ReloadOutcome::kLoaded;
  return r;
}

void ModelManager::Swap(std::shared_ptr<const ServableModel> servable, const std::string& path,
                        bool forced) {
  {
    absl::MutexLock l(&mu_);
    serving_[servable->name] = servable;
    if (servable->heldout_score) {
      auto it = best_score_.find(servable->name);
      if (it == best_score_.end() || *servable->heldout_score < it->second.first)
        best_score_[servable->name] = {*servable->heldout_score, servable->version};
    }
  }
  if (metrics_) {
    metrics_->Reloads(servable->name, "loaded").Increment();
    metrics_->ModelVersion(servable->name).Set(static_cast<double>(servable->version));
  }
  const LowLevelPolicy& policy = *servable->model->policy();
  LogInfo(absl::StrCat(
      "model ", servable->name, " version ", servable->version, " loaded from ", path,
      forced ? " (forced)" : "", " (inference kernel ", PackedMlp::KernelName(policy.kernel()),
      ", ", PackedMlp::PrecisionName(policy.precision()), " weights",
      policy.window_rank() > 0 || policy.hidden_rank() > 0
          ? absl::StrCat(", ", DescribeLowRank(policy), ", ", policy.StepMacsPerFrame(),
                         " multiply-adds per frame")
          : "",
      ")",
      servable->model->head() ? absl::StrCat("; head channels from its head-pose model (K = ",
                                             servable->model->head()->codebook_size(), ")")
                              : ""));
  for (const SwapListener& listener : listeners_) listener(*servable);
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
    bool force = false;
    for (const Request& r : batch) {
      force |= r.force;
      if (r.model.empty()) {
        models.insert(options_.models.begin(), options_.models.end());
      } else {
        models.insert(r.model);
      }
    }
    if (batch.empty()) models.insert(options_.models.begin(), options_.models.end());
    const std::vector<ReloadResult> results = Pass(models, force);
    for (Request& r : batch) {
      std::vector<ReloadResult> mine;
      for (const ReloadResult& x : results) {
        if (r.model.empty() || r.model == x.model) mine.push_back(x);
      }
      r.done(std::move(mine));
    }
  }
}

void ModelManager::RequestReload(const std::string& model, bool force, ReloadDone done) {
  {
    absl::MutexLock l(&mu_);
    if (started_ && !stop_) {
      pending_.push_back(Request{model, force, std::move(done)});
      return;
    }
  }
  // No loader thread: the caller's thread does the pass.
  std::set<std::string> models;
  if (model.empty())
    models.insert(options_.models.begin(), options_.models.end());
  else
    models.insert(model);
  done(Pass(models, force));
}

std::vector<ReloadResult> ModelManager::Reload(const std::string& model, bool force) {
  absl::Mutex done_mu;
  bool finished = false;
  std::vector<ReloadResult> out;
  RequestReload(model, force, [&](std::vector<ReloadResult> r) {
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

absl::Status ModelManager::NotServed(const std::string& name) const {
  return name.empty() ? absl::UnavailableError("no model is loaded yet")
                      : absl::NotFoundError(absl::StrCat(
                            "model ", Quoted(name), " is not served (this server serves ",
                            absl::StrJoin(options_.models, ", "), ")"));
}

}  // namespace undriven
