#include "server/key_first_service.h"

#include "server/frame_streams.h"

namespace undriven {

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
  stream("Subscribe", small, &NewSubscribeStream);
  unary("PushTokens", limits.max_push_bytes,
        &ParseAndHandle<v1::PushTokensRequest, v1::PushTokensResponse, &M::DoPushTokens>);
  unary("PushAction", small,
        &ParseAndHandle<v1::PushActionRequest, v1::PushActionResponse, &M::DoPushAction>);
  unary("PushChannels", limits.max_channels_bytes,
        &ParseAndHandle<v1::PushChannelsRequest, v1::PushChannelsResponse, &M::DoPushChannels>);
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
  stream("SubscribeCrowd", large, &NewCrowdStream);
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
