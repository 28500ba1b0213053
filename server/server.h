// UndrivenServer: the whole service in one object (models, engine, gRPC
// server with health and reflection, Prometheus registry), so the binary and
// the end-to-end tests run the same thing.
#ifndef UNDRIVEN_SERVER_SERVER_H_
#define UNDRIVEN_SERVER_SERVER_H_

#include <atomic>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "grpcpp/grpcpp.h"
#include "prometheus/registry.h"
#include "server/clock.h"
#include "server/metrics.h"
#include "server/model_manager.h"
#include "server/motion_engine.h"
#include "server/service.h"

namespace undriven {

struct ServerOptions {
  std::string model_root = "models";
  std::vector<std::string> models = {"face"};
  std::string address = "0.0.0.0:50051";          // port 0 picks a free one
  absl::Duration poll_period = absl::Seconds(5);  // <= 0: the loader thread loads only on Reload
  // A model with no loadable version at Start(): false = Start() fails
  // naming the folder; true = serve the others and wait for it (a warning
  // per model; it is loaded once a version appears).
  bool wait_for_models = false;
  EngineOptions engine;
  // Precision of the policies' weights in the step (bf16: opt-in, AVX-512 CPUs).
  PackedMlp::Precision weights = PackedMlp::Precision::kFp32;
  int max_receive_message_bytes = 4 << 20;
};

class UndrivenServer {
 public:
  // `clock` may be null (real time); it must outlive the server.
  explicit UndrivenServer(ServerOptions options, const Clock* clock = nullptr);
  ~UndrivenServer();

  // Loads the models, starts the engine and listens. Returns the bound port.
  // FailedPrecondition naming the folder when a model has no loadable
  // version (unless wait_for_models).
  absl::StatusOr<int> Start();
  // Health NOT_SERVING, every session ends with UNAVAILABLE, in-flight calls
  // get up to `drain` to finish.
  void Shutdown(absl::Duration drain);
  // SERVING iff a model is loaded and the server is not draining. Called on
  // every model swap and on Shutdown.
  void UpdateHealth();

  MotionEngine& engine() { return *engine_; }
  ModelManager& models() { return *models_; }
  std::shared_ptr<prometheus::Registry> registry() { return registry_; }
  ServerMetrics& metrics() { return *metrics_; }

 private:
  ServerOptions options_;
  RealClock real_clock_;
  const Clock* clock_;
  std::shared_ptr<prometheus::Registry> registry_;
  std::unique_ptr<ServerMetrics> metrics_;
  std::unique_ptr<ModelManager> models_;
  std::unique_ptr<MotionEngine> engine_;
  std::unique_ptr<MotionServiceImpl> motion_;
  std::unique_ptr<AdminServiceImpl> admin_;
  std::unique_ptr<grpc::Server> server_;
  std::atomic<bool> draining_{false};
  std::atomic<bool> started_{false};
  bool shut_down_ = false;
};

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_SERVER_H_
