#include "server/service.h"

#include "absl/strings/str_cat.h"
#include "server/log.h"

namespace undriven {

using undriven::v1::FrameStreamMessage;

grpc::Status ToGrpc(const absl::Status& s) {
  if (s.ok()) return grpc::Status::OK;
  return grpc::Status(static_cast<grpc::StatusCode>(s.code()), std::string(s.message()));
}

namespace {

absl::StatusOr<SessionMode> ToMode(undriven::v1::Mode m, const char* field,
                                   SessionMode unspecified) {
  switch (m) {
    case undriven::v1::MODE_UNSPECIFIED:
      return unspecified;
    case undriven::v1::MODE_AUTO_RANDOM:
      return SessionMode::kRandom;
    case undriven::v1::MODE_AUTO_AUTOREGRESSIVE:
      return SessionMode::kAutoregressive;
    case undriven::v1::MODE_TOKENS:
      return SessionMode::kTokens;
    default:
      return absl::InvalidArgumentError(
          absl::StrCat(field, ": unknown mode ", static_cast<int>(m)));
  }
}

// Sends a session's frames: the header, chunks as the engine delivers them,
// then a StreamStatus, then Finish. Works for the server-streaming and the
// bidirectional reactor (both have StartWrite / Finish).
//
// Reactor state is guarded by the session's mutex, which the engine holds
// when it calls OnSessionReady.
template <typename Reactor>
class FrameStream : public Reactor, public FrameSink {
 protected:
  explicit FrameStream(MotionServiceImpl* service) : service_(service) {}

  // Starts streaming `session`: writes the header first.
  void Begin(std::shared_ptr<Session> session) {
    session_ = std::move(session);
    msg_.Clear();
    *msg_.mutable_header() = session_->header();
    {
      absl::MutexLock l(&session_->mu());
      in_flight_ = true;
      Count();
      this->StartWrite(&msg_);
    }
    if (!session_->Attach(this, service_->clock()->Now())) {
      absl::MutexLock l(&session_->mu());
      FinishLocked(grpc::Status(
          grpc::StatusCode::FAILED_PRECONDITION,
          absl::StrCat("session ", session_->id(), " already has a subscriber or is closed")));
    }
  }

  void OnSessionReady(Session*) override ABSL_NO_THREAD_SAFETY_ANALYSIS {
    if (!in_flight_) WriteNextLocked();
  }

  void OnWriteDone(bool ok) override {
    if (!session_) return;
    service_->engine()->AwaitWriteBatch();  // see there: one wake-up per batch, not per write
    bool wake;
    {
      absl::MutexLock l(&session_->mu());
      // The engine waits for room only in a full outbox (paced) or for any
      // room (unpaced); waking it after every write would make it rescan all
      // sessions once per frame sent.
      wake = session_->options().unpaced || room_made_;
      room_made_ = false;
      in_flight_ = false;
      if (!ok) {
        FinishLocked(
            grpc::Status(grpc::StatusCode::UNAVAILABLE, "stream write failed (client gone)"));
      } else if (status_sent_) {
        FinishLocked(final_status_);
      } else {
        WriteNextLocked();
      }
    }
    if (wake) service_->engine()->Wake();  // room in the outbox
  }

  void OnCancel() override {
    if (!session_) return;
    absl::MutexLock l(&session_->mu());
    FinishLocked(grpc::Status::CANCELLED);
  }

  // REQUIRES: session lock held.
  void WriteNextLocked() ABSL_NO_THREAD_SAFETY_ANALYSIS {
    if (finished_ || in_flight_ || status_sent_) return;
    if (session_->HasFramesLocked()) {
      if (!session_->ReadyToSendLocked()) return;  // a group of frames is still filling
      room_made_ |= session_->OutboxFullLocked();
      // The chunk is reused from write to write, its repeated fields keeping
      // their capacity: no allocation per frame (msg_.Clear() would free it).
      if (!msg_.has_chunk()) msg_.Clear();
      undriven::v1::FrameChunk* chunk = msg_.mutable_chunk();
      chunk->Clear();
      session_->TakeFramesLocked(MotionServiceImpl::kMaxChunkFrames, chunk);
    } else {
      absl::Status st;
      if (!session_->DrainedLocked(&st)) return;  // nothing to send yet
      msg_.Clear();
      auto* s = msg_.mutable_status();
      s->set_code(static_cast<int>(st.code()));
      s->set_message(std::string(st.message()));
      s->set_frames_sent(session_->frames_sent_locked());
      status_sent_ = true;
      final_status_ = grpc::Status::OK;  // the StreamStatus carries the session's outcome
    }
    in_flight_ = true;
    Count();
    this->StartWrite(&msg_);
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
  std::shared_ptr<Session> session_;
  FrameStreamMessage msg_;
  bool in_flight_ = false, status_sent_ = false, finished_ = false;
  bool room_made_ = false;  // frames were taken from a full outbox
  grpc::Status final_status_;
};

class SubscribeReactor : public FrameStream<grpc::ServerWriteReactor<FrameStreamMessage>> {
 public:
  SubscribeReactor(MotionServiceImpl* service, const undriven::v1::SubscribeRequest& req)
      : FrameStream(service) {
    std::shared_ptr<Session> s = service->engine()->Find(req.session_id());
    if (!s) {
      if (service->metrics()) service->metrics()->Rejected("unknown_session").Increment();
      Finish(grpc::Status(grpc::StatusCode::NOT_FOUND,
                          absl::StrCat("no session '", req.session_id(), "'")));
      finished_ = true;
      return;
    }
    Begin(std::move(s));
  }
  void OnDone() override {
    if (session_) session_->Detach(this, service_->clock()->Now());
    delete this;
  }
};

class DriveReactor
    : public FrameStream<grpc::ServerBidiReactor<undriven::v1::DriveRequest, FrameStreamMessage>> {
 public:
  explicit DriveReactor(MotionServiceImpl* service) : FrameStream(service) { StartRead(&req_); }

  void OnReadDone(bool ok) override {
    if (!ok) {
      // Client closed its side: end the session, flush, send the status.
      if (session_)
        (void)service_->engine()->CloseSession(session_->id());
      else
        FinishNoSession(
            grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, "drive stream ended before 'create'"));
      return;
    }
    if (!session_) {
      if (!req_.has_create()) {
        FinishNoSession(grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                                     "the first drive message must carry 'create'"));
        return;
      }
      absl::StatusOr<std::shared_ptr<Session>> s = service_->Create(req_.create());
      if (!s.ok()) {
        FinishNoSession(ToGrpc(s.status()));
        return;
      }
      Begin(*s);
    }
    if (req_.has_push()) {
      undriven::v1::PushTokensRequest push = req_.push();
      push.set_session_id(session_->id());
      int64_t queued;
      absl::Status st = service_->Push(push, &queued);
      if (!st.ok()) {
        // A bad push ends the drive: the status names the problem.
        (void)service_->engine()->CloseSession(session_->id(), st);
        return;
      }
    }
    StartRead(&req_);
  }

  void OnDone() override {
    if (session_) {
      session_->Detach(this, service_->clock()->Now());
      (void)service_->engine()->CloseSession(session_->id(),
                                             absl::CancelledError("drive stream ended"));
    }
    delete this;
  }

 private:
  void FinishNoSession(const grpc::Status& s) {
    if (finished_) return;
    finished_ = true;
    Finish(s);
  }
  undriven::v1::DriveRequest req_;
};

grpc::ServerUnaryReactor* Respond(grpc::CallbackServerContext* ctx, const grpc::Status& s) {
  grpc::ServerUnaryReactor* r = ctx->DefaultReactor();
  r->Finish(s);
  return r;
}

}  // namespace

absl::StatusOr<SessionOptions> ToSessionOptions(const undriven::v1::CreateSessionRequest& req,
                                                int dim) {
  SessionOptions o;
  o.model = req.model();
  absl::StatusOr<SessionMode> mode = ToMode(req.mode(), "mode", SessionMode::kRandom);
  if (!mode.ok()) return mode.status();
  o.mode = *mode;
  absl::StatusOr<SessionMode> fb =
      ToMode(req.fallback_mode(), "fallback_mode", SessionMode::kRandom);
  if (!fb.ok()) return fb.status();
  o.fallback = *fb;
  o.fps = req.fps();
  o.seed = req.seed();
  o.clip_frames = req.clip_frames() == 0 ? 20 : req.clip_frames();
  o.top_k = req.top_k() == 0 ? 5 : req.top_k();
  o.first_sequence = req.first_sequence();
  o.unpaced = req.unpaced();
  o.pin_version = req.pin_version();
  o.data_frequency_tokens = req.data_frequency_tokens();
  if (req.frames_per_message() > MotionServiceImpl::kMaxFramesPerMessage) {
    return absl::InvalidArgumentError(absl::StrCat("frames_per_message must be 0..",
                                                   MotionServiceImpl::kMaxFramesPerMessage,
                                                   ", got ", req.frames_per_message()));
  }
  o.frames_per_message = std::max<int>(1, static_cast<int>(req.frames_per_message()));
  if (req.initial_frames_size() > 0) {
    if (dim <= 0 || req.initial_frames_size() % dim != 0) {
      return absl::InvalidArgumentError(
          absl::StrCat("initial_frames holds ", req.initial_frames_size(),
                       " values, not a whole number of ", dim, "-value frames"));
    }
    o.initial_frames = Eigen::Map<const Eigen::MatrixXf>(req.initial_frames().data(), dim,
                                                         req.initial_frames_size() / dim);
  }
  return o;
}

absl::StatusOr<std::shared_ptr<Session>> MotionServiceImpl::Create(
    const undriven::v1::CreateSessionRequest& req) {
  std::shared_ptr<const ServableModel> model = models_->Get(req.model());
  absl::StatusOr<SessionOptions> o = ToSessionOptions(req, model ? model->model->dim() : 0);
  if (!o.ok()) {
    if (metrics_) metrics_->Rejected("bad_request").Increment();
    return o.status();
  }
  return engine_->CreateSession(*std::move(o));
}

absl::Status MotionServiceImpl::Push(const undriven::v1::PushTokensRequest& req, int64_t* queued) {
  std::shared_ptr<Session> s = engine_->Find(req.session_id());
  if (!s) {
    if (metrics_) metrics_->Rejected("unknown_session").Increment();
    return absl::NotFoundError(absl::StrCat("no session '", req.session_id(), "'"));
  }
  std::vector<std::pair<int, int>> segs;
  for (const auto& seg : req.segments()) segs.emplace_back(seg.token(), seg.frames());
  absl::Status st = s->PushTokens(segs, req.replace(), engine_->max_queued_token_frames(), queued);
  if (!st.ok() && metrics_)
    metrics_
        ->Rejected(st.code() == absl::StatusCode::kResourceExhausted ? "token_queue_full"
                                                                     : "bad_tokens")
        .Increment();
  return st;
}

grpc::ServerUnaryReactor* MotionServiceImpl::CreateSession(
    grpc::CallbackServerContext* ctx, const undriven::v1::CreateSessionRequest* req,
    undriven::v1::CreateSessionResponse* resp) {
  absl::StatusOr<std::shared_ptr<Session>> s = Create(*req);
  if (!s.ok()) return Respond(ctx, ToGrpc(s.status()));
  resp->set_session_id((*s)->id());
  *resp->mutable_header() = (*s)->header();
  return Respond(ctx, grpc::Status::OK);
}

grpc::ServerWriteReactor<FrameStreamMessage>* MotionServiceImpl::Subscribe(
    grpc::CallbackServerContext*, const undriven::v1::SubscribeRequest* req) {
  return new SubscribeReactor(this, *req);
}

grpc::ServerUnaryReactor* MotionServiceImpl::PushTokens(grpc::CallbackServerContext* ctx,
                                                        const undriven::v1::PushTokensRequest* req,
                                                        undriven::v1::PushTokensResponse* resp) {
  int64_t queued = 0;
  absl::Status st = Push(*req, &queued);
  if (st.ok()) {
    resp->set_queued_frames(queued);
    engine_->Wake();
  }
  return Respond(ctx, ToGrpc(st));
}

grpc::ServerBidiReactor<undriven::v1::DriveRequest, FrameStreamMessage>* MotionServiceImpl::Drive(
    grpc::CallbackServerContext*) {
  return new DriveReactor(this);
}

grpc::ServerUnaryReactor* MotionServiceImpl::CloseSession(
    grpc::CallbackServerContext* ctx, const undriven::v1::CloseSessionRequest* req,
    undriven::v1::CloseSessionResponse* resp) {
  absl::StatusOr<uint64_t> n = engine_->CloseSession(req->session_id());
  if (!n.ok()) {
    if (metrics_) metrics_->Rejected("unknown_session").Increment();
    return Respond(ctx, ToGrpc(n.status()));
  }
  resp->set_frames_generated(*n);
  return Respond(ctx, grpc::Status::OK);
}

grpc::ServerUnaryReactor* MotionServiceImpl::GetModelInfo(
    grpc::CallbackServerContext* ctx, const undriven::v1::GetModelInfoRequest* req,
    undriven::v1::ModelInfo* resp) {
  std::shared_ptr<const ServableModel> m = models_->Get(req->model());
  if (!m) {
    return Respond(
        ctx, grpc::Status(
                 req->model().empty() ? grpc::StatusCode::UNAVAILABLE : grpc::StatusCode::NOT_FOUND,
                 req->model().empty() ? "no model is loaded yet"
                                      : absl::StrCat("model '", req->model(), "' is not served")));
  }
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
  resp->set_bvh_hierarchy(model.spec().bvh_hierarchy);
  resp->set_motion_root(model.spec().motion_root);
  return Respond(ctx, grpc::Status::OK);
}

grpc::ServerUnaryReactor* AdminServiceImpl::Reload(grpc::CallbackServerContext* ctx,
                                                   const undriven::v1::ReloadRequest* req,
                                                   undriven::v1::ReloadResponse* resp) {
  if (!req->model().empty() && !models_->Serves(req->model())) {
    return Respond(ctx, grpc::Status(grpc::StatusCode::NOT_FOUND,
                                     absl::StrCat("model '", req->model(), "' is not served")));
  }
  // The model manager's loader thread does the pass and answers from there;
  // this callback thread is not held.
  grpc::ServerUnaryReactor* reactor = ctx->DefaultReactor();
  models_->RequestReload(req->model(), [reactor, resp](std::vector<ReloadResult> results) {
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

}  // namespace undriven
