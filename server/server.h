// UndrivenServer: the whole service in one object (models, engine, gRPC
// server with health and reflection, Prometheus registry), so the binary and
// the end-to-end tests run the same thing.
#ifndef UNDRIVEN_SERVER_SERVER_H_
#define UNDRIVEN_SERVER_SERVER_H_

#include <atomic>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "grpcpp/grpcpp.h"
#include "prometheus/registry.h"
#include "server/admin_service.h"
#include "server/clock.h"
#include "server/key_first_service.h"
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
  double quality_margin = 0.25;  // ModelManagerOptions::quality_margin
  // The step's inference kernel (kAuto: AVX-512, else AVX2 + FMA, else Eigen).
  PackedMlp::Kernel kernel = PackedMlp::Kernel::kAuto;
  std::map<std::string, PolicyLowRank> low_rank = {};  // ModelManagerOptions::low_rank
  int max_receive_message_bytes = 4 << 20;
  // Descriptors kept free of client connections (server/accept_guard.h).
  int fd_reserve = 64;
  ServiceOptions service;

  // Security (README "Security"). PEM files: with cert and key the port
  // speaks TLS only; with a client CA as well, clients must present a
  // certificate it signed (mTLS).
  std::string tls_cert_file, tls_key_file, tls_client_ca_file;
  // API keys (server/auth.h); empty: no authentication.
  std::string api_keys_file;
  // AdminService (Reload) without a key: only on this address, loopback by
  // default; empty = no admin listener (Reload then needs an admin key on
  // the main port).
  std::string admin_address = "127.0.0.1:50053";
  bool reflection = false;  // gRPC server reflection on the main port

  // Transport limits: per-connection concurrent streams, connections idle
  // this long are closed, connections older than max_connection_age (0 = no
  // limit) are closed after a grace for their streams, and the memory gRPC
  // may use for all calls together.
  int max_concurrent_streams = 1024;
  absl::Duration max_connection_idle = absl::Minutes(5);
  absl::Duration max_connection_age = absl::ZeroDuration();
  absl::Duration max_connection_age_grace = absl::Seconds(30);
  int64_t memory_quota_bytes = int64_t{2} << 30;
  // Bytes a client may send on a call before the server has read them (the
  // HTTP/2 stream window, fixed; 0: gRPC's own, grown with the measured
  // bandwidth-delay product). A call refused at its start (no key) costs at
  // most this much of its message in flight.
  int receive_window_bytes = 256 << 10;
};

class UndrivenServer {
 public:
  // `clock` may be null (real time); it must outlive the server.
  explicit UndrivenServer(ServerOptions options, const Clock* clock = nullptr);
  ~UndrivenServer();

  // Loads the models and API keys, starts the engine and listens. Returns
  // the bound port (admin_port() then says the admin listener's).
  // FailedPrecondition naming the folder when a model has no loadable
  // version (unless wait_for_models).
  absl::StatusOr<int> Start();
  // Drains: health NOT_SERVING and new sessions refused with UNAVAILABLE at
  // once, while the listener stays up and running sessions stream for
  // `drain` (a load balancer moves traffic meanwhile); then every session
  // ends with UNAVAILABLE and in-flight calls get `grace` to finish.
  void Shutdown(absl::Duration drain, absl::Duration grace = absl::Seconds(1));
  // Re-reads the API keys file (SIGHUP); a bad file keeps the keys in force.
  absl::Status ReloadApiKeys();
  int admin_port() const { return admin_port_; }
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
  std::unique_ptr<KeyFirstService> key_first_;  // motion_'s calls but Drive
  std::unique_ptr<AdminServiceImpl> admin_, trusted_admin_;
  std::unique_ptr<Authenticator> auth_;
  std::unique_ptr<grpc::Server> server_, admin_server_;
  int admin_port_ = 0;
  std::atomic<bool> draining_{false};
  std::atomic<bool> started_{false};
  bool shut_down_ = false;
};

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_SERVER_H_
