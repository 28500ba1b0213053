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
  models_ = std::make_unique<ModelManager>(options_.model_root, options_.models, metrics_.get(), options_.weights);
  engine_ = std::make_unique<MotionEngine>(models_.get(), clock_, metrics_.get(), options_.engine);
  motion_ = std::make_unique<MotionServiceImpl>(engine_.get(), models_.get(), metrics_.get(), clock_);
  admin_ = std::make_unique<AdminServiceImpl>(models_.get());
}

UndrivenServer::~UndrivenServer() { Shutdown(absl::Seconds(1)); }

absl::StatusOr<int> UndrivenServer::Start() {
  for (const auto& r : models_->Poll()) {
    LogInfo(absl::StrCat("model ", r.model, ": version ", r.version, " (", r.outcome, ")"));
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
  if (!server_ || port == 0) return absl::UnavailableError(absl::StrCat("cannot listen on ", options_.address));
  UpdateHealth();
  engine_->Start();
  if (options_.poll_period > absl::ZeroDuration()) models_->StartPolling(options_.poll_period);
  // Health follows model availability (a model may appear later); the wait
  // ends at once on Shutdown.
  health_ = std::thread([this] {
    absl::MutexLock l(&health_mu_);
    auto stopping = [this]() ABSL_SHARED_LOCKS_REQUIRED(health_mu_) { return stop_health_; };
    while (!health_mu_.AwaitWithTimeout(absl::Condition(&stopping), absl::Milliseconds(200))) {
      UpdateHealth();
    }
  });
  return port;
}

void UndrivenServer::UpdateHealth() {
  if (!server_) return;
  const bool serving = !draining_.load() && models_->AnyLoaded();
  auto* h = server_->GetHealthCheckService();
  h->SetServingStatus(serving);
  h->SetServingStatus("undriven.v1.MotionService", serving);
}

void UndrivenServer::Shutdown(absl::Duration drain) {
  if (shut_down_) return;
  shut_down_ = true;
  draining_ = true;
  {
    absl::MutexLock l(&health_mu_);
    stop_health_ = true;
  }
  if (health_.joinable()) health_.join();
  UpdateHealth();
  engine_->CloseAll(absl::UnavailableError("server is shutting down; reconnect with initial_frames to resume"));
  if (server_) {
    server_->Shutdown(std::chrono::system_clock::now() +
                      std::chrono::microseconds(absl::ToInt64Microseconds(drain)));
  }
  engine_->Stop();
  models_->Stop();
}

}  // namespace undriven
