#include "server/service.h"

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "engine/model/token_catalogue.h"
#include "server/frame_streams.h"
#include "server/log.h"

namespace undriven {

using undriven::v1::FrameStreamMessage;

grpc::Status ToGrpc(const absl::Status& s) {
  if (s.ok()) return grpc::Status::OK;
  return grpc::Status(static_cast<grpc::StatusCode>(s.code()), std::string(s.message()));
}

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

absl::StatusOr<Principal> AuthenticateCall(const Authenticator* auth,
                                           const grpc::CallbackServerContext* ctx) {
  if (auth == nullptr || !auth->enabled()) return Principal{};
  const auto& md = ctx->client_metadata();
  auto it = md.find("authorization");
  if (it == md.end()) return auth->Authenticate("");
  return auth->Authenticate(absl::string_view(it->second.data(), it->second.size()));
}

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
  if (model)
    shape = ModelShape{model->model->dim(), model->model->window(), &model->model->spec().names};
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

absl::Status MotionServiceImpl::PushChannels(const undriven::v1::PushChannelsRequest& req,
                                             const Principal& who, int* pending) {
  absl::StatusOr<std::shared_ptr<Session>> s = FindOwned(req.session_id(), who);
  if (!s.ok()) return s.status();
  const undriven::v1::StreamHeader& h = (*s)->header();
  const std::vector<std::string> names(h.feature_names().begin(), h.feature_names().end());
  absl::StatusOr<ChannelPush> push = ToChannelPush(req, names);
  absl::StatusOr<int> waiting = push.ok() ? (*s)->PushChannels(*push) : push.status();
  if (!waiting.ok()) {
    Reject("bad_channels");
    return waiting.status();
  }
  *pending = *waiting;
  engine_->Wake();
  return absl::OkStatus();
}

grpc::Status MotionServiceImpl::DoPushChannels(grpc::CallbackServerContext* ctx,
                                               const undriven::v1::PushChannelsRequest* req,
                                               undriven::v1::PushChannelsResponse* resp) {
  absl::StatusOr<Principal> who = Authenticate(ctx);
  if (!who.ok()) return ToGrpc(who.status());
  int pending = 0;
  absl::Status st = PushChannels(*req, *who, &pending);
  if (st.ok()) resp->set_pending_samples(pending);
  return ToGrpc(st);
}

grpc::Status MotionServiceImpl::DoCreateSession(grpc::CallbackServerContext* ctx,
                                                const undriven::v1::CreateSessionRequest* req,
                                                undriven::v1::CreateSessionResponse* resp) {
  absl::StatusOr<Principal> who = Authenticate(ctx);
  if (!who.ok()) return ToGrpc(who.status());
  absl::StatusOr<std::shared_ptr<Session>> s = Create(*req, *who);
  if (!s.ok()) return ToGrpc(s.status());
  resp->set_session_id((*s)->id());
  *resp->mutable_header() = (*s)->header();
  return grpc::Status::OK;
}

grpc::Status MotionServiceImpl::DoPushTokens(grpc::CallbackServerContext* ctx,
                                             const undriven::v1::PushTokensRequest* req,
                                             undriven::v1::PushTokensResponse* resp) {
  absl::StatusOr<Principal> who = Authenticate(ctx);
  if (!who.ok()) return ToGrpc(who.status());
  int64_t queued = 0;
  absl::Status st = Push(*req, *who, &queued);
  if (st.ok()) {
    resp->set_queued_frames(queued);
    engine_->Wake();
  }
  return ToGrpc(st);
}

grpc::Status MotionServiceImpl::DoPushAction(grpc::CallbackServerContext* ctx,
                                             const undriven::v1::PushActionRequest* req,
                                             undriven::v1::PushActionResponse* resp) {
  absl::StatusOr<Principal> who = Authenticate(ctx);
  if (!who.ok()) return ToGrpc(who.status());
  absl::StatusOr<std::shared_ptr<Session>> s = FindOwned(req->session_id(), *who);
  if (!s.ok()) return ToGrpc(s.status());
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
    return ToGrpc(st);
  }
  const double fps = (*s)->header().fps() > 0 ? (*s)->header().fps() : 30;
  const int64_t frames =
      req->seconds() > 0 ? std::max<int64_t>(1, std::llround(req->seconds() * fps)) : 0;
  absl::StatusOr<int64_t> played = (*s)->PushAction(req->action(), req->style(), frames);
  if (!played.ok()) {
    Reject("bad_label");
    return ToGrpc(played.status());
  }
  resp->set_frames(*played);
  engine_->Wake();
  return grpc::Status::OK;
}

grpc::ServerBidiReactor<undriven::v1::DriveRequest, FrameStreamMessage>* MotionServiceImpl::Drive(
    grpc::CallbackServerContext* ctx) {
  return NewDriveStream(this, ctx);
}

grpc::Status MotionServiceImpl::DoCloseSession(grpc::CallbackServerContext* ctx,
                                               const undriven::v1::CloseSessionRequest* req,
                                               undriven::v1::CloseSessionResponse* resp) {
  absl::StatusOr<Principal> who = Authenticate(ctx);
  if (!who.ok()) return ToGrpc(who.status());
  absl::StatusOr<std::shared_ptr<Session>> s = FindOwned(req->session_id(), *who);
  absl::StatusOr<uint64_t> n = s.ok() ? engine_->CloseSession((*s)->id()) : s.status();
  if (!n.ok()) return ToGrpc(n.status());
  resp->set_frames_generated(*n);
  return grpc::Status::OK;
}

grpc::Status MotionServiceImpl::DoGetModelInfo(grpc::CallbackServerContext* ctx,
                                               const undriven::v1::GetModelInfoRequest* req,
                                               undriven::v1::ModelInfo* resp) {
  absl::StatusOr<Principal> who = Authenticate(ctx);
  if (!who.ok()) return ToGrpc(who.status());
  std::shared_ptr<const ServableModel> m = models_->Get(req->model());
  if (!m) return ToGrpc(models_->NotServed(req->model()));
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
  return grpc::Status::OK;
}

grpc::Status MotionServiceImpl::DoGetTokenCatalogue(
    grpc::CallbackServerContext* ctx, const undriven::v1::GetTokenCatalogueRequest* req,
    undriven::v1::TokenCatalogue* resp) {
  absl::StatusOr<Principal> who = Authenticate(ctx);
  if (!who.ok()) return ToGrpc(who.status());
  std::shared_ptr<const ServableModel> m = models_->Get(req->model());
  if (!m) return ToGrpc(models_->NotServed(req->model()));
  if (req->top() < 0 || req->top() > 16) {
    return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, "top must be 0..16");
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
  return grpc::Status::OK;
}

grpc::Status MotionServiceImpl::DoEncodeFrames(grpc::CallbackServerContext* ctx,
                                               const undriven::v1::EncodeFramesRequest* req,
                                               undriven::v1::EncodeFramesResponse* resp) {
  absl::StatusOr<Principal> who = Authenticate(ctx);
  if (!who.ok()) return ToGrpc(who.status());
  std::shared_ptr<const ServableModel> m = models_->Get(req->model());
  if (!m) return ToGrpc(models_->NotServed(req->model()));
  absl::StatusOr<std::vector<int>> tokens = EncodeRawFrames(
      *m->model, req->values().data(), req->values_size(), options_.limits.max_encode_frames);
  if (!tokens.ok()) return ToGrpc(tokens.status());
  for (int t : *tokens) resp->add_tokens(t);
  return grpc::Status::OK;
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
  absl::StatusOr<Principal> who = Authenticate(ctx);
  if (!who.ok()) return ToGrpc(who.status());
  std::shared_ptr<const ServableModel> model = models_->Get(req->defaults().model());
  ModelShape shape;
  if (model)
    shape = ModelShape{model->model->dim(), model->model->window(), &model->model->spec().names};
  absl::StatusOr<CrowdOptions> o = ToCrowdOptions(*req, shape, options_.limits);
  if (!o.ok()) {
    Reject("bad_request");
    return ToGrpc(o.status());
  }
  const bool keys_on = auth_ != nullptr && auth_->enabled();
  if (keys_on && !rate_.Allow(who->key_id, clock_->Now())) {
    Reject("rate_limited");
    return grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED,
                        absl::StrCat("key '", who->key_id, "' creates faster than ",
                                     options_.create_rate_per_key, " a second"));
  }
  o->defaults.owner = who->owner;
  if (o->defaults.seed == 0) o->defaults.seed = NewRandomSeed();  // the header's stream.seed
  absl::StatusOr<std::shared_ptr<Crowd>> c =
      engine_->CreateCrowd(*std::move(o), keys_on ? options_.max_sessions_per_key : 0,
                           keys_on ? options_.max_crowd_characters_per_key : 0);
  if (!c.ok()) return ToGrpc(c.status());
  resp->set_crowd_id((*c)->id());
  *resp->mutable_header() = (*c)->header();
  return grpc::Status::OK;
}

grpc::Status MotionServiceImpl::DoPushCrowdTokens(grpc::CallbackServerContext* ctx,
                                                  const undriven::v1::PushCrowdTokensRequest* req,
                                                  undriven::v1::PushCrowdTokensResponse* resp) {
  absl::StatusOr<Principal> who = Authenticate(ctx);
  if (!who.ok()) return ToGrpc(who.status());
  absl::StatusOr<std::shared_ptr<Crowd>> c = FindOwnedCrowd(req->crowd_id(), *who);
  if (!c.ok()) return ToGrpc(c.status());
  Crowd& crowd = **c;
  if (req->pushes_size() > options_.limits.max_push_segments) {
    Reject("bad_tokens");
    return grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED,
                        absl::StrCat("a push holds at most ", options_.limits.max_push_segments,
                                     " character pushes"));
  }
  // Checked whole first: index, segments, tokens, mode.
  std::vector<std::vector<std::pair<int, int>>> segments;
  segments.reserve(static_cast<size_t>(req->pushes_size()));
  for (int i = 0; i < req->pushes_size(); ++i) {
    const undriven::v1::CharacterTokens& p = req->pushes(i);
    auto bad = [&](const absl::Status& s) {
      Reject(s.code() == absl::StatusCode::kResourceExhausted ? "token_queue_full" : "bad_tokens");
      return ToGrpc(absl::Status(s.code(), absl::StrCat("pushes[", i, "] (character ",
                                                        p.character(), "): ", s.message())));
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
    if (!crowd.member(static_cast<int>(p.character()))->options().client_tokens) {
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
      return ToGrpc(absl::Status(st.code(), absl::StrCat("pushes[", i, "] (character ",
                                                         p.character(), "): ", st.message())));
    }
    resp->add_queued_frames(queued);
  }
  engine_->Wake();
  return grpc::Status::OK;
}

grpc::Status MotionServiceImpl::DoCloseCrowd(grpc::CallbackServerContext* ctx,
                                             const undriven::v1::CloseCrowdRequest* req,
                                             undriven::v1::CloseCrowdResponse* resp) {
  absl::StatusOr<Principal> who = Authenticate(ctx);
  if (!who.ok()) return ToGrpc(who.status());
  absl::StatusOr<std::shared_ptr<Crowd>> c = FindOwnedCrowd(req->crowd_id(), *who);
  absl::StatusOr<uint64_t> n = c.ok() ? engine_->CloseCrowd((*c)->id()) : c.status();
  if (!n.ok()) return ToGrpc(n.status());
  resp->set_frames_generated(*n);
  return grpc::Status::OK;
}

}  // namespace undriven
