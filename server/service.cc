#include "server/service.h"

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "engine/model/token_catalogue.h"
#include "server/log.h"

namespace undriven {

using undriven::v1::FrameStreamMessage;

grpc::Status ToGrpc(const absl::Status& s) {
  if (s.ok()) return grpc::Status::OK;
  return grpc::Status(static_cast<grpc::StatusCode>(s.code()), std::string(s.message()));
}

namespace {

// What a session's and a crowd's streams share: the header first, then the
// entity's messages as the engine makes them (one write in flight), then a
// StreamStatus, then Finish; the final-write watch once the entity is
// closed; cancellation. Reactor state is guarded by the entity's mutex
// (Session or Crowd), which the engine holds when it tells the sink frames
// are ready. Subclasses say how to attach, what the header is, what the
// next message is, and when a finished write should wake the engine.
// The one request message of a key-first call (KeyFirstService), after the
// key: `ok` false (the client sent none) is INVALID_ARGUMENT, a message over
// the method's limit RESOURCE_EXHAUSTED before it is parsed, one that does
// not parse INVALID_ARGUMENT.
template <typename Req>
grpc::Status ParseRequest(const MotionServiceImpl& service, const KeyFirstService::Method& m,
                          bool ok, grpc::ByteBuffer* in, Req* req) {
  if (!ok) {
    service.Reject("bad_request");
    return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                        absl::StrCat("a ", m.name, " call without a request message"));
  }
  if (in->Length() > m.max_bytes) {
    service.Reject("request_too_large");
    return grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED,
                        absl::StrCat("a ", m.name, " request of ", in->Length(),
                                     " bytes; the limit is ", m.max_bytes));
  }
  if (!grpc::SerializationTraits<Req>::Deserialize(in, req).ok()) {
    service.Reject("bad_request");
    return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                        absl::StrCat("a ", m.name, " request that does not parse"));
  }
  return grpc::Status::OK;
}

// Bytes of a KeyFirstService's budget a call holds while it reads its
// request: taken before the read, given back by Release or at destruction.
class BudgetHold {
 public:
  BudgetHold() = default;
  BudgetHold(const BudgetHold&) = delete;
  BudgetHold& operator=(const BudgetHold&) = delete;
  ~BudgetHold() { Release(); }

  // OK, or RESOURCE_EXHAUSTED naming what is in use (and counted).
  grpc::Status Take(KeyFirstService* service, const MotionServiceImpl& motion,
                    const KeyFirstService::Method& m) {
    const int64_t need = static_cast<int64_t>(m.max_bytes);
    if (!service->Take(need)) {
      motion.Reject("memory_quota");
      return grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED,
                          absl::StrCat("the server is reading ", service->budget_in_use(),
                                       " bytes of requests; its --memory_quota_mb allows no ",
                                       m.name, " (up to ", need, " bytes) more now: retry"));
    }
    service_ = service;
    bytes_ = need;
    return grpc::Status::OK;
  }
  void Release() {
    if (service_ != nullptr) service_->Give(bytes_);
    service_ = nullptr;
  }

 private:
  KeyFirstService* service_ = nullptr;
  int64_t bytes_ = 0;
};

template <typename Reactor, typename Entity, typename Msg>
class EntityStream : public Reactor {
 protected:
  EntityStream(MotionServiceImpl* service, grpc::CallbackServerContext* ctx)
      : service_(service), watch_(std::make_shared<FinalWriteWatch>(ctx)) {
    if (service_->metrics()) service_->metrics()->streams_open().Increment();
  }
  ~EntityStream() override {
    watch_->Done();
    if (service_->metrics()) service_->metrics()->streams_open().Decrement();
  }

  // Attaches this stream's sink to entity_ (false: it cannot be streamed).
  virtual bool AttachToEntity() = 0;
  virtual void SetHeader(Msg* msg) = 0;
  virtual std::string CannotAttach() = 0;
  // The next message into msg_ and StartWrite, if one is ready. REQUIRES:
  // entity lock held.
  virtual void WriteNextLocked() = 0;
  // Whether the write just done made room the engine may be waiting for
  // (and resets what says so). REQUIRES: entity lock held.
  virtual bool TakeWakeLocked() = 0;

  // Starts streaming `entity`: attaches, then writes the header. An entity
  // that cannot be attached ends the call with no header sent.
  void Begin(std::shared_ptr<Entity> entity) {
    {
      absl::MutexLock l(&stream_mu_);
      entity_ = std::move(entity);
    }
    {
      absl::MutexLock l(&entity_->mu());
      in_flight_ = true;  // the header goes first: no other write before it
    }
    if (!AttachToEntity()) {
      absl::MutexLock l(&entity_->mu());
      FinishLocked(grpc::Status(grpc::StatusCode::FAILED_PRECONDITION, CannotAttach()));
      return;
    }
    absl::MutexLock l(&entity_->mu());
    if (finished_) return;  // cancelled meanwhile
    msg_.Clear();
    SetHeader(&msg_);
    Count();
    StartWriteMsg();
  }

  // The entity, from callbacks that may run on any thread (OnCancel can
  // race a reactor's own OnReadDone, which sets it).
  std::shared_ptr<Entity> entity() {
    absl::MutexLock l(&stream_mu_);
    return entity_;
  }

  // The sink's "frames ready" callback. Once the entity is closed, what is
  // left (frames, the StreamStatus) must reach the client within the
  // final-write timeout, or the call is cancelled: a client that stopped
  // reading must not hold it open forever.
  void ReadyLocked() ABSL_NO_THREAD_SAFETY_ANALYSIS {
    if (!watching_ && entity_->ClosedLocked()) {
      watching_ = true;
      service_->WatchFinalWrite(watch_);
    }
    if (!in_flight_) WriteNextLocked();
  }

  void OnWriteDone(bool ok) override {
    std::shared_ptr<Entity> e = entity();
    if (!e) return;
    service_->engine()->AwaitWriteBatch();  // see there: one wake-up per batch, not per write
    bool wake;
    {
      absl::MutexLock l(&e->mu());
      wake = TakeWakeLocked();
      in_flight_ = false;
      if (!ok) {
        FinishLocked(
            grpc::Status(grpc::StatusCode::UNAVAILABLE, "stream write failed (client gone)"));
      } else if (status_sent_) {
        FinishLocked(grpc::Status::OK);  // the StreamStatus carried the entity's outcome
      } else {
        WriteNextLocked();
      }
    }
    if (wake) service_->engine()->Wake();
  }

  void OnCancel() override {
    std::shared_ptr<Entity> e = entity();
    if (!e) return;
    absl::MutexLock l(&e->mu());
    FinishLocked(grpc::Status::CANCELLED);
  }

  // The StreamStatus of a drained entity as the next message.
  void SetStatusLocked(const absl::Status& st, uint64_t frames_sent) {
    msg_.Clear();
    auto* s = msg_.mutable_status();
    s->set_code(static_cast<int>(st.code()));
    s->set_message(std::string(st.message()));
    s->set_frames_sent(frames_sent);
    status_sent_ = true;
  }

  void StartWriteLocked() {
    in_flight_ = true;
    Count();
    StartWriteMsg();
  }

  // Writes msg_: as it is, or for a generic reactor (KeyFirstService's)
  // serialised into wire_ (one write in flight: wire_ is free).
  void StartWriteMsg() {
    if constexpr (std::is_same_v<Reactor, grpc::ServerGenericBidiReactor>) {
      bool own = false;
      wire_.Clear();
      if (grpc::Status st = grpc::SerializationTraits<Msg>::Serialize(msg_, &wire_, &own);
          !st.ok()) {
        finished_ = true;
        this->Finish(st);
        return;
      }
      this->StartWrite(&wire_);
    } else {
      this->StartWrite(&msg_);
    }
  }

  void FinishLocked(const grpc::Status& s) {
    if (finished_) return;
    finished_ = true;
    this->Finish(s);
  }

  void Count() {
    if (service_->metrics())
      service_->metrics()->bytes_sent().Increment(static_cast<double>(msg_.ByteSizeLong()));
  }

  MotionServiceImpl* service_;
  std::shared_ptr<FinalWriteWatch> watch_;
  absl::Mutex stream_mu_;  // guards the pointer entity_ (set once, by Begin)
  std::shared_ptr<Entity> entity_;
  Msg msg_;
  grpc::ByteBuffer wire_;  // msg_ serialised, for a generic reactor
  bool in_flight_ = false, status_sent_ = false, finished_ = false;
  bool watching_ = false;  // the final-write watch is set
};

// Sends a session's frames (header, FrameChunks, StreamStatus). Works for
// the server-streaming and the bidirectional reactor.
template <typename Reactor>
class FrameStream : public EntityStream<Reactor, Session, FrameStreamMessage>, public FrameSink {
  using Base = EntityStream<Reactor, Session, FrameStreamMessage>;

 protected:
  using Base::Base;
  using Base::entity_;
  using Base::msg_;

  std::shared_ptr<Session> session() { return this->entity(); }

  bool AttachToEntity() override { return entity_->Attach(this, this->service_->clock()->Now()); }
  void SetHeader(FrameStreamMessage* m) override { *m->mutable_header() = entity_->header(); }
  std::string CannotAttach() override {
    return absl::StrCat("session ", entity_->id(), " already has a subscriber or is closed");
  }

  void OnSessionReady(Session*) override { this->ReadyLocked(); }
  void OnReplaced(Session*) override ABSL_NO_THREAD_SAFETY_ANALYSIS {
    this->FinishLocked(
        grpc::Status(grpc::StatusCode::ABORTED, "another subscriber took this session over"));
  }

  bool TakeWakeLocked() override ABSL_NO_THREAD_SAFETY_ANALYSIS {
    // The engine waits for room only in a full outbox (paced) or for any
    // room (unpaced); waking it after every write would make it rescan all
    // sessions once per frame sent.
    const bool wake = entity_->options().unpaced || room_made_;
    room_made_ = false;
    return wake;
  }

  void WriteNextLocked() override ABSL_NO_THREAD_SAFETY_ANALYSIS {
    if (this->finished_ || this->in_flight_ || this->status_sent_) return;
    if (entity_->HasFramesLocked()) {
      if (!entity_->ReadyToSendLocked()) return;  // a group of frames is still filling
      room_made_ |= entity_->OutboxFullLocked();
      // The chunk is reused from write to write, its repeated fields keeping
      // their capacity: no allocation per frame (msg_.Clear() would free it).
      if (!msg_.has_chunk()) msg_.Clear();
      undriven::v1::FrameChunk* chunk = msg_.mutable_chunk();
      chunk->Clear();
      entity_->TakeFramesLocked(MotionServiceImpl::kMaxChunkFrames, chunk);
    } else {
      absl::Status st;
      if (!entity_->DrainedLocked(&st)) return;  // nothing to send yet
      this->SetStatusLocked(st, entity_->frames_sent_locked());
    }
    this->StartWriteLocked();
  }

  bool room_made_ = false;  // frames were taken from a full outbox
};

// Subscribe, served key first (KeyFirstService): the key at call start, then
// the request is read and the session streamed.
class SubscribeReactor : public FrameStream<grpc::ServerGenericBidiReactor> {
 public:
  SubscribeReactor(MotionServiceImpl* service, grpc::GenericCallbackServerContext* ctx,
                   const KeyFirstService::Method* method, KeyFirstService* budget)
      : FrameStream(service, ctx), method_(method), who_(service->Authenticate(ctx)) {
    grpc::Status st = who_.ok() ? hold_.Take(budget, *service, *method) : ToGrpc(who_.status());
    if (!st.ok()) {
      finished_ = true;
      Finish(st);
      return;
    }
    StartRead(&in_);
  }
  void OnReadDone(bool ok) override {
    undriven::v1::SubscribeRequest req;
    grpc::Status st = ParseRequest(*service_, *method_, ok, &in_, &req);
    hold_.Release();  // read and parsed
    absl::StatusOr<std::shared_ptr<Session>> s =
        st.ok() ? service_->FindOwned(req.session_id(), *who_)
                : absl::Status(static_cast<absl::StatusCode>(st.error_code()), st.error_message());
    if (!s.ok()) {
      finished_ = true;
      Finish(ToGrpc(s.status()));
      return;
    }
    Begin(*std::move(s));
  }
  void OnDone() override {
    if (std::shared_ptr<Session> s = session()) s->Detach(this, service_->clock()->Now());
    delete this;
  }

 private:
  const KeyFirstService::Method* const method_;
  const absl::StatusOr<Principal> who_;
  BudgetHold hold_;  // while the request is read
  grpc::ByteBuffer in_;
};

class DriveReactor
    : public FrameStream<grpc::ServerBidiReactor<undriven::v1::DriveRequest, FrameStreamMessage>> {
 public:
  DriveReactor(MotionServiceImpl* service, grpc::CallbackServerContext* ctx)
      : FrameStream(service, ctx), who_(service->Authenticate(ctx)) {
    if (!who_.ok()) {
      FinishNoSession(ToGrpc(who_.status()));
      return;
    }
    StartRead(&req_);
  }

  void OnReadDone(bool ok) override {
    std::shared_ptr<Session> s = session();
    if (!ok) {
      // Client closed its side: end the session, flush, send the status.
      if (s) {
        (void)service_->engine()->CloseSession(s->id());
      } else {
        FinishNoSession(
            grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, "drive stream ended before 'create'"));
      }
      return;
    }
    if (!s) {
      if (!req_.has_create()) {
        FinishNoSession(grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                                     "the first drive message must carry 'create'"));
        return;
      }
      absl::StatusOr<std::shared_ptr<Session>> created = service_->Create(req_.create(), *who_);
      if (!created.ok()) {
        FinishNoSession(ToGrpc(created.status()));
        return;
      }
      s = *created;
      Begin(*std::move(created));
    }
    if (req_.has_push()) {
      undriven::v1::PushTokensRequest push = req_.push();
      push.set_session_id(s->id());
      int64_t queued;
      absl::Status st = service_->Push(push, *who_, &queued);
      if (!st.ok()) {
        // A bad push ends the drive: the status names the problem.
        (void)service_->engine()->CloseSession(s->id(), st);
        return;
      }
    }
    StartRead(&req_);
  }

  void OnDone() override {
    if (std::shared_ptr<Session> s = session()) {
      s->Detach(this, service_->clock()->Now());
      (void)service_->engine()->CloseSession(s->id(), absl::CancelledError("drive stream ended"));
    }
    delete this;
  }

 private:
  void FinishNoSession(const grpc::Status& s) {
    if (finished_) return;
    finished_ = true;
    Finish(s);
  }
  const absl::StatusOr<Principal> who_;
  undriven::v1::DriveRequest req_;
};

// A subscriber's named characters (SubscribeCrowdRequest.character_indices)
// into `set`: strictly ascending, inside a crowd of `count`, not mixed with
// a range.
absl::Status CheckCharacterSet(const undriven::v1::SubscribeCrowdRequest& req, int count,
                               std::vector<int>* set) {
  if (req.first_character() != 0 || req.characters() != 0) {
    return absl::InvalidArgumentError(
        "character_indices and a range (first_character, characters) are exclusive");
  }
  set->reserve(static_cast<size_t>(req.character_indices_size()));
  for (int k = 0; k < req.character_indices_size(); ++k) {
    const uint32_t i = req.character_indices(k);
    if (i >= static_cast<uint32_t>(count)) {
      return absl::InvalidArgumentError(absl::StrCat("character_indices[", k, "] = ", i,
                                                     " is past the crowd's ", count,
                                                     " characters (0..", count - 1, ")"));
    }
    if (!set->empty() && static_cast<int>(i) <= set->back()) {
      return absl::InvalidArgumentError(
          absl::StrCat("character_indices[", k, "] = ", i, " after ", set->back(),
                       ": the indices must be strictly ascending (each character once)"));
    }
    set->push_back(static_cast<int>(i));
  }
  return absl::OkStatus();
}

// Sends a crowd's ticks: the header, CrowdFrames as the engine commits
// ticks, then a StreamStatus.
// SubscribeCrowd, served key first (KeyFirstService) like Subscribe.
class CrowdStream
    : public EntityStream<grpc::ServerGenericBidiReactor, Crowd, undriven::v1::CrowdStreamMessage>,
      public CrowdSink {
 public:
  CrowdStream(MotionServiceImpl* service, grpc::GenericCallbackServerContext* ctx,
              const KeyFirstService::Method* method, KeyFirstService* budget)
      : EntityStream(service, ctx), method_(method), who_(service->Authenticate(ctx)) {
    grpc::Status st = who_.ok() ? hold_.Take(budget, *service, *method) : ToGrpc(who_.status());
    if (!st.ok()) {
      finished_ = true;
      Finish(st);
      return;
    }
    StartRead(&in_);
  }

  void OnReadDone(bool ok) override {
    undriven::v1::SubscribeCrowdRequest req;
    grpc::Status parsed = ParseRequest(*service_, *method_, ok, &in_, &req);
    in_.Clear();
    hold_.Release();  // read and parsed
    absl::StatusOr<std::shared_ptr<Crowd>> c =
        parsed.ok() ? service_->FindOwnedCrowd(req.crowd_id(), *who_)
                    : absl::Status(static_cast<absl::StatusCode>(parsed.error_code()),
                                   parsed.error_message());
    if (c.ok()) {
      // The characters to stream, inside the crowd (checked before
      // attaching: a bad range leaves the current subscriber as it is).
      const uint64_t count = static_cast<uint64_t>((*c)->count());
      const uint64_t first = req.first_character();
      const uint64_t n = req.characters() == 0 && first < count ? count - first : req.characters();
      if (req.character_indices_size() > 0) {
        if (absl::Status st = CheckCharacterSet(req, static_cast<int>(count), &set_); !st.ok()) {
          c = st;
        }
      } else if (first >= count) {
        c = absl::InvalidArgumentError(absl::StrCat("first_character ", first,
                                                    " is past the crowd's ", count,
                                                    " characters (0..", count - 1, ")"));
      } else if (first + n > count) {
        c = absl::InvalidArgumentError(absl::StrCat("first_character + characters = ", first + n,
                                                    " is past the crowd's ", count, " characters"));
      }
      first_ = static_cast<int>(first);
      end_ = static_cast<int>(first + n);
    }
    if (!c.ok()) {
      finished_ = true;
      Finish(ToGrpc(c.status()));
      return;
    }
    Begin(*std::move(c));
  }

  void OnCrowdReady(Crowd*) override { ReadyLocked(); }
  void OnReplaced(Crowd*) override ABSL_NO_THREAD_SAFETY_ANALYSIS {
    FinishLocked(
        grpc::Status(grpc::StatusCode::ABORTED, "another subscriber took this crowd over"));
  }

  void OnDone() override {
    if (std::shared_ptr<Crowd> c = entity()) c->Detach(this, service_->clock()->Now());
    delete this;
  }

 private:
  bool AttachToEntity() override {
    return entity_->Attach(this, service_->clock()->Now(), first_, end_, std::move(set_));
  }
  void SetHeader(undriven::v1::CrowdStreamMessage* m) override {
    *m->mutable_header() = entity_->header();
  }
  std::string CannotAttach() override {
    return absl::StrCat("crowd ", entity_->id(), " is closed");
  }
  bool TakeWakeLocked() override {
    const bool wake = room_made_;  // a block of the ring is free
    room_made_ = false;
    return wake;
  }

  void WriteNextLocked() override ABSL_NO_THREAD_SAFETY_ANALYSIS {
    if (finished_ || in_flight_ || status_sent_) return;
    if (entity_->HasFramesLocked()) {
      // Reused from write to write: the repeated fields keep their capacity.
      if (!msg_.has_frames()) msg_.Clear();
      undriven::v1::CrowdFrames* f = msg_.mutable_frames();
      f->Clear();
      room_made_ |= entity_->TakeLocked(f);
    } else {
      absl::Status st;
      if (!entity_->DrainedLocked(&st)) return;
      SetStatusLocked(st, entity_->frames_sent_locked());
    }
    StartWriteLocked();
  }

  const KeyFirstService::Method* const method_;
  const absl::StatusOr<Principal> who_;
  BudgetHold hold_;  // while the request is read
  grpc::ByteBuffer in_;
  bool room_made_ = false;
  int first_ = 0, end_ = 0;  // the characters streamed
  std::vector<int> set_;     // or these (SubscribeCrowdRequest.character_indices)
};

absl::StatusOr<Principal> AuthenticateCall(const Authenticator* auth,
                                           const grpc::CallbackServerContext* ctx);

grpc::ServerUnaryReactor* Respond(grpc::CallbackServerContext* ctx, const grpc::Status& s) {
  grpc::ServerUnaryReactor* r = ctx->DefaultReactor();
  r->Finish(s);
  return r;
}

}  // namespace

void FinalWriteWatch::Done() {
  absl::MutexLock l(&mu_);
  ctx_ = nullptr;
}

bool FinalWriteWatch::CancelIfOverdue(absl::Time now) {
  absl::MutexLock l(&mu_);
  if (ctx_ == nullptr) return true;
  if (now < deadline_) return false;
  ctx_->TryCancel();
  ctx_ = nullptr;
  cancelled_ = true;
  return true;
}

void MotionServiceImpl::WatchFinalWrite(std::shared_ptr<FinalWriteWatch> watch) {
  watch->SetDeadline(absl::Now() + options_.final_write_timeout);
  absl::MutexLock l(&watch_mu_);
  watched_.push_back(std::move(watch));
}

void MotionServiceImpl::WatchLoop() {
  absl::MutexLock l(&watch_mu_);
  auto stopping = [this]() ABSL_SHARED_LOCKS_REQUIRED(watch_mu_) { return watch_stop_; };
  while (!watch_mu_.AwaitWithTimeout(absl::Condition(&stopping), absl::Milliseconds(250))) {
    const absl::Time now = absl::Now();
    for (size_t i = 0; i < watched_.size();) {
      if (watched_[i]->CancelIfOverdue(now)) {
        if (metrics_ && watched_[i]->cancelled())
          metrics_->Rejected("final_write_timeout").Increment();
        watched_[i] = std::move(watched_.back());
        watched_.pop_back();
      } else {
        ++i;
      }
    }
  }
}

MotionServiceImpl::~MotionServiceImpl() {
  {
    absl::MutexLock l(&watch_mu_);
    watch_stop_ = true;
  }
  watcher_.join();
}

bool CreateRateLimiter::Allow(const std::string& key, absl::Time now) {
  if (rate_ <= 0) return true;
  absl::MutexLock l(&mu_);
  auto [it, fresh] = buckets_.try_emplace(key, Bucket{burst_, now});
  Bucket& b = it->second;
  if (!fresh) b.tokens = std::min(burst_, b.tokens + rate_ * absl::ToDoubleSeconds(now - b.last));
  b.last = now;
  if (b.tokens < 1) return false;
  b.tokens -= 1;
  return true;
}

MotionServiceImpl::MotionServiceImpl(MotionEngine* engine, ModelManager* models,
                                     ServerMetrics* metrics, const Clock* clock,
                                     const Authenticator* auth, ServiceOptions options)
    : engine_(engine),
      models_(models),
      metrics_(metrics),
      clock_(clock),
      auth_(auth),
      options_(options),
      rate_(options.create_rate_per_key,
            std::max(1.0, options.create_burst_per_key > 0 ? options.create_burst_per_key
                                                           : 2 * options.create_rate_per_key)),
      watcher_([this] { WatchLoop(); }) {}

void MotionServiceImpl::Reject(const char* reason) const {
  if (metrics_) metrics_->Rejected(reason).Increment();
}

namespace {

absl::StatusOr<Principal> AuthenticateCall(const Authenticator* auth,
                                           const grpc::CallbackServerContext* ctx) {
  if (auth == nullptr || !auth->enabled()) return Principal{};
  const auto& md = ctx->client_metadata();
  auto it = md.find("authorization");
  if (it == md.end()) return auth->Authenticate("");
  return auth->Authenticate(absl::string_view(it->second.data(), it->second.size()));
}

}  // namespace

absl::StatusOr<Principal> MotionServiceImpl::Authenticate(
    const grpc::CallbackServerContext* ctx) const {
  absl::StatusOr<Principal> who = AuthenticateCall(auth_, ctx);
  if (!who.ok()) Reject("unauthenticated");
  return who;
}

absl::StatusOr<std::shared_ptr<Session>> MotionServiceImpl::FindOwned(const std::string& id,
                                                                      const Principal& who) {
  absl::Status st = CheckSessionId(id, options_.limits);
  std::shared_ptr<Session> s = st.ok() ? engine_->Find(id) : nullptr;
  // Another key's session is reported exactly as an unknown one.
  if (!s || s->options().owner != who.owner) {
    Reject("unknown_session");
    return absl::NotFoundError(absl::StrCat("no session ", Quoted(id)));
  }
  return s;
}

absl::StatusOr<std::shared_ptr<Session>> MotionServiceImpl::Create(
    const undriven::v1::CreateSessionRequest& req, const Principal& who) {
  std::shared_ptr<const ServableModel> model = models_->Get(req.model());
  ModelShape shape;
  if (model) shape = ModelShape{model->model->dim(), model->model->window()};
  absl::StatusOr<SessionOptions> o = ToSessionOptions(req, shape, options_.limits);
  if (!o.ok()) {
    Reject("bad_request");
    return o.status();
  }
  if (auth_ != nullptr && auth_->enabled() && !rate_.Allow(who.key_id, clock_->Now())) {
    Reject("rate_limited");
    return absl::ResourceExhaustedError(absl::StrCat("key '", who.key_id,
                                                     "' creates sessions faster than ",
                                                     options_.create_rate_per_key, " a second"));
  }
  o->owner = who.owner;
  if (o->seed == 0) o->seed = NewRandomSeed();  // returned in the header
  const int per_key = auth_ != nullptr && auth_->enabled() ? options_.max_sessions_per_key : 0;
  return engine_->CreateSession(*std::move(o), per_key);
}

absl::Status MotionServiceImpl::Push(const undriven::v1::PushTokensRequest& req,
                                     const Principal& who, int64_t* queued) {
  absl::StatusOr<std::shared_ptr<Session>> s = FindOwned(req.session_id(), who);
  if (!s.ok()) return s.status();
  absl::StatusOr<std::vector<std::pair<int, int>>> segs = ToSegments(req, options_.limits);
  absl::Status st =
      segs.ok() ? (*s)->PushTokens(*segs, req.replace(), engine_->max_queued_token_frames(), queued)
                : segs.status();
  if (!st.ok()) {
    Reject(st.code() == absl::StatusCode::kResourceExhausted ? "token_queue_full" : "bad_tokens");
  }
  return st;
}

grpc::Status MotionServiceImpl::DoCreateSession(grpc::CallbackServerContext* ctx,
                                                const undriven::v1::CreateSessionRequest* req,
                                                undriven::v1::CreateSessionResponse* resp) {
  // KeyFirstService finishes the call: here a status is the result.
  auto Respond = [](grpc::CallbackServerContext*, const grpc::Status& s) { return s; };
  absl::StatusOr<Principal> who = Authenticate(ctx);
  if (!who.ok()) return Respond(ctx, ToGrpc(who.status()));
  absl::StatusOr<std::shared_ptr<Session>> s = Create(*req, *who);
  if (!s.ok()) return Respond(ctx, ToGrpc(s.status()));
  resp->set_session_id((*s)->id());
  *resp->mutable_header() = (*s)->header();
  return Respond(ctx, grpc::Status::OK);
}

grpc::Status MotionServiceImpl::DoPushTokens(grpc::CallbackServerContext* ctx,
                                             const undriven::v1::PushTokensRequest* req,
                                             undriven::v1::PushTokensResponse* resp) {
  // KeyFirstService finishes the call: here a status is the result.
  auto Respond = [](grpc::CallbackServerContext*, const grpc::Status& s) { return s; };
  absl::StatusOr<Principal> who = Authenticate(ctx);
  if (!who.ok()) return Respond(ctx, ToGrpc(who.status()));
  int64_t queued = 0;
  absl::Status st = Push(*req, *who, &queued);
  if (st.ok()) {
    resp->set_queued_frames(queued);
    engine_->Wake();
  }
  return Respond(ctx, ToGrpc(st));
}

grpc::Status MotionServiceImpl::DoPushAction(grpc::CallbackServerContext* ctx,
                                             const undriven::v1::PushActionRequest* req,
                                             undriven::v1::PushActionResponse* resp) {
  // KeyFirstService finishes the call: here a status is the result.
  auto Respond = [](grpc::CallbackServerContext*, const grpc::Status& s) { return s; };
  absl::StatusOr<Principal> who = Authenticate(ctx);
  if (!who.ok()) return Respond(ctx, ToGrpc(who.status()));
  absl::StatusOr<std::shared_ptr<Session>> s = FindOwned(req->session_id(), *who);
  if (!s.ok()) return Respond(ctx, ToGrpc(s.status()));
  absl::Status st = CheckLabel(req->action(), "action", options_.limits);
  if (st.ok()) st = CheckLabel(req->style(), "style", options_.limits);
  if (st.ok() && req->action().empty() && req->style().empty())
    st = absl::InvalidArgumentError("PushAction needs an action or a style");
  // Written so that NaN fails.
  if (st.ok() && !(req->seconds() >= 0 && req->seconds() <= options_.limits.max_action_seconds)) {
    st = absl::InvalidArgumentError(
        absl::StrCat("seconds must be in [0, ", options_.limits.max_action_seconds, "] (0: once)"));
  }
  if (!st.ok()) {
    Reject("bad_label");
    return Respond(ctx, ToGrpc(st));
  }
  const double fps = (*s)->header().fps() > 0 ? (*s)->header().fps() : 30;
  const int64_t frames =
      req->seconds() > 0 ? std::max<int64_t>(1, std::llround(req->seconds() * fps)) : 0;
  absl::StatusOr<int64_t> played = (*s)->PushAction(req->action(), req->style(), frames);
  if (!played.ok()) {
    Reject("bad_label");
    return Respond(ctx, ToGrpc(played.status()));
  }
  resp->set_frames(*played);
  engine_->Wake();
  return Respond(ctx, grpc::Status::OK);
}

grpc::ServerBidiReactor<undriven::v1::DriveRequest, FrameStreamMessage>* MotionServiceImpl::Drive(
    grpc::CallbackServerContext* ctx) {
  return new DriveReactor(this, ctx);
}

grpc::Status MotionServiceImpl::DoCloseSession(grpc::CallbackServerContext* ctx,
                                               const undriven::v1::CloseSessionRequest* req,
                                               undriven::v1::CloseSessionResponse* resp) {
  // KeyFirstService finishes the call: here a status is the result.
  auto Respond = [](grpc::CallbackServerContext*, const grpc::Status& s) { return s; };
  absl::StatusOr<Principal> who = Authenticate(ctx);
  if (!who.ok()) return Respond(ctx, ToGrpc(who.status()));
  absl::StatusOr<std::shared_ptr<Session>> s = FindOwned(req->session_id(), *who);
  absl::StatusOr<uint64_t> n = s.ok() ? engine_->CloseSession((*s)->id()) : s.status();
  if (!n.ok()) return Respond(ctx, ToGrpc(n.status()));
  resp->set_frames_generated(*n);
  return Respond(ctx, grpc::Status::OK);
}

namespace {

// NotFound for a model name no served model has, naming the served ones;
// Unavailable for "" (the default) before any model loads.
absl::Status NoModel(const ModelManager& models, const std::string& name) {
  return name.empty() ? absl::UnavailableError("no model is loaded yet")
                      : absl::NotFoundError(absl::StrCat(
                            "model ", Quoted(name), " is not served (this server serves ",
                            absl::StrJoin(models.models(), ", "), ")"));
}

}  // namespace

grpc::Status MotionServiceImpl::DoGetModelInfo(grpc::CallbackServerContext* ctx,
                                               const undriven::v1::GetModelInfoRequest* req,
                                               undriven::v1::ModelInfo* resp) {
  // KeyFirstService finishes the call: here a status is the result.
  auto Respond = [](grpc::CallbackServerContext*, const grpc::Status& s) { return s; };
  absl::StatusOr<Principal> who = Authenticate(ctx);
  if (!who.ok()) return Respond(ctx, ToGrpc(who.status()));
  std::shared_ptr<const ServableModel> m = models_->Get(req->model());
  if (!m) return Respond(ctx, ToGrpc(NoModel(*models_, req->model())));
  const MotionModel& model = *m->model;
  resp->set_name(m->name);
  resp->set_version(m->version);
  resp->set_kind(MotionKindName(model.spec().kind));
  for (const std::string& n : model.spec().names) resp->add_feature_names(n);
  resp->set_dim(model.dim());
  resp->set_fps(model.spec().fps);
  resp->set_codebook_size(model.codebook_size());
  resp->set_window(model.window());
  resp->set_has_token_prior(model.has_prior());
  resp->set_default_token_source(TokenSourceKindName(model.default_source()));
  resp->set_default_token_source_measured(model.default_source_recorded());
  resp->set_default_top_k(model.default_top_k());
  resp->set_default_temperature(model.default_temperature());
  resp->set_default_ar_segments(SegmentLengthsName(model.default_segments()));
  if (const LowLevelPolicy* p = model.policy().get()) {
    resp->set_window_rank(p->window_rank());
    resp->set_hidden_rank(p->hidden_rank());
    resp->set_step_macs_per_frame(p->StepMacsPerFrame());
    resp->set_step_precision(PackedMlp::PrecisionName(p->precision()));
  }
  for (TokenSourceKind k : model.SupportedTokenSources())
    resp->add_token_sources(TokenSourceKindName(k));
  if (const LabelLibrary* l = model.labels().get()) {
    for (size_t i = 0; i < l->actions().size(); ++i) {
      undriven::v1::Label* a = resp->add_actions();
      a->set_name(l->actions()[i]);
      a->set_share(l->action_shares()[i]);
    }
    for (size_t i = 0; i < l->styles().size(); ++i) {
      undriven::v1::Label* a = resp->add_styles();
      a->set_name(l->styles()[i]);
      a->set_share(l->style_shares()[i]);
    }
  }
  resp->set_bvh_hierarchy(model.spec().bvh_hierarchy);
  resp->set_motion_root(model.spec().motion_root);
  return Respond(ctx, grpc::Status::OK);
}

grpc::Status MotionServiceImpl::DoGetTokenCatalogue(
    grpc::CallbackServerContext* ctx, const undriven::v1::GetTokenCatalogueRequest* req,
    undriven::v1::TokenCatalogue* resp) {
  // KeyFirstService finishes the call: here a status is the result.
  auto Respond = [](grpc::CallbackServerContext*, const grpc::Status& s) { return s; };
  absl::StatusOr<Principal> who = Authenticate(ctx);
  if (!who.ok()) return Respond(ctx, ToGrpc(who.status()));
  std::shared_ptr<const ServableModel> m = models_->Get(req->model());
  if (!m) return Respond(ctx, ToGrpc(NoModel(*models_, req->model())));
  if (req->top() < 0 || req->top() > 16) {
    return Respond(ctx, grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, "top must be 0..16"));
  }
  const MotionModel& model = *m->model;
  resp->set_model(m->name);
  resp->set_version(m->version);
  for (const std::string& n : model.spec().names) resp->add_feature_names(n);
  for (const TokenSummary& t : SummarizeTokens(model, req->top() == 0 ? 3 : req->top())) {
    undriven::v1::TokenEntry* e = resp->add_tokens();
    e->set_token(t.token);
    for (float v : t.frame) e->add_frame(v);
    e->set_frequency(t.frequency);
    for (const auto& [name, value] : t.top) {
      e->add_top_names(name);
      e->add_top_values(value);
    }
    e->set_summary(t.summary);
  }
  return Respond(ctx, grpc::Status::OK);
}

grpc::Status MotionServiceImpl::DoEncodeFrames(grpc::CallbackServerContext* ctx,
                                               const undriven::v1::EncodeFramesRequest* req,
                                               undriven::v1::EncodeFramesResponse* resp) {
  // KeyFirstService finishes the call: here a status is the result.
  auto Respond = [](grpc::CallbackServerContext*, const grpc::Status& s) { return s; };
  absl::StatusOr<Principal> who = Authenticate(ctx);
  if (!who.ok()) return Respond(ctx, ToGrpc(who.status()));
  std::shared_ptr<const ServableModel> m = models_->Get(req->model());
  if (!m) return Respond(ctx, ToGrpc(NoModel(*models_, req->model())));
  absl::StatusOr<std::vector<int>> tokens = EncodeRawFrames(
      *m->model, req->values().data(), req->values_size(), options_.limits.max_encode_frames);
  if (!tokens.ok()) return Respond(ctx, ToGrpc(tokens.status()));
  for (int t : *tokens) resp->add_tokens(t);
  return Respond(ctx, grpc::Status::OK);
}

absl::StatusOr<std::shared_ptr<Crowd>> MotionServiceImpl::FindOwnedCrowd(const std::string& id,
                                                                         const Principal& who) {
  absl::Status st = CheckSessionId(id, options_.limits);
  std::shared_ptr<Crowd> c = st.ok() ? engine_->FindCrowd(id) : nullptr;
  if (!c || c->options().defaults.owner != who.owner) {
    Reject("unknown_crowd");
    return absl::NotFoundError(absl::StrCat("no crowd ", Quoted(id)));
  }
  return c;
}

grpc::Status MotionServiceImpl::DoCreateCrowd(grpc::CallbackServerContext* ctx,
                                              const undriven::v1::CreateCrowdRequest* req,
                                              undriven::v1::CreateCrowdResponse* resp) {
  // KeyFirstService finishes the call: here a status is the result.
  auto Respond = [](grpc::CallbackServerContext*, const grpc::Status& s) { return s; };
  absl::StatusOr<Principal> who = Authenticate(ctx);
  if (!who.ok()) return Respond(ctx, ToGrpc(who.status()));
  std::shared_ptr<const ServableModel> model = models_->Get(req->defaults().model());
  ModelShape shape;
  if (model) shape = ModelShape{model->model->dim(), model->model->window()};
  absl::StatusOr<CrowdOptions> o = ToCrowdOptions(*req, shape, options_.limits);
  if (!o.ok()) {
    Reject("bad_request");
    return Respond(ctx, ToGrpc(o.status()));
  }
  const bool keys_on = auth_ != nullptr && auth_->enabled();
  if (keys_on && !rate_.Allow(who->key_id, clock_->Now())) {
    Reject("rate_limited");
    return Respond(ctx, grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED,
                                     absl::StrCat("key '", who->key_id, "' creates faster than ",
                                                  options_.create_rate_per_key, " a second")));
  }
  o->defaults.owner = who->owner;
  if (o->defaults.seed == 0) o->defaults.seed = NewRandomSeed();  // the header's stream.seed
  absl::StatusOr<std::shared_ptr<Crowd>> c =
      engine_->CreateCrowd(*std::move(o), keys_on ? options_.max_sessions_per_key : 0,
                           keys_on ? options_.max_crowd_characters_per_key : 0);
  if (!c.ok()) return Respond(ctx, ToGrpc(c.status()));
  resp->set_crowd_id((*c)->id());
  *resp->mutable_header() = (*c)->header();
  return Respond(ctx, grpc::Status::OK);
}

grpc::Status MotionServiceImpl::DoPushCrowdTokens(grpc::CallbackServerContext* ctx,
                                                  const undriven::v1::PushCrowdTokensRequest* req,
                                                  undriven::v1::PushCrowdTokensResponse* resp) {
  // KeyFirstService finishes the call: here a status is the result.
  auto Respond = [](grpc::CallbackServerContext*, const grpc::Status& s) { return s; };
  absl::StatusOr<Principal> who = Authenticate(ctx);
  if (!who.ok()) return Respond(ctx, ToGrpc(who.status()));
  absl::StatusOr<std::shared_ptr<Crowd>> c = FindOwnedCrowd(req->crowd_id(), *who);
  if (!c.ok()) return Respond(ctx, ToGrpc(c.status()));
  Crowd& crowd = **c;
  if (req->pushes_size() > options_.limits.max_push_segments) {
    Reject("bad_tokens");
    return Respond(
        ctx, grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED,
                          absl::StrCat("a push holds at most ", options_.limits.max_push_segments,
                                       " character pushes")));
  }
  // Checked whole first: index, segments, tokens, mode.
  std::vector<std::vector<std::pair<int, int>>> segments;
  segments.reserve(static_cast<size_t>(req->pushes_size()));
  for (int i = 0; i < req->pushes_size(); ++i) {
    const undriven::v1::CharacterTokens& p = req->pushes(i);
    auto bad = [&](const absl::Status& s) {
      Reject(s.code() == absl::StatusCode::kResourceExhausted ? "token_queue_full" : "bad_tokens");
      return Respond(
          ctx, ToGrpc(absl::Status(s.code(), absl::StrCat("pushes[", i, "] (character ",
                                                          p.character(), "): ", s.message()))));
    };
    if (p.character() >= static_cast<uint32_t>(crowd.count())) {
      return bad(absl::InvalidArgumentError(
          absl::StrCat("character is outside the crowd of ", crowd.count())));
    }
    undriven::v1::PushTokensRequest one;
    *one.mutable_segments() = p.segments();
    absl::StatusOr<std::vector<std::pair<int, int>>> segs = ToSegments(one, options_.limits);
    if (!segs.ok()) return bad(segs.status());
    for (const auto& [token, frames] : *segs) {
      if (token >= crowd.member(0)->codebook_size()) {
        return bad(absl::InvalidArgumentError(absl::StrCat("token ", token, " is outside [0, ",
                                                           crowd.member(0)->codebook_size(), ")")));
      }
    }
    if (crowd.member(static_cast<int>(p.character()))->options().mode != SessionMode::kTokens) {
      return bad(absl::FailedPreconditionError(
          "the character is in an auto mode; only MODE_TOKENS characters take pushed tokens"));
    }
    segments.push_back(*std::move(segs));
  }
  for (int i = 0; i < req->pushes_size(); ++i) {
    const undriven::v1::CharacterTokens& p = req->pushes(i);
    int64_t queued = 0;
    absl::Status st = crowd.member(static_cast<int>(p.character()))
                          ->PushTokens(segments[static_cast<size_t>(i)], p.replace(),
                                       engine_->max_queued_token_frames(), &queued);
    if (!st.ok()) {
      Reject(st.code() == absl::StatusCode::kResourceExhausted ? "token_queue_full" : "bad_tokens");
      return Respond(
          ctx, ToGrpc(absl::Status(st.code(), absl::StrCat("pushes[", i, "] (character ",
                                                           p.character(), "): ", st.message()))));
    }
    resp->add_queued_frames(queued);
  }
  engine_->Wake();
  return Respond(ctx, grpc::Status::OK);
}

grpc::Status MotionServiceImpl::DoCloseCrowd(grpc::CallbackServerContext* ctx,
                                             const undriven::v1::CloseCrowdRequest* req,
                                             undriven::v1::CloseCrowdResponse* resp) {
  // KeyFirstService finishes the call: here a status is the result.
  auto Respond = [](grpc::CallbackServerContext*, const grpc::Status& s) { return s; };
  absl::StatusOr<Principal> who = Authenticate(ctx);
  if (!who.ok()) return Respond(ctx, ToGrpc(who.status()));
  absl::StatusOr<std::shared_ptr<Crowd>> c = FindOwnedCrowd(req->crowd_id(), *who);
  absl::StatusOr<uint64_t> n = c.ok() ? engine_->CloseCrowd((*c)->id()) : c.status();
  if (!n.ok()) return Respond(ctx, ToGrpc(n.status()));
  resp->set_frames_generated(*n);
  return Respond(ctx, grpc::Status::OK);
}

grpc::ServerUnaryReactor* AdminServiceImpl::Reload(grpc::CallbackServerContext* ctx,
                                                   const undriven::v1::ReloadRequest* req,
                                                   undriven::v1::ReloadResponse* resp) {
  absl::StatusOr<Principal> who = AuthenticateCall(auth_, ctx);
  if (!who.ok()) return Respond(ctx, ToGrpc(who.status()));
  const bool keys_on = auth_ != nullptr && auth_->enabled();
  if (keys_on ? !who->admin : !trusted_) {
    return Respond(ctx, grpc::Status(grpc::StatusCode::PERMISSION_DENIED,
                                     keys_on ? "Reload needs an admin API key"
                                             : "Reload is served on the admin port (--admin_port, "
                                               "loopback) or with an admin API key"));
  }
  if (!req->model().empty() && !models_->Serves(req->model())) {
    return Respond(ctx, ToGrpc(NoModel(*models_, req->model())));
  }
  // The model manager's loader thread does the pass and answers from there;
  // this callback thread is not held.
  grpc::ServerUnaryReactor* reactor = ctx->DefaultReactor();
  models_->RequestReload(req->model(), req->force(),
                         [reactor, resp](std::vector<ReloadResult> results) {
                           for (const ReloadResult& r : results) {
                             auto* out = resp->add_results();
                             out->set_model(r.model);
                             out->set_version(r.version);
                             out->set_outcome(r.Describe());
                           }
                           reactor->Finish(grpc::Status::OK);
                         });
  return reactor;
}

namespace {

// A unary call served key first: the key at call start, then (only with a
// valid key) its message is read, bounded, parsed and handled.
class KeyFirstCall final : public grpc::ServerGenericBidiReactor {
 public:
  KeyFirstCall(MotionServiceImpl* motion, grpc::GenericCallbackServerContext* ctx,
               const KeyFirstService::Method* method, KeyFirstService* service)
      : motion_(motion), ctx_(ctx), method_(method), service_(service) {
    absl::StatusOr<Principal> who = motion_->Authenticate(ctx_);
    if (!who.ok()) {
      Finish(ToGrpc(who.status()));
      return;
    }
    if (grpc::Status st = hold_.Take(service_, *motion_, *method_); !st.ok()) {
      Finish(st);
      return;
    }
    StartRead(&in_);
  }

  void OnReadDone(bool ok) override {
    grpc::Status st = method_->handle(motion_, ctx_, *method_, ok, &in_, &out_);
    if (!st.ok()) {
      Finish(st);
      return;
    }
    StartWriteAndFinish(&out_, grpc::WriteOptions(), grpc::Status::OK);
  }

  void OnDone() override { delete this; }

 private:
  MotionServiceImpl* const motion_;
  grpc::GenericCallbackServerContext* const ctx_;
  const KeyFirstService::Method* const method_;
  KeyFirstService* const service_;
  BudgetHold hold_;  // until the call ends: its request and response live as long
  grpc::ByteBuffer in_, out_;
};

// Reads `in` as Req (ParseRequest), runs the typed handler and serialises
// its response into `out`.
template <typename Req, typename Resp,
          grpc::Status (MotionServiceImpl::*kHandler)(grpc::CallbackServerContext*, const Req*,
                                                      Resp*)>
grpc::Status ParseAndHandle(MotionServiceImpl* motion, grpc::CallbackServerContext* ctx,
                            const KeyFirstService::Method& m, bool ok, grpc::ByteBuffer* in,
                            grpc::ByteBuffer* out) {
  Req req;
  if (grpc::Status st = ParseRequest(*motion, m, ok, in, &req); !st.ok()) return st;
  Resp resp;
  grpc::Status st = (motion->*kHandler)(ctx, &req, &resp);
  if (!st.ok()) return st;
  bool own = false;
  return grpc::SerializationTraits<Resp>::Serialize(resp, out, &own);
}

template <typename Reactor>
grpc::ServerGenericBidiReactor* MakeCall(MotionServiceImpl* motion,
                                         grpc::GenericCallbackServerContext* ctx,
                                         const KeyFirstService::Method* m, KeyFirstService* s) {
  return new Reactor(motion, ctx, m, s);
}

}  // namespace

KeyFirstService::KeyFirstService(MotionServiceImpl* motion, const RequestLimits& limits,
                                 int64_t budget_bytes)
    : motion_(motion), budget_bytes_(budget_bytes) {
  using M = MotionServiceImpl;
  namespace v1 = undriven::v1;
  const std::string prefix = absl::StrCat("/", v1::MotionService::service_full_name(), "/");
  auto unary = [&](const char* name, size_t max_bytes, Handler handle) {
    methods_.emplace(absl::StrCat(prefix, name),
                     Method{name, max_bytes, handle, &MakeCall<KeyFirstCall>});
  };
  auto stream = [&](const char* name, size_t max_bytes, Factory make) {
    methods_.emplace(absl::StrCat(prefix, name), Method{name, max_bytes, nullptr, make});
  };
  const size_t small = limits.max_small_request_bytes, large = limits.max_large_request_bytes;
  unary("CreateSession", limits.max_create_bytes,
        &ParseAndHandle<v1::CreateSessionRequest, v1::CreateSessionResponse, &M::DoCreateSession>);
  stream("Subscribe", small, &MakeCall<SubscribeReactor>);
  unary("PushTokens", limits.max_push_bytes,
        &ParseAndHandle<v1::PushTokensRequest, v1::PushTokensResponse, &M::DoPushTokens>);
  unary("PushAction", small,
        &ParseAndHandle<v1::PushActionRequest, v1::PushActionResponse, &M::DoPushAction>);
  unary("CloseSession", small,
        &ParseAndHandle<v1::CloseSessionRequest, v1::CloseSessionResponse, &M::DoCloseSession>);
  unary("GetModelInfo", small,
        &ParseAndHandle<v1::GetModelInfoRequest, v1::ModelInfo, &M::DoGetModelInfo>);
  unary("GetTokenCatalogue", small,
        &ParseAndHandle<v1::GetTokenCatalogueRequest, v1::TokenCatalogue, &M::DoGetTokenCatalogue>);
  unary("EncodeFrames", large,
        &ParseAndHandle<v1::EncodeFramesRequest, v1::EncodeFramesResponse, &M::DoEncodeFrames>);
  unary("CreateCrowd", large,
        &ParseAndHandle<v1::CreateCrowdRequest, v1::CreateCrowdResponse, &M::DoCreateCrowd>);
  // character_indices can name every character of a crowd.
  stream("SubscribeCrowd", large, &MakeCall<CrowdStream>);
  unary("PushCrowdTokens", large,
        &ParseAndHandle<v1::PushCrowdTokensRequest, v1::PushCrowdTokensResponse,
                        &M::DoPushCrowdTokens>);
  unary("CloseCrowd", small,
        &ParseAndHandle<v1::CloseCrowdRequest, v1::CloseCrowdResponse, &M::DoCloseCrowd>);
}

grpc::ServerGenericBidiReactor* KeyFirstService::CreateReactor(
    grpc::GenericCallbackServerContext* ctx) {
  auto it = methods_.find(ctx->method());
  if (it == methods_.end()) {
    // What a server without a generic service answers for a method it lacks.
    return grpc::CallbackGenericService::CreateReactor(ctx);
  }
  return it->second.make(motion_, ctx, &it->second, this);
}

bool KeyFirstService::Take(int64_t bytes) {
  absl::MutexLock l(&budget_mu_);
  if (budget_bytes_ > 0 && in_use_ + bytes > budget_bytes_) return false;
  in_use_ += bytes;
  return true;
}

void KeyFirstService::Give(int64_t bytes) {
  absl::MutexLock l(&budget_mu_);
  in_use_ -= bytes;
}

int64_t KeyFirstService::budget_in_use() const {
  absl::MutexLock l(&budget_mu_);
  return in_use_;
}

}  // namespace undriven
