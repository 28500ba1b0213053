#include "server/motion_engine.h"

#include <pthread.h>
#include <sys/random.h>

#include <algorithm>
#include <chrono>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "server/log.h"

namespace undriven {

MotionEngine::MotionEngine(ModelManager* models, const Clock* clock, ServerMetrics* metrics,
                           EngineOptions options)
    : models_(models), clock_(clock), metrics_(metrics), options_(options) {}

MotionEngine::~MotionEngine() { Stop(); }

std::string NewSessionId() {
  // 128 bits from the OS, nothing derived from earlier ids: an id says
  // nothing about any other. getrandom blocks only before the kernel's pool
  // is first initialised (early boot).
  unsigned char bytes[16];
  size_t got = 0;
  while (got < sizeof(bytes)) {
    const ssize_t n = getrandom(bytes + got, sizeof(bytes) - got, 0);
    if (n > 0) got += static_cast<size_t>(n);
  }
  static constexpr char kHex[] = "0123456789abcdef";
  std::string id(32, '0');
  for (size_t i = 0; i < sizeof(bytes); ++i) {
    id[2 * i] = kHex[bytes[i] >> 4];
    id[2 * i + 1] = kHex[bytes[i] & 15];
  }
  return id;
}

absl::StatusOr<std::shared_ptr<Session>> MotionEngine::CreateSession(SessionOptions o,
                                                                     int max_per_owner) {
  auto reject = [&](const char* reason, absl::Status s) {
    if (metrics_) metrics_->Rejected(reason).Increment();
    return s;
  };
  std::shared_ptr<const ServableModel> model = models_->Get(o.model);
  if (!model) {
    return reject("no_model", o.model.empty() ? absl::UnavailableError("no model is loaded yet")
                                              : absl::NotFoundError(absl::StrCat(
                                                    "model '", o.model, "' is not served")));
  }
  if (draining_.load()) {
    return reject("draining",
                  absl::UnavailableError("the server is draining; use another replica"));
  }
  if (o.fps != 0 && !(o.fps >= options_.min_fps && o.fps <= options_.max_fps)) {  // NaN fails
    return reject("bad_fps",
                  absl::InvalidArgumentError(absl::StrFormat("fps %g is outside [%g, %g]", o.fps,
                                                             options_.min_fps, options_.max_fps)));
  }
  if (o.clip_frames < 1 || o.clip_frames > 100000) {
    return reject("bad_clip", absl::InvalidArgumentError("clip_frames must be in [1, 100000]"));
  }
  const MotionModel& m = *model->model;
  if (o.top_k == 0) o.top_k = m.default_top_k();
  if (o.top_k < 1) return reject("bad_top_k", absl::InvalidArgumentError("top_k must be >= 1"));
  // What the request left to the model: its default source (undriven-train mode).
  const bool default_ar = m.default_source() == TokenSourceKind::kAutoregressive;
  if (o.mode_from_model) o.mode = default_ar ? SessionMode::kAutoregressive : SessionMode::kRandom;
  if (o.fallback_from_model)
    o.fallback = default_ar ? SessionMode::kAutoregressive : SessionMode::kRandom;
  o.mode_from_model = o.fallback_from_model = false;
  if (o.draw == TokenDraw::kModelDefault) {
    o.draw = m.default_source() == TokenSourceKind::kDataFrequency ? TokenDraw::kDataFrequency
                                                                   : TokenDraw::kUniform;
  }
  if (o.draw == TokenDraw::kDataFrequency && !m.Supports(TokenSourceKind::kDataFrequency)) {
    return reject("no_prior",
                  absl::FailedPreconditionError(absl::StrCat(
                      "model ", model->name, " version ", model->version,
                      " has no token frequencies for data-frequency tokens; use uniform tokens or "
                      "train a prior with 'undriven-train prior'")));
  }
  if (o.mode == SessionMode::kAutoregressive && !m.Supports(TokenSourceKind::kAutoregressive)) {
    return reject(
        "no_prior",
        absl::FailedPreconditionError(absl::StrCat(
            "model ", model->name, " version ", model->version,
            " has no token prior; use auto-random or train one with 'undriven-train prior'")));
  }
  if (o.initial_frames.size() > 0) {
    if (o.initial_frames.rows() != m.dim()) {
      return reject("bad_initial_frames",
                    absl::InvalidArgumentError(absl::StrCat("initial frames must have ", m.dim(),
                                                            " values each (the model's dim)")));
    }
    if (!o.initial_frames.allFinite()) {
      return reject("bad_initial_frames",
                    absl::InvalidArgumentError("initial frames hold non-finite values"));
    }
  }
  o.model = model->name;
  std::shared_ptr<Session> s;
  {
    absl::MutexLock l(&mu_);
    if (static_cast<int>(sessions_.size()) >= options_.max_sessions) {
      if (metrics_) metrics_->Rejected("max_sessions").Increment();
      return absl::ResourceExhaustedError(
          absl::StrCat("the server holds its maximum of ", options_.max_sessions, " sessions"));
    }
    int& owned = owner_counts_[o.owner];
    if (max_per_owner > 0 && owned >= max_per_owner) {
      if (metrics_) metrics_->Rejected("max_sessions_per_key").Increment();
      return absl::ResourceExhaustedError(
          absl::StrCat("key '", o.owner, "' holds its maximum of ", max_per_owner, " sessions"));
    }
    std::string id = NewSessionId();
    while (sessions_.count(id)) id = NewSessionId();
    s = std::make_shared<Session>(id, std::move(o), model, options_.outbox_frames, clock_->Now());
    sessions_[s->id()] = s;
    ++owned;
    ++mode_counts_[static_cast<int>(s->options().mode)];
    new_sessions_.push_back(s);
    wake_ = true;
  }
  UpdateModeGauges();
  return s;
}

std::shared_ptr<Session> MotionEngine::Find(const std::string& id) const {
  absl::MutexLock l(&mu_);
  auto it = sessions_.find(id);
  return it == sessions_.end() ? nullptr : it->second;
}

absl::StatusOr<uint64_t> MotionEngine::CloseSession(const std::string& id,
                                                    const absl::Status& status) {
  std::shared_ptr<Session> s;
  {
    absl::MutexLock l(&mu_);
    auto it = sessions_.find(id);
    if (it == sessions_.end()) return absl::NotFoundError(absl::StrCat("no session '", id, "'"));
    s = it->second;
    sessions_.erase(it);
    --mode_counts_[static_cast<int>(s->options().mode)];
    if (--owner_counts_[s->options().owner] == 0) owner_counts_.erase(s->options().owner);
  }
  s->Close(status);
  UpdateModeGauges();
  return s->frames_generated();
}

int MotionEngine::num_sessions() const {
  absl::MutexLock l(&mu_);
  return static_cast<int>(sessions_.size());
}

void MotionEngine::UpdateModeGauges() {
  if (!metrics_) return;
  int counts[3];
  {
    absl::MutexLock l(&mu_);
    std::copy(mode_counts_, mode_counts_ + 3, counts);
  }
  for (SessionMode m : {SessionMode::kRandom, SessionMode::kAutoregressive, SessionMode::kTokens}) {
    metrics_->SessionsActive(SessionModeName(m)).Set(counts[static_cast<int>(m)]);
  }
}

int MotionEngine::Tick() {
  const absl::Time now = clock_->Now();
  AdmitNewSessions();
  CollectDue(now);
  if (due_.empty()) {
    RequeuePaced(now);
    return 0;
  }
  ChooseTokens();
  const int generated = static_cast<int>(due_.size());
  // Workspaces of versions no session steps any more (hot reloads) are freed.
  if (++ticks_ % 1024 == 0) {
    for (auto it = scratch_.begin(); it != scratch_.end();) {
      it = ticks_ - it->second.last_tick > 1024 ? scratch_.erase(it) : std::next(it);
    }
  }
  for (size_t start = 0; start < due_.size();) {
    size_t end = start;
    const ServableModel* model = &due_[start]->stepping_model();
    while (end < due_.size() && &due_[end]->stepping_model() == model) ++end;
    StepBatch(start, end, now);
    start = end;
  }
  RequeuePaced(now);
  Notify();
  return generated;
}

void MotionEngine::AdmitNewSessions() {
  absl::MutexLock l(&mu_);
  for (std::shared_ptr<Session>& s : new_sessions_) {
    if (s->unpaced()) {
      unpaced_.push_back(std::move(s));
    } else {
      const absl::Time key = QueueKey(*s);
      paced_.push(Due{key, std::move(s)});
    }
  }
  new_sessions_.clear();
}

void MotionEngine::CollectDue(absl::Time now) {
  // Paced sessions from the time-ordered queue (only those due, not a scan of
  // every session), then every unpaced one with room. A full outbox marks a
  // paced session stalled (the reaper ends it after slow_client_timeout).
  using Readiness = Session::Readiness;
  due_.clear();
  held_.clear();
  while (!paced_.empty() && paced_.top().time <= now) {
    // Moving the pointer out leaves the key intact for pop()'s comparisons.
    std::shared_ptr<Session> s = std::move(const_cast<Due&>(paced_.top()).session);
    paced_.pop();
    const Readiness r = s->CheckReady(now);
    if (r == Readiness::kClosed) continue;  // dropped from the queue for good
    if (r == Readiness::kReady) due_.push_back(s);
    held_.push_back({std::move(s), r == Readiness::kFull});
  }
  for (size_t i = 0; i < unpaced_.size();) {
    const Readiness r = unpaced_[i]->CheckReady(now);
    if (r == Readiness::kClosed) {
      unpaced_[i] = std::move(unpaced_.back());
      unpaced_.pop_back();
      continue;
    }
    if (r == Readiness::kReady) due_.push_back(unpaced_[i]);
    ++i;
  }
  last_tick_unpaced_ = false;
  for (const std::shared_ptr<Session>& s : due_) last_tick_unpaced_ |= s->unpaced();
}

void MotionEngine::ChooseTokens() {
  // May move a session to a newer version at a token boundary. One model
  // lookup per model name per tick, not per frame.
  std::shared_ptr<const ServableModel> latest;
  const std::string* latest_name = nullptr;
  for (const std::shared_ptr<Session>& s : due_) {
    if (latest_name == nullptr || *latest_name != s->options().model) {
      latest = models_->Get(s->options().model);
      latest_name = &s->options().model;
    }
    s->PrepareStep(latest);
  }
  std::stable_sort(due_.begin(), due_.end(),
                   [](const std::shared_ptr<Session>& a, const std::shared_ptr<Session>& b) {
                     return &a->stepping_model() < &b->stepping_model();
                   });
}

void MotionEngine::StepBatch(size_t start, size_t end, absl::Time now) {
  const MotionModel& model = *due_[start]->stepping_model().model;
  const LowLevelPolicy* policy = model.policy().get();
  states_.clear();
  for (size_t i = start; i < end; ++i) states_.push_back(due_[i]->policy_state());
  const int B = static_cast<int>(end - start);
  Scratch& sc = scratch_[policy];
  sc.last_tick = ticks_;
  if (sc.out.rows() != model.dim() || sc.out.cols() < B) {
    sc.out.resize(model.dim(), std::max<Eigen::Index>(B, sc.out.cols()));
  }
  auto t0 = std::chrono::steady_clock::now();
  policy->Step(states_, &sc.ws, &sc.out);
  const double step_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  // Back to raw units.
  auto block = sc.out.leftCols(B);
  block.array().colwise() *= model.norm().std.array();
  block.colwise() += model.norm().mean;
  for (size_t i = start; i < end; ++i) {
    Session* s = due_[i].get();
    if (!s->unpaced() && metrics_) {
      const double late = std::max(0.0, absl::ToDoubleSeconds(now - s->DueTime()));
      metrics_->lateness().Observe(late);
      if (late > 1.0 / s->fps()) metrics_->frames_late().Increment();
    }
    if (!s->Deliver(sc.out.col(static_cast<Eigen::Index>(i - start))) && metrics_)
      metrics_->frames_reset().Increment();
  }
  if (metrics_) {
    metrics_->step_latency().Observe(step_s);
    metrics_->batch_size().Observe(B);
    metrics_->frames_generated().Increment(B);
  }
}

void MotionEngine::Notify() {
  // With a writer thread, the sinks' writes (gRPC StartWrite, a socket write
  // each) run there, overlapping the next tick's generation; without one
  // (tests ticking by hand), here.
  if (!writer_.joinable()) {
    for (const std::shared_ptr<Session>& s : due_) s->NotifySink();
    return;
  }
  absl::MutexLock l(&writer_mu_);
  for (std::shared_ptr<Session>& s : due_) to_write_.push_back(std::move(s));
}

absl::Time MotionEngine::QueueKey(const Session& s) const {
  // Made up to one tick before its time: the tick quantum makes frames a
  // little early (harmless: they carry time codes), never late.
  return s.DueTime() - options_.tick_interval;
}

void MotionEngine::RequeuePaced(absl::Time now) {
  // Sessions taken off the queue this tick go back at their next due time
  // (a full outbox: one tick interval from now, to look for room again).
  for (Held& h : held_) {
    const absl::Time due = h.full ? now + options_.tick_interval : QueueKey(*h.session);
    paced_.push(Due{due, std::move(h.session)});
  }
  held_.clear();
  next_due_ = paced_.empty() ? absl::InfiniteFuture() : paced_.top().time;
}

void MotionEngine::Reap() {
  const absl::Time now = clock_->Now();
  std::vector<std::pair<std::string, absl::Status>> to_close;
  {
    absl::MutexLock l(&mu_);
    for (const auto& [id, s] : sessions_) {
      absl::Status why;
      if (s->ShouldClose(now, options_.idle_timeout, options_.slow_client_timeout, &why)) {
        to_close.emplace_back(id, why);
      }
    }
  }
  for (const auto& [id, status] : to_close) {
    if (!status.ok()) LogInfo(absl::StrCat("closing session ", id, ": ", status.message()));
    (void)CloseSession(id, status);
  }
}

void MotionEngine::Start() {
  writer_ = std::thread([this] {
    pthread_setname_np(pthread_self(), "writer");
    writer_id_.store(std::this_thread::get_id());
    std::vector<std::shared_ptr<Session>> batch;
    for (;;) {
      {
        absl::MutexLock l(&writer_mu_);
        auto ready = [this]() ABSL_SHARED_LOCKS_REQUIRED(writer_mu_) {
          return !to_write_.empty() || writer_stop_;
        };
        writer_mu_.Await(absl::Condition(&ready));
        if (writer_stop_ && to_write_.empty()) return;
        batch.swap(to_write_);
      }
      {
        absl::MutexLock b(&write_batch_mu_);
        for (const std::shared_ptr<Session>& s : batch) s->NotifySink();
      }
      batch.clear();
    }
  });
  thread_ = std::thread([this] {
    pthread_setname_np(pthread_self(), "engine");  // visible in top -H, perf, /proc
    absl::Time last_reap = clock_->Now();
    for (;;) {
      const absl::Time tick_start = clock_->Now();
      Tick();
      absl::Time now = clock_->Now();
      if (now - last_reap > absl::Milliseconds(250)) {
        Reap();
        last_reap = now;
      }
      if (last_tick_unpaced_) continue;  // unpaced sessions run as fast as their readers
      // Sleep until the earliest paced frame is due (but at least one tick
      // interval after this tick began), or a wake-up.
      absl::Time next = std::min(now + absl::Milliseconds(50), next_due_);
      {
        absl::MutexLock l(&mu_);
        next = std::max(next, tick_start + options_.tick_interval);
        auto woken = [this]() ABSL_SHARED_LOCKS_REQUIRED(mu_) { return wake_ || stop_; };
        if (next > now) mu_.AwaitWithDeadline(absl::Condition(&woken), next);
        if (stop_) return;
        wake_ = false;
      }
    }
  });
}

void MotionEngine::AwaitWriteBatch() {
  // A completion run inline by the writer's own StartWrite must not wait for itself.
  if (std::this_thread::get_id() == writer_id_.load()) return;
  absl::MutexLock b(&write_batch_mu_);
}

void MotionEngine::Wake() {
  absl::MutexLock l(&mu_);
  wake_ = true;
}

void MotionEngine::Stop() {
  {
    absl::MutexLock l(&mu_);
    stop_ = true;
  }
  if (thread_.joinable()) thread_.join();
  {
    absl::MutexLock l(&writer_mu_);
    writer_stop_ = true;
  }
  if (writer_.joinable()) writer_.join();
}

void MotionEngine::CloseAll(const absl::Status& status) {
  std::vector<std::string> ids;
  {
    absl::MutexLock l(&mu_);
    for (const auto& [id, s] : sessions_) ids.push_back(id);
  }
  for (const std::string& id : ids) (void)CloseSession(id, status);
}

}  // namespace undriven
