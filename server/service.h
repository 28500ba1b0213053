// The gRPC front end: MotionService on the callback API (AdminService:
// server/admin_service.h).
//
// Handlers authenticate (API keys, server/auth.h), validate (server/
// request_validation.h), then call the engine; they never block. Every
// method but Drive reaches its handler through KeyFirstService
// (server/key_first_service.h: the key before the message is read); frame
// streams are reactors (server/frame_streams.h: one write in flight, the
// next started from OnWriteDone or when the engine delivers frames).
// absl::Status becomes grpc::Status in one place (ToGrpc).
//
// With API keys every session belongs to the key that created it; any other
// key is told NOT_FOUND, exactly as for an id that does not exist.
#ifndef UNDRIVEN_SERVER_SERVICE_H_
#define UNDRIVEN_SERVER_SERVICE_H_

#include <map>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/container/flat_hash_map.h"
#include "absl/synchronization/mutex.h"
#include "grpcpp/generic/async_generic_service.h"
#include "grpcpp/grpcpp.h"
#include "proto/undriven/v1/motion.grpc.pb.h"
#include "server/auth.h"
#include "server/model_manager.h"
#include "server/motion_engine.h"
#include "server/rate_limiter.h"
#include "server/request_validation.h"

namespace undriven {

grpc::Status ToGrpc(const absl::Status& s);

// Who is calling, from the call's `authorization` header (Principal{} when
// keys are off; Unauthenticated without a valid key).
absl::StatusOr<Principal> AuthenticateCall(const Authenticator* auth,
                                           const grpc::CallbackServerContext* ctx);

// The end of a closed session's stream, watched: if the client does not
// take the rest (frames, then the StreamStatus) within the deadline, the call
// is cancelled. Shared by the stream (which
// calls Done before it goes) and the service's watcher. Thread-safe.
class FinalWriteWatch {
 public:
  explicit FinalWriteWatch(grpc::CallbackServerContext* ctx) : ctx_(ctx) {}
  void SetDeadline(absl::Time deadline) {
    absl::MutexLock l(&mu_);
    deadline_ = deadline;
  }
  void Done();
  // Cancels the call if it is past the deadline; true once nothing is left to watch.
  bool CancelIfOverdue(absl::Time now);
  bool cancelled() const { return cancelled_; }

 private:
  absl::Mutex mu_;
  grpc::CallbackServerContext* ctx_ ABSL_GUARDED_BY(mu_);
  absl::Time deadline_ ABSL_GUARDED_BY(mu_) = absl::InfiniteFuture();
  bool cancelled_ = false;
};

struct ServiceOptions {
  RequestLimits limits;
  // With API keys: sessions one key may hold at once (0 = no limit beyond
  // the server's), and its CreateSession rate.
  int max_sessions_per_key = 0;
  // With API keys: crowd characters one key may animate at once (0: no limit
  // but the server's max_crowd_characters).
  int max_crowd_characters_per_key = 0;
  double create_rate_per_key = 0;  // per second; 0 = unlimited
  double create_burst_per_key = 0;
  // How long a closed session's stream may take to deliver what is left
  // (frames, its StreamStatus) before the call is cancelled.
  absl::Duration final_write_timeout = absl::Seconds(5);
};

// Every MotionService method whose first message gRPC would read before its
// handler runs (the unary and server-streaming ones) is served by
// KeyFirstService (below) instead: its generic handler runs at call start, so
// a caller without a key is answered before a byte of its message is read.
// Drive (bidirectional) reads only after its reactor checked the key.
using MotionServiceBase = undriven::v1::MotionService::WithGenericMethod_CreateSession<
    undriven::v1::MotionService::WithGenericMethod_Subscribe<
        undriven::v1::MotionService::WithGenericMethod_PushTokens<
            undriven::v1::MotionService::WithGenericMethod_PushAction<
                undriven::v1::MotionService::WithGenericMethod_PushChannels<
                    undriven::v1::MotionService::WithGenericMethod_CloseSession<
                        undriven::v1::MotionService::WithGenericMethod_GetModelInfo<
                            undriven::v1::MotionService::WithGenericMethod_GetTokenCatalogue<
                                undriven::v1::MotionService::WithGenericMethod_EncodeFrames<
                                    undriven::v1::MotionService::WithGenericMethod_CreateCrowd<
                                        undriven::v1::MotionService::
                                            WithGenericMethod_SubscribeCrowd<
                                                undriven::v1::MotionService::
                                                    WithGenericMethod_PushCrowdTokens<
                                                        undriven::v1::MotionService::
                                                            WithGenericMethod_CloseCrowd<
                                                                undriven::v1::MotionService::
                                                                    CallbackService>>>>>>>>>>>>>;

class MotionServiceImpl final : public MotionServiceBase {
 public:
  // Everything must outlive the service; `auth` and `metrics` may be null.
  MotionServiceImpl(MotionEngine* engine, ModelManager* models, ServerMetrics* metrics,
                    const Clock* clock, const Authenticator* auth, ServiceOptions options);
  ~MotionServiceImpl() override;

  grpc::ServerBidiReactor<undriven::v1::DriveRequest, undriven::v1::FrameStreamMessage>* Drive(
      grpc::CallbackServerContext* ctx) override;
  // The crowd `id` if `who` owns it; NotFound otherwise (as if unknown).
  absl::StatusOr<std::shared_ptr<Crowd>> FindOwnedCrowd(const std::string& id,
                                                        const Principal& who);

  // Who is calling (Unauthenticated without a valid key, when keys are on).
  absl::StatusOr<Principal> Authenticate(const grpc::CallbackServerContext* ctx) const;
  // For the reactors (and KeyFirstService): the calls, after
  // authentication.
  grpc::Status DoCreateSession(grpc::CallbackServerContext* ctx,
                               const undriven::v1::CreateSessionRequest* req,
                               undriven::v1::CreateSessionResponse* resp);
  grpc::Status DoPushTokens(grpc::CallbackServerContext* ctx,
                            const undriven::v1::PushTokensRequest* req,
                            undriven::v1::PushTokensResponse* resp);
  grpc::Status DoPushAction(grpc::CallbackServerContext* ctx,
                            const undriven::v1::PushActionRequest* req,
                            undriven::v1::PushActionResponse* resp);
  grpc::Status DoPushChannels(grpc::CallbackServerContext* ctx,
                              const undriven::v1::PushChannelsRequest* req,
                              undriven::v1::PushChannelsResponse* resp);
  grpc::Status DoCloseSession(grpc::CallbackServerContext* ctx,
                              const undriven::v1::CloseSessionRequest* req,
                              undriven::v1::CloseSessionResponse* resp);
  grpc::Status DoGetModelInfo(grpc::CallbackServerContext* ctx,
                              const undriven::v1::GetModelInfoRequest* req,
                              undriven::v1::ModelInfo* resp);
  grpc::Status DoGetTokenCatalogue(grpc::CallbackServerContext* ctx,
                                   const undriven::v1::GetTokenCatalogueRequest* req,
                                   undriven::v1::TokenCatalogue* resp);
  grpc::Status DoCloseCrowd(grpc::CallbackServerContext* ctx,
                            const undriven::v1::CloseCrowdRequest* req,
                            undriven::v1::CloseCrowdResponse* resp);
  grpc::Status DoEncodeFrames(grpc::CallbackServerContext* ctx,
                              const undriven::v1::EncodeFramesRequest* req,
                              undriven::v1::EncodeFramesResponse* resp);
  grpc::Status DoCreateCrowd(grpc::CallbackServerContext* ctx,
                             const undriven::v1::CreateCrowdRequest* req,
                             undriven::v1::CreateCrowdResponse* resp);
  grpc::Status DoPushCrowdTokens(grpc::CallbackServerContext* ctx,
                                 const undriven::v1::PushCrowdTokensRequest* req,
                                 undriven::v1::PushCrowdTokensResponse* resp);
  absl::StatusOr<std::shared_ptr<Session>> Create(const undriven::v1::CreateSessionRequest& req,
                                                  const Principal& who);
  // The session `id` if `who` owns it; NotFound otherwise (as if unknown).
  absl::StatusOr<std::shared_ptr<Session>> FindOwned(const std::string& id, const Principal& who);
  absl::Status Push(const undriven::v1::PushTokensRequest& req, const Principal& who,
                    int64_t* queued);
  // A PushChannels into the session it names (Drive's too).
  absl::Status PushChannels(const undriven::v1::PushChannelsRequest& req, const Principal& who,
                            int* pending);
  // Cancels the stream if its final write is not done within the timeout.
  void WatchFinalWrite(std::shared_ptr<FinalWriteWatch> watch);
  MotionEngine* engine() { return engine_; }
  ServerMetrics* metrics() { return metrics_; }
  const Clock* clock() { return clock_; }

  static constexpr int64_t kMaxChunkFrames = 32;

  // Counts a refused request in the metrics, by reason.
  void Reject(const char* reason) const;

 private:
  void WatchLoop();

  MotionEngine* engine_;
  ModelManager* models_;
  ServerMetrics* metrics_;
  const Clock* clock_;
  const Authenticator* auth_;
  const ServiceOptions options_;
  CreateRateLimiter rate_;
  absl::Mutex watch_mu_;
  std::vector<std::shared_ptr<FinalWriteWatch>> watched_ ABSL_GUARDED_BY(watch_mu_);
  bool watch_stop_ ABSL_GUARDED_BY(watch_mu_) = false;
  std::thread watcher_;  // last: it runs WatchLoop on the members above
};

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_SERVICE_H_
