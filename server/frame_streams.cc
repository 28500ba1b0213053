#include "server/frame_streams.h"

#include <type_traits>

#include "absl/strings/str_cat.h"

namespace undriven {

using undriven::v1::FrameStreamMessage;

namespace {

// The one request of a key-first stream (Subscribe, SubscribeCrowd): the
// key and room in the budget at call start (admitted), then the message,
// read into buffer(), bounded and parsed (Parse).
class KeyFirstRequest {
 public:
  KeyFirstRequest(MotionServiceImpl* service, grpc::GenericCallbackServerContext* ctx,
                  const KeyFirstService::Method* method, KeyFirstService* budget)
      : service_(service), method_(method), who_(service->Authenticate(ctx)) {
    admitted_ = who_.ok() ? hold_.Take(budget, *service, *method) : ToGrpc(who_.status());
  }
  // OK: read the request into buffer(); otherwise the call's status.
  const grpc::Status& admitted() const { return admitted_; }
  grpc::ByteBuffer* buffer() { return &in_; }
  // The request read (`ok` false: none came); its bytes and budget let go.
  template <typename Req>
  absl::Status Parse(bool ok, Req* req) {
    grpc::Status st = ParseRequest(*service_, *method_, ok, &in_, req);
    in_.Clear();
    hold_.Release();
    return absl::Status(static_cast<absl::StatusCode>(st.error_code()), st.error_message());
  }
  // Valid once admitted.
  const Principal& who() const { return *who_; }

 private:
  MotionServiceImpl* const service_;
  const KeyFirstService::Method* const method_;
  const absl::StatusOr<Principal> who_;
  grpc::Status admitted_;
  BudgetHold hold_;  // while the request is read
  grpc::ByteBuffer in_;
};

// What a session's and a crowd's streams share: the header first, then the
// entity's messages as the engine makes them (one write in flight), then a
// StreamStatus, then Finish; the final-write watch once the entity is
// closed; cancellation. Reactor state is guarded by the entity's mutex
// (Session or Crowd), which the engine holds when it tells the sink frames
// are ready. Subclasses say how to attach, what the header is, what the
// next message is, and when a finished write should wake the engine.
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

  // A key-first stream's start: its request is read if it was admitted,
  // the call finished with why if not.
  void ReadOrFinish(KeyFirstRequest* request) {
    if (!request->admitted().ok()) {
      finished_ = true;
      this->Finish(request->admitted());
      return;
    }
    this->StartRead(request->buffer());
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
      : FrameStream(service, ctx), request_(service, ctx, method, budget) {
    ReadOrFinish(&request_);
  }
  void OnReadDone(bool ok) override {
    undriven::v1::SubscribeRequest req;
    absl::Status st = request_.Parse(ok, &req);
    absl::StatusOr<std::shared_ptr<Session>> s =
        st.ok() ? service_->FindOwned(req.session_id(), request_.who()) : st;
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
  KeyFirstRequest request_;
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
    if (req_.has_channels()) {
      undriven::v1::PushChannelsRequest channels = req_.channels();
      channels.set_session_id(s->id());
      int pending;
      if (absl::Status st = service_->PushChannels(channels, *who_, &pending); !st.ok()) {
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

// SubscribeCrowd, served key first (KeyFirstService) like Subscribe: the
// header, CrowdFrames as the engine commits ticks, then a StreamStatus.
class CrowdStream
    : public EntityStream<grpc::ServerGenericBidiReactor, Crowd, undriven::v1::CrowdStreamMessage>,
      public CrowdSink {
 public:
  CrowdStream(MotionServiceImpl* service, grpc::GenericCallbackServerContext* ctx,
              const KeyFirstService::Method* method, KeyFirstService* budget)
      : EntityStream(service, ctx), request_(service, ctx, method, budget) {
    ReadOrFinish(&request_);
  }

  void OnReadDone(bool ok) override {
    undriven::v1::SubscribeCrowdRequest req;
    absl::Status parsed = request_.Parse(ok, &req);
    absl::StatusOr<std::shared_ptr<Crowd>> c =
        parsed.ok() ? service_->FindOwnedCrowd(req.crowd_id(), request_.who()) : parsed;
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

  KeyFirstRequest request_;
  bool room_made_ = false;
  int first_ = 0, end_ = 0;  // the characters streamed
  std::vector<int> set_;     // or these (SubscribeCrowdRequest.character_indices)
};

}  // namespace

grpc::ServerGenericBidiReactor* NewSubscribeStream(MotionServiceImpl* service,
                                                   grpc::GenericCallbackServerContext* ctx,
                                                   const KeyFirstService::Method* method,
                                                   KeyFirstService* budget) {
  return new SubscribeReactor(service, ctx, method, budget);
}

grpc::ServerGenericBidiReactor* NewCrowdStream(MotionServiceImpl* service,
                                               grpc::GenericCallbackServerContext* ctx,
                                               const KeyFirstService::Method* method,
                                               KeyFirstService* budget) {
  return new CrowdStream(service, ctx, method, budget);
}

grpc::ServerBidiReactor<undriven::v1::DriveRequest, undriven::v1::FrameStreamMessage>*
NewDriveStream(MotionServiceImpl* service, grpc::CallbackServerContext* ctx) {
  return new DriveReactor(service, ctx);
}

}  // namespace undriven
