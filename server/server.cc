#include "server/server.h"

#include <chrono>

#include "absl/strings/str_cat.h"
#include "grpcpp/ext/proto_server_reflection_plugin.h"
#include "grpcpp/health_check_service_interface.h"
#include "server/log.h"

namespace undriven {

UndrivenServer::UndrivenServer(ServerOptions options, const Clock* clock)
    : options_(std::move(options)), clock_(clock ? clock : &real_clock_) {
  registry_ = std::make_shared<prometheus::Registry>();
  metrics_ = std::make_unique<ServerMetrics>(registry_.get());
  models_ = std::make_unique<ModelManager>(
      ModelManagerOptions{options_.model_root, options_.models, options_.weights}, metrics_.get());
  // Health follows model availability (a model may appear later).
  models_->AddSwapListener([this](const ServableModel&) { UpdateHealth(); });
  engine_ = std::make_unique<MotionEngine>(models_.get(), clock_, metrics_.get(), options_.engine);
  motion_ =
      std::make_unique<MotionServiceImpl>(engine_.get(), models_.get(), metrics_.get(), clock_);
  admin_ = std::make_unique<AdminServiceImpl>(models_.get());
}

UndrivenServer::~UndrivenServer() { Shutdown(absl::Seconds(1)); }

absl::StatusOr<int> UndrivenServer::Start() {
  for (const ReloadResult& r : models_->LoadNow()) {
    if (r.version > 0) continue;  // loaded (and logged)
    const std::string folder = absl::StrCat(options_.model_root, "/", r.model);
    const std::string why =
        r.outcome == ReloadOutcome::kFailed
            ? absl::StrCat("its newest version failed to load: ", r.status.message())
            : absl::StrCat("no version folder (", folder, "/<N>/model.ckpt) exists");
    if (!options_.wait_for_models) {
      return absl::FailedPreconditionError(
          absl::StrCat("model '", r.model, "' has no loadable version under ", folder, ": ", why,
                       " (--wait_for_models to wait for one)"));
    }
    LogWarning(absl::StrCat("waiting for model '", r.model, "': nothing loadable under ", folder,
                            " yet (", why, "); it is loaded when a version appears"));
  }
  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  int port = 0;
  builder.AddListeningPort(options_.address, grpc::InsecureServerCredentials(), &port);
  builder.RegisterService(motion_.get());
  builder.RegisterService(admin_.get());
  builder.SetMaxReceiveMessageSize(options_.max_receive_message_bytes);
  // Keep hour-long streams alive through idle proxies; accept client pings.
  builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_TIME_MS, 20000);
  builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_TIMEOUT_MS, 10000);
  builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_PERMIT_WITHOUT_CALLS, 1);
  builder.AddChannelArgument(GRPC_ARG_HTTP2_MIN_RECV_PING_INTERVAL_WITHOUT_DATA_MS, 5000);
  builder.AddChannelArgument(GRPC_ARG_HTTP2_MAX_PINGS_WITHOUT_DATA, 0);
  server_ = builder.BuildAndStart();
  if (!server_ || port == 0)
    return absl::UnavailableError(absl::StrCat("cannot listen on ", options_.address));
  started_ = true;
  UpdateHealth();
  engine_->Start();
  models_->Start(options_.poll_period);
  return port;
}

void UndrivenServer::UpdateHealth() {
  if (!started_.load()) return;
  const bool serving = !draining_.load() && models_->AnyLoaded();
  auto* h = server_->GetHealthCheckService();
  h->SetServingStatus(serving);
  h->SetServingStatus("undriven.v1.MotionService", serving);
}

void UndrivenServer::Shutdown(absl::Duration drain) {
  if (shut_down_) return;
  shut_down_ = true;
  draining_ = true;
  UpdateHealth();
  engine_->CloseAll(
      absl::UnavailableError("server is shutting down; reconnect with initial_frames to resume"));
  if (server_) {
    server_->Shutdown(std::chrono::system_clock::now() +
                      std::chrono::microseconds(absl::ToInt64Microseconds(drain)));
  }
  models_->Stop();
  engine_->Stop();
}

}  // namespace undriven
