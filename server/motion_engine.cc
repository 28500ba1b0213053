#include "server/motion_engine.h"

#include <pthread.h>
#include <sys/random.h>

#include <algorithm>
#include <chrono>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "server/accept_guard.h"
#include "server/auth.h"
#include "server/log.h"

namespace undriven {

// A second stepping thread: Run has it step chunks of a batch beside the
// engine thread (StepClaimed), Wait returns when it has no more to claim.
// One job at a time; nothing is allocated per job.
class MotionEngine::StepHelper {
 public:
  StepHelper() : thread_([this] { Loop(); }) {}
  ~StepHelper() {
    {
      absl::MutexLock l(&mu_);
      stop_ = true;
    }
    thread_.join();
  }
  // `first` < end: the helper steps [first, first + chunk) itself before it
  // claims any (kNoChunk: it only claims).
  void Run(MotionEngine* engine, const LowLevelPolicy* policy, size_t end, size_t chunk,
           size_t first = kNoChunk) {
    absl::MutexLock l(&mu_);
    engine_ = engine;
    policy_ = policy;
    end_ = end;
    chunk_ = chunk;
    first_ = first;
    pending_ = true;
  }
  static constexpr size_t kNoChunk = ~size_t{0};
  // The job's frames reset (not finite); *frames: the frames it stepped.
  int Wait(size_t* frames) {
    absl::MutexLock l(&mu_);
    auto done = [this]() ABSL_SHARED_LOCKS_REQUIRED(mu_) { return !pending_; };
    mu_.Await(absl::Condition(&done));
    *frames = frames_;
    return resets_;
  }

 private:
  void Loop() {
    pthread_setname_np(pthread_self(), "stepper");
    for (;;) {
      MotionEngine* engine;
      const LowLevelPolicy* policy;
      size_t end, chunk, first;
      {
        absl::MutexLock l(&mu_);
        auto work = [this]() ABSL_SHARED_LOCKS_REQUIRED(mu_) { return pending_ || stop_; };
        mu_.Await(absl::Condition(&work));
        if (stop_) return;
        engine = engine_;
        policy = policy_;
        end = end_;
        chunk = chunk_;
        first = first_;
      }
      Scratch& sc = scratch_[policy];
      sc.last_tick = ++jobs_;
      size_t frames = 0;
      int resets = 0;
      if (first < end) {
        const size_t first_end = std::min(end, first + chunk);
        resets += engine->StepRange(first, first_end, &sc);
        frames += first_end - first;
      }
      resets += engine->StepClaimed(end, chunk, &sc, &frames);
      if (jobs_ % 1024 == 0) {  // workspaces of versions no longer stepped are freed
        for (auto it = scratch_.begin(); it != scratch_.end();)
          it = jobs_ - it->second.last_tick > 1024 ? scratch_.erase(it) : std::next(it);
      }
      absl::MutexLock l(&mu_);
      resets_ = resets;
      frames_ = frames;
      pending_ = false;
    }
  }

  absl::Mutex mu_;
  MotionEngine* engine_ ABSL_GUARDED_BY(mu_) = nullptr;
  const LowLevelPolicy* policy_ ABSL_GUARDED_BY(mu_) = nullptr;
  size_t end_ ABSL_GUARDED_BY(mu_) = 0, chunk_ ABSL_GUARDED_BY(mu_) = 0;
  size_t first_ ABSL_GUARDED_BY(mu_) = kNoChunk;
  bool pending_ ABSL_GUARDED_BY(mu_) = false;
  bool stop_ ABSL_GUARDED_BY(mu_) = false;
  int resets_ ABSL_GUARDED_BY(mu_) = 0;
  size_t frames_ ABSL_GUARDED_BY(mu_) = 0;
  std::map<const LowLevelPolicy*, Scratch> scratch_;  // the helper thread's own
  uint64_t jobs_ = 0;
  std::thread thread_;  // last: it runs Loop on the members above
};

MotionEngine::MotionEngine(ModelManager* models, const Clock* clock, ServerMetrics* metrics,
                           EngineOptions options)
    : models_(models), clock_(clock), metrics_(metrics), options_(options) {
  if (options_.step_threads >= 2) helper_ = std::make_unique<StepHelper>();
}

MotionEngine::~MotionEngine() {
  Stop();
  helper_.reset();
}

// Bytes from the OS. getrandom blocks only before the kernel's pool is
// first initialised (early boot).
void OsRandom(unsigned char* bytes, size_t size) {
  size_t got = 0;
  while (got < size) {
    const ssize_t n = getrandom(bytes + got, size - got, 0);
    if (n > 0) got += static_cast<size_t>(n);
  }
}

std::string NewSessionId() {
  // 128 bits from the OS, nothing derived from earlier ids: an id says
  // nothing about any other.
  unsigned char bytes[16];
  OsRandom(bytes, sizeof(bytes));
  static constexpr char kHex[] = "0123456789abcdef";
  std::string id(32, '0');
  for (size_t i = 0; i < sizeof(bytes); ++i) {
    id[2 * i] = kHex[bytes[i] >> 4];
    id[2 * i + 1] = kHex[bytes[i] & 15];
  }
  return id;
}

absl::StatusOr<std::shared_ptr<const ServableModel>> MotionEngine::Resolve(
    SessionOptions* options) const {
  SessionOptions& o = *options;
  auto reject = [&](const char* reason, absl::Status s) {
    if (metrics_) metrics_->Rejected(reason).Increment();
    return s;
  };
  std::shared_ptr<const ServableModel> model = models_->Get(o.model);
  if (!model) {
    return reject("no_model", models_->NotServed(o.model));
  }
  if (draining_.load()) {
    return reject("draining",
                  absl::UnavailableError("the server is draining; use another replica"));
  }
  // The same checks as a request's (request_validation), for in-process callers.
  if (absl::Status s = CheckSessionNumbers(o, options_.session_limits); !s.ok())
    return reject("bad_numbers", s);
  const MotionModel& m = *model->model;
  // The model's defaults were checked when it loaded.
  if (o.top_k == 0) o.top_k = m.default_top_k();
  if (o.temperature == 0) o.temperature = m.default_temperature();
  // What the request left to the model: its default source (undriven-train
  // mode) and its way of drawing random tokens.
  o.source = ResolveTokenSource(o.source, o.draw, m.default_source());
  if (o.source == TokenSourceChoice::kDataFrequency &&
      !m.Supports(TokenSourceKind::kDataFrequency)) {
    return reject("no_prior",
                  absl::FailedPreconditionError(absl::StrCat(
                      "model ", model->name, " version ", model->version,
                      " has no token frequencies for data-frequency tokens; use uniform tokens or "
                      "train a prior with 'undriven-train prior'")));
  }
  if (o.source == TokenSourceChoice::kAutoregressive &&
      !m.Supports(TokenSourceKind::kAutoregressive)) {
    return reject(
        "no_prior",
        absl::FailedPreconditionError(absl::StrCat(
            "model ", model->name, " version ", model->version,
            " has no token prior; use auto-random or train one with 'undriven-train prior'")));
  }
  const bool clips = o.source == TokenSourceChoice::kClips;
  if (clips || !o.action.empty() || !o.style.empty()) {
    if (!m.labels()) {
      return reject("no_labels",
                    absl::FailedPreconditionError(absl::StrCat(
                        "model ", model->name, " version ", model->version,
                        " has no labelled takes for clips tokens, actions or styles; add them "
                        "with 'undriven-train labels'")));
    }
    if (absl::StatusOr<std::vector<int>> pool = m.labels()->Select(o.action, o.style); !pool.ok())
      return reject("bad_label", pool.status());
  }
  int64_t initial_token_frames = 0;
  for (size_t i = 0; i < o.initial_tokens.size(); ++i) {
    const auto& [token, frames] = o.initial_tokens[i];
    if (token < 0 || token >= m.codebook_size()) {
      return reject("bad_tokens", absl::InvalidArgumentError(
                                      absl::StrCat("initial_tokens segment ", i, ": token ", token,
                                                   " is outside [0, ", m.codebook_size(), ")")));
    }
    initial_token_frames += frames;
  }
  if (initial_token_frames > options_.max_queued_token_frames) {
    return reject("token_queue_full",
                  absl::ResourceExhaustedError(
                      absl::StrCat("initial_tokens hold ", initial_token_frames,
                                   " frames; the limit is ", options_.max_queued_token_frames)));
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
  return model;
}

absl::StatusOr<std::shared_ptr<Session>> MotionEngine::CreateSession(SessionOptions o,
                                                                     int max_per_owner) {
  absl::StatusOr<std::shared_ptr<const ServableModel>> model = Resolve(&o);
  if (!model.ok()) return model.status();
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
      return absl::ResourceExhaustedError(absl::StrCat(
          "key '", OwnerKeyId(o.owner), "' holds its maximum of ", max_per_owner, " sessions"));
    }
    std::string id = NewSessionId();
    while (sessions_.count(id)) id = NewSessionId();
    s = std::make_shared<Session>(id, std::move(o), *std::move(model), options_.outbox_frames,
                                  clock_->Now());
    sessions_[s->id()] = s;
    ++owned;
    ++mode_counts_[SessionModeIndex(s->options())];
    new_sessions_.push_back(s);
    wake_ = true;
  }
  UpdateModeGauges();
  return s;
}

uint64_t NewRandomSeed() {
  uint64_t seed = 0;
  while (seed == 0) OsRandom(reinterpret_cast<unsigned char*>(&seed), sizeof(seed));
  return seed;
}

uint64_t CharacterSeed(uint64_t crowd_seed, int index) {
  // SplitMix64 of (seed, index): neighbouring characters share nothing.
  uint64_t z = crowd_seed + 0x9E3779B97F4A7C15ull * (static_cast<uint64_t>(index) + 1);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

absl::StatusOr<std::shared_ptr<Crowd>> MotionEngine::CreateCrowd(CrowdOptions o, int max_per_owner,
                                                                 int max_characters_per_owner) {
  auto reject = [&](const char* reason, absl::Status s) {
    if (metrics_) metrics_->Rejected(reason).Increment();
    return s;
  };
  if (absl::Status s = CheckCrowdCount(o.count, options_.max_crowd_characters); !s.ok())
    return reject("bad_crowd", s);
  SessionOptions base = o.defaults;
  base.crowd_member = true;
  base.unpaced = false;
  base.frames_per_message = 1;
  const uint64_t crowd_seed = base.seed;
  absl::StatusOr<std::shared_ptr<const ServableModel>> model = Resolve(&base);
  if (!model.ok()) return model.status();
  const std::string owner = base.owner;
  {
    absl::MutexLock l(&mu_);
    if (crowd_characters_ + o.count > options_.max_crowd_characters) {
      return reject("max_crowd_characters",
                    absl::ResourceExhaustedError(absl::StrCat(
                        "the server animates ", crowd_characters_, " crowd characters; ", o.count,
                        " more would pass its maximum of ", options_.max_crowd_characters)));
    }
    if (max_per_owner > 0 && owner_counts_[owner] >= max_per_owner) {
      return reject("max_sessions_per_key",
                    absl::ResourceExhaustedError(
                        absl::StrCat("key '", OwnerKeyId(owner), "' holds its maximum of ",
                                     max_per_owner, " sessions and crowds")));
    }
    if (absl::Status st = CheckOwnerCharactersLocked(owner, o.count, max_characters_per_owner);
        !st.ok()) {
      return reject("max_crowd_characters_per_key", st);
    }
  }
  std::vector<const CrowdCharacterOptions*> own(static_cast<size_t>(o.count), nullptr);
  std::vector<bool> seen(static_cast<size_t>(o.count), false);
  for (const CrowdCharacterOptions& c : o.characters) {
    if (absl::Status s = CheckCharacterIndex(c.index, o.count, &seen); !s.ok()) {
      return reject("bad_crowd",
                    absl::Status(s.code(), absl::StrCat("character ", c.index, ": ", s.message())));
    }
    own[static_cast<size_t>(c.index)] = &c;
  }
  std::string id = NewSessionId();
  const absl::Time now = clock_->Now();
  std::vector<std::shared_ptr<Session>> members;
  members.reserve(static_cast<size_t>(o.count));
  for (int i = 0; i < o.count; ++i) {
    SessionOptions so = base;
    so.seed = CharacterSeed(crowd_seed, i);
    std::shared_ptr<const ServableModel> m = *model;
    if (const CrowdCharacterOptions* c = own[static_cast<size_t>(i)]) {
      if (c->seed != 0) so.seed = c->seed;
      so.initial_frames = c->initial_frames;
      so.first_sequence = c->first_sequence;
      if (c->has_mode) {
        // A character of its own mode: its source, or the client's tokens
        // with the crowd's fallback between them.
        if (c->client_tokens) {
          if (!so.client_tokens) so.source = o.fallback;
        } else {
          so.source = c->source;
        }
        so.client_tokens = c->client_tokens;
      }
      if (!c->action.empty() || !c->style.empty()) {
        so.action = c->action;
        so.style = c->style;
        // A labelled character plays takes of its label, as a session does.
        if (absl::Status st =
                PlayLabelsFromTakes(&so, c->has_mode, c->has_mode && !so.client_tokens);
            !st.ok()) {
          return reject("bad_crowd",
                        absl::Status(st.code(), absl::StrCat("character ", i, ": ", st.message())));
        }
      }
      // The character's own settings are checked as a session's would be.
      SessionOptions check = so;
      check.model = base.model;
      absl::StatusOr<std::shared_ptr<const ServableModel>> cm = Resolve(&check);
      if (!cm.ok()) {
        return absl::Status(cm.status().code(),
                            absl::StrCat("character ", i, ": ", cm.status().message()));
      }
      so = std::move(check);
      m = *std::move(cm);
    }
    members.push_back(
        std::make_shared<Session>(absl::StrCat(id, "/", i), std::move(so), m, 1, now));
  }
  o.defaults = base;
  // Every character's frame 0 is due when the crowd is ready, not when
  // making it began (10,000 characters take a while).
  const absl::Time ready = clock_->Now();
  auto crowd = std::make_shared<Crowd>(id, std::move(o), std::move(members),
                                       options_.crowd_ring_ticks, ready);
  for (int i = 0; i < crowd->count(); ++i) {
    crowd->member(i)->SetCrowd(crowd.get(), i);
    crowd->member(i)->RestartClock(ready);
  }
  {
    absl::MutexLock l(&mu_);
    if (crowd_characters_ + crowd->count() > options_.max_crowd_characters) {
      return reject("max_crowd_characters",
                    absl::ResourceExhaustedError("the server reached its maximum of crowd "
                                                 "characters while this crowd was made"));
    }
    if (absl::Status st =
            CheckOwnerCharactersLocked(owner, crowd->count(), max_characters_per_owner);
        !st.ok()) {
      return reject("max_crowd_characters_per_key", st);
    }
    if (crowds_.count(crowd->id()) || sessions_.count(crowd->id())) {
      return absl::InternalError("crowd id collision");  // 128 random bits: never
    }
    crowds_[crowd->id()] = crowd;
    crowd_characters_ += crowd->count();
    owner_characters_[owner] += crowd->count();
    ++owner_counts_[owner];
    new_crowds_.push_back(crowd);
    wake_ = true;
  }
  if (metrics_) metrics_->crowd_characters().Set(num_crowd_characters());
  return crowd;
}

absl::Status MotionEngine::CheckOwnerCharactersLocked(const std::string& owner, int count,
                                                      int max_per_owner) const {
  if (max_per_owner <= 0) return absl::OkStatus();
  auto it = owner_characters_.find(owner);
  const int held = it == owner_characters_.end() ? 0 : it->second;
  if (held + count <= max_per_owner) return absl::OkStatus();
  return absl::ResourceExhaustedError(absl::StrCat(
      "key '", OwnerKeyId(owner), "' animates ", held, " crowd characters; ", count,
      " more would pass its maximum of ", max_per_owner, " (--max_crowd_characters_per_key)"));
}

std::shared_ptr<Crowd> MotionEngine::FindCrowd(const std::string& id) const {
  absl::MutexLock l(&mu_);
  auto it = crowds_.find(id);
  return it == crowds_.end() ? nullptr : it->second;
}

absl::StatusOr<uint64_t> MotionEngine::CloseCrowd(const std::string& id,
                                                  const absl::Status& status) {
  std::shared_ptr<Crowd> c;
  {
    absl::MutexLock l(&mu_);
    auto it = crowds_.find(id);
    if (it == crowds_.end()) return absl::NotFoundError(absl::StrCat("no crowd '", id, "'"));
    c = it->second;
    crowds_.erase(it);
    crowd_characters_ -= c->count();
    const std::string& owner = c->options().defaults.owner;
    if (--owner_counts_[owner] == 0) owner_counts_.erase(owner);
    if ((owner_characters_[owner] -= c->count()) <= 0) owner_characters_.erase(owner);
  }
  c->Close(status);
  if (metrics_) metrics_->crowd_characters().Set(num_crowd_characters());
  return c->frames_generated();
}

int MotionEngine::num_crowd_characters() const {
  absl::MutexLock l(&mu_);
  return crowd_characters_;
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
    --mode_counts_[SessionModeIndex(s->options())];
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
  int counts[kSessionModes];
  {
    absl::MutexLock l(&mu_);
    std::copy(mode_counts_, mode_counts_ + kSessionModes, counts);
  }
  for (int m = 0; m < kSessionModes; ++m) {
    metrics_->SessionsActive(kSessionModeNames[m]).Set(counts[m]);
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
      if (ticks_ - it->second.last_tick > 1024) {
        helper_warmed_.erase(it->first);
        it = scratch_.erase(it);
      } else {
        it = std::next(it);
      }
    }
  }
  for (size_t start = 0; start < due_.size();) {
    size_t end = start;
    const ServableModel* model = &due_[start]->stepping_model();
    while (end < due_.size() && &due_[end]->stepping_model() == model) ++end;
    StepBatch(start, end, now);
    start = end;
  }
  // A crowd's next tick starts as early as this one took to make (decaying
  // slowly, at most three frame periods ahead; its ring holds more).
  const absl::Duration took = clock_->Now() - now;
  for (const DueCrowd& d : due_crowds_) {
    d.crowd->CommitTick();
    const absl::Duration cap = absl::Seconds(3.0 / d.crowd->fps());
    d.crowd->set_lead(std::min(cap, std::max(took, d.crowd->lead() * 0.9)));
    if (metrics_) {
      metrics_->lateness().Observe(d.lateness);  // once per crowd tick
      if (d.lateness > 1.0 / d.crowd->fps()) metrics_->frames_late().Increment(d.crowd->count());
    }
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
  for (std::shared_ptr<Crowd>& c : new_crowds_) {
    const absl::Time key = c->DueTime() - options_.tick_interval;
    paced_crowds_.push(DueCrowdEntry{key, std::move(c)});
  }
  new_crowds_.clear();
}

void MotionEngine::CollectDue(absl::Time now) {
  // Paced sessions from the time-ordered queue (only those due, not a scan of
  // every session), then every unpaced one with room. A full outbox marks a
  // paced session stalled (the reaper ends it after slow_client_timeout).
  using Readiness = Session::Readiness;
  due_.clear();
  held_.clear();
  due_crowds_.clear();
  held_crowds_.clear();
  // Crowds due now and, once one is, every crowd due within that one's frame
  // period: crowds made one after another each tick on their own phase, and
  // without this 100 crowds of 100 step as 100 small batches a period (one
  // thread each, under parallel_min_batch) instead of one batch of 10,000.
  // The ones pulled in are made up to a period earlier than they would be
  // on their own (their rings hold crowd_ring_ticks ticks; frames carry
  // their time codes).
  absl::Time horizon = now;
  bool coalescing = false;
  while (!paced_crowds_.empty() && paced_crowds_.top().time <= horizon) {
    std::shared_ptr<Crowd> c = std::move(const_cast<DueCrowdEntry&>(paced_crowds_.top()).crowd);
    paced_crowds_.pop();
    const Readiness r = c->CheckReady(now);
    if (r == Readiness::kClosed) continue;
    if (r == Readiness::kReady) {
      // Every character of the crowd is due now (one start time, one fps).
      due_crowds_.push_back({c, std::max(0.0, absl::ToDoubleSeconds(now - c->DueTime()))});
      for (const std::shared_ptr<Session>& s : c->members()) due_.push_back(s);
      if (!coalescing) {
        coalescing = true;
        horizon = now + absl::Seconds(1.0 / c->fps());
      }
    }
    held_crowds_.push_back({std::move(c), r == Readiness::kFull});
  }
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
  // Each version's sessions next to each other, in their order (StepBatch
  // steps a run of one version at a time). Usually there is one version per
  // model and they already are: nothing moves. Otherwise the sessions move
  // group by group through a buffer kept across ticks (std::stable_sort
  // allocated a temporary buffer every tick that sessions of two versions
  // interleaved — or that the versions' addresses were not in their order).
  due_models_.clear();
  bool grouped = true;
  for (const std::shared_ptr<Session>& s : due_) {
    const ServableModel* m = &s->stepping_model();
    if (!due_models_.empty() && due_models_.back() == m) continue;
    if (std::find(due_models_.begin(), due_models_.end(), m) != due_models_.end()) {
      grouped = false;
    } else {
      due_models_.push_back(m);
    }
  }
  if (grouped) return;
  regrouped_.clear();
  for (const ServableModel* m : due_models_) {
    for (std::shared_ptr<Session>& s : due_)
      if (s != nullptr && &s->stepping_model() == m) regrouped_.push_back(std::move(s));
  }
  due_.swap(regrouped_);
}

void MotionEngine::StepBatch(size_t start, size_t end, absl::Time now) {
  const MotionModel& model = *due_[start]->stepping_model().model;
  const LowLevelPolicy* policy = model.policy().get();
  const int B = static_cast<int>(end - start);
  if (metrics_) {
    for (size_t i = start; i < end; ++i) {
      const Session* s = due_[i].get();
      if (s->unpaced() || s->crowd() != nullptr) continue;  // crowds: once per tick, in Tick
      const double late = std::max(0.0, absl::ToDoubleSeconds(now - s->DueTime()));
      metrics_->lateness().Observe(late);
      if (late > 1.0 / s->fps()) metrics_->frames_late().Increment();
    }
  }
  auto t0 = std::chrono::steady_clock::now();
  int resets = 0;
  size_t helper_frames = 0;
  if (helper_ != nullptr && B >= options_.parallel_min_batch) {
    // Both threads claim chunks until the batch is done (not a half each: a
    // thread whose core is busy with other work would leave the other idle
    // at the end, waiting). At least 8 chunks, of at most the policy's chunk.
    const size_t chunk = std::min(LowLevelPolicy::kStepChunk, static_cast<size_t>(B + 7) / 8);
    // A policy's first parallel batch: the helper steps its first chunk and
    // this thread the second before either claims more, so that both
    // threads' workspaces for it are sized from then on — however the
    // threads are scheduled, no later tick allocates for it (the helper
    // could otherwise go many ticks without claiming a chunk of it).
    const bool warm_up = helper_warmed_.insert(policy).second;
    const size_t own_first = start + chunk;
    next_chunk_.store(warm_up ? std::min(end, start + 2 * chunk) : start,
                      std::memory_order_relaxed);
    helper_->Run(this, policy, end, chunk, warm_up ? start : StepHelper::kNoChunk);
    size_t own_frames = 0;  // the rest of the batch; only the helper's are counted
    if (warm_up && own_first < end)
      resets += StepRange(own_first, std::min(end, own_first + chunk), &scratch_[policy]);
    resets += StepClaimed(end, chunk, &scratch_[policy], &own_frames);
    resets += helper_->Wait(&helper_frames);
  } else {
    resets += StepRange(start, end, &scratch_[policy]);
  }
  const double step_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  scratch_[policy].last_tick = ticks_;
  if (metrics_) {
    if (resets > 0) metrics_->frames_reset().Increment(resets);
    metrics_->step_latency().Observe(step_s);
    metrics_->batch_size().Observe(B);
    metrics_->frames_generated().Increment(B);
    if (helper_frames > 0) metrics_->helper_frames().Increment(static_cast<double>(helper_frames));
  }
}

int MotionEngine::StepClaimed(size_t end, size_t chunk, Scratch* sc, size_t* frames) {
  int resets = 0;
  for (;;) {
    const size_t c0 = next_chunk_.fetch_add(chunk, std::memory_order_relaxed);
    if (c0 >= end) return resets;
    const size_t c1 = std::min(end, c0 + chunk);
    resets += StepRange(c0, c1, sc);
    *frames += c1 - c0;
  }
}

int MotionEngine::StepRange(size_t start, size_t end, Scratch* sc) {
  // The engine's frame pipeline (engine/model/motion_stream.h), in the
  // policy's chunks so that a chunk's frames are still in cache when they
  // are delivered.
  const MotionModel& model = *due_[start]->stepping_model().model;
  return StepStreams(
      model, end - start, [&](size_t i) { return due_[start + i]->stream(); }, &sc->step,
      [&](size_t i, Eigen::Ref<const Eigen::VectorXf> frame, bool good) {
        due_[start + i]->Deliver(frame, good);
      });
}

void MotionEngine::Notify() {
  // With a writer thread, the sinks' writes (gRPC StartWrite, a socket write
  // each) run there, overlapping the next tick's generation; without one
  // (tests ticking by hand), here.
  if (!writer_.joinable()) {
    for (const std::shared_ptr<Session>& s : due_)
      if (s->crowd() == nullptr) s->NotifySink();
    for (const DueCrowd& d : due_crowds_) d.crowd->NotifySink();
    return;
  }
  absl::MutexLock l(&writer_mu_);
  for (std::shared_ptr<Session>& s : due_)
    if (s->crowd() == nullptr) to_write_.push_back(std::move(s));
  for (DueCrowd& d : due_crowds_) to_write_crowds_.push_back(std::move(d.crowd));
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
  for (HeldCrowd& h : held_crowds_) {
    const absl::Time due = h.full ? now + options_.tick_interval
                                  : h.crowd->DueTime() - options_.tick_interval - h.crowd->lead();
    paced_crowds_.push(DueCrowdEntry{due, std::move(h.crowd)});
  }
  held_crowds_.clear();
  next_due_ = paced_.empty() ? absl::InfiniteFuture() : paced_.top().time;
  if (!paced_crowds_.empty()) next_due_ = std::min(next_due_, paced_crowds_.top().time);
}

void MotionEngine::Reap() {
  const absl::Time now = clock_->Now();
  if (metrics_) metrics_->SyncConnectionsRefused(ConnectionsRefusedNearFdLimit());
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
  to_close.clear();
  {
    absl::MutexLock l(&mu_);
    for (const auto& [id, c] : crowds_) {
      absl::Status why;
      if (c->ShouldClose(now, options_.idle_timeout, options_.slow_client_timeout, &why)) {
        to_close.emplace_back(id, why);
      }
    }
  }
  for (const auto& [id, status] : to_close) {
    if (!status.ok()) LogInfo(absl::StrCat("closing crowd ", id, ": ", status.message()));
    (void)CloseCrowd(id, status);
  }
}

void MotionEngine::Start() {
  writer_ = std::thread([this] {
    pthread_setname_np(pthread_self(), "writer");
    writer_id_.store(std::this_thread::get_id());
    std::vector<std::shared_ptr<Session>> batch;
    std::vector<std::shared_ptr<Crowd>> crowds;
    for (;;) {
      {
        absl::MutexLock l(&writer_mu_);
        auto ready = [this]() ABSL_SHARED_LOCKS_REQUIRED(writer_mu_) {
          return !to_write_.empty() || !to_write_crowds_.empty() || writer_stop_;
        };
        writer_mu_.Await(absl::Condition(&ready));
        if (writer_stop_ && to_write_.empty() && to_write_crowds_.empty()) return;
        batch.swap(to_write_);
        crowds.swap(to_write_crowds_);
      }
      {
        absl::MutexLock b(&write_batch_mu_);
        for (const std::shared_ptr<Session>& s : batch) s->NotifySink();
        for (const std::shared_ptr<Crowd>& c : crowds) c->NotifySink();
      }
      batch.clear();
      crowds.clear();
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

int MotionEngine::CloseOwnedExcept(const std::set<std::string>& owners,
                                   const absl::Status& status) {
  std::vector<std::string> ids, crowd_ids;
  {
    absl::MutexLock l(&mu_);
    for (const auto& [id, s] : sessions_) {
      if (!s->options().owner.empty() && !owners.count(s->options().owner)) ids.push_back(id);
    }
    for (const auto& [id, c] : crowds_) {
      const std::string& owner = c->options().defaults.owner;
      if (!owner.empty() && !owners.count(owner)) crowd_ids.push_back(id);
    }
  }
  for (const std::string& id : ids) (void)CloseSession(id, status);
  for (const std::string& id : crowd_ids) (void)CloseCrowd(id, status);
  return static_cast<int>(ids.size() + crowd_ids.size());
}

void MotionEngine::CloseAll(const absl::Status& status) {
  std::vector<std::string> ids, crowd_ids;
  {
    absl::MutexLock l(&mu_);
    for (const auto& [id, s] : sessions_) ids.push_back(id);
    for (const auto& [id, c] : crowds_) crowd_ids.push_back(id);
  }
  for (const std::string& id : ids) (void)CloseSession(id, status);
  for (const std::string& id : crowd_ids) (void)CloseCrowd(id, status);
}

}  // namespace undriven
