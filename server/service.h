// The gRPC front end: MotionService and AdminService on the callback API.
//
// Handlers validate, then call the engine; they never block. Frame streams
// are reactors (one write in flight, the next started from OnWriteDone or
// when the engine delivers frames). absl::Status becomes grpc::Status in one
// place (ToGrpc).
#ifndef UNDRIVEN_SERVER_SERVICE_H_
#define UNDRIVEN_SERVER_SERVICE_H_

#include "grpcpp/grpcpp.h"
#include "proto/undriven/v1/motion.grpc.pb.h"
#include "server/model_manager.h"
#include "server/motion_engine.h"

namespace undriven {

grpc::Status ToGrpc(const absl::Status& s);

// Converts a request into engine options; InvalidArgument names the field.
absl::StatusOr<SessionOptions> ToSessionOptions(const undriven::v1::CreateSessionRequest& req,
                                                int dim_hint);

class MotionServiceImpl final : public undriven::v1::MotionService::CallbackService {
 public:
  // Both must outlive the service.
  MotionServiceImpl(MotionEngine* engine, ModelManager* models, ServerMetrics* metrics,
                    const Clock* clock)
      : engine_(engine), models_(models), metrics_(metrics), clock_(clock) {}

  grpc::ServerUnaryReactor* CreateSession(grpc::CallbackServerContext* ctx,
                                          const undriven::v1::CreateSessionRequest* req,
                                          undriven::v1::CreateSessionResponse* resp) override;
  grpc::ServerWriteReactor<undriven::v1::FrameStreamMessage>* Subscribe(
      grpc::CallbackServerContext* ctx, const undriven::v1::SubscribeRequest* req) override;
  grpc::ServerUnaryReactor* PushTokens(grpc::CallbackServerContext* ctx,
                                       const undriven::v1::PushTokensRequest* req,
                                       undriven::v1::PushTokensResponse* resp) override;
  grpc::ServerBidiReactor<undriven::v1::DriveRequest, undriven::v1::FrameStreamMessage>* Drive(
      grpc::CallbackServerContext* ctx) override;
  grpc::ServerUnaryReactor* CloseSession(grpc::CallbackServerContext* ctx,
                                         const undriven::v1::CloseSessionRequest* req,
                                         undriven::v1::CloseSessionResponse* resp) override;
  grpc::ServerUnaryReactor* GetModelInfo(grpc::CallbackServerContext* ctx,
                                         const undriven::v1::GetModelInfoRequest* req,
                                         undriven::v1::ModelInfo* resp) override;

  // For the Drive reactor.
  absl::StatusOr<std::shared_ptr<Session>> Create(const undriven::v1::CreateSessionRequest& req);
  absl::Status Push(const undriven::v1::PushTokensRequest& req, int64_t* queued);
  MotionEngine* engine() { return engine_; }
  ServerMetrics* metrics() { return metrics_; }
  const Clock* clock() { return clock_; }

  static constexpr int64_t kMaxChunkFrames = 32;
  static constexpr uint32_t kMaxFramesPerMessage = 8;

 private:
  MotionEngine* engine_;
  ModelManager* models_;
  ServerMetrics* metrics_;
  const Clock* clock_;
};

class AdminServiceImpl final : public undriven::v1::AdminService::CallbackService {
 public:
  explicit AdminServiceImpl(ModelManager* models) : models_(models) {}
  grpc::ServerUnaryReactor* Reload(grpc::CallbackServerContext* ctx,
                                   const undriven::v1::ReloadRequest* req,
                                   undriven::v1::ReloadResponse* resp) override;

 private:
  ModelManager* models_;
};

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_SERVICE_H_
