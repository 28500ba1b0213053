// undriven-server: serves motion sessions over gRPC.
//
//   undriven-server --model_root=models --models=face,body [--port=50051] [--metrics_port=9464]
//
// The first model is the default. New versions under the model root are
// picked up every --poll_seconds (or on AdminService.Reload). SIGTERM / SIGINT:
// health goes NOT_SERVING, every session ends with an UNAVAILABLE status,
// and the server drains for up to --drain_seconds.
#include <csignal>
#include <cstdio>
#include <memory>
#include <string>
#include <thread>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "grpcpp/ext/proto_server_reflection_plugin.h"
#include "grpcpp/grpcpp.h"
#include "grpcpp/health_check_service_interface.h"
#include "prometheus/exposer.h"
#include "prometheus/registry.h"
#include "server/clock.h"
#include "server/engine.h"
#include "server/log.h"
#include "server/model_manager.h"
#include "server/service.h"

namespace undriven {
namespace {

struct ServerFlags {
  std::string model_root = "models";
  std::vector<std::string> models = {"face"};
  std::string host = "0.0.0.0";
  int port = 50051;
  int metrics_port = 9464;
  double poll_seconds = 5;
  double drain_seconds = 10;
  int max_sessions = 4096;
  double idle_timeout_seconds = 30;
};

bool ParseFlags(int argc, char** argv, ServerFlags* f) {
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    size_t eq = a.find('=');
    std::string k = a.substr(0, eq), v = eq == std::string::npos ? "" : a.substr(eq + 1);
    bool ok = true;
    if (k == "--model_root") f->model_root = v;
    else if (k == "--models") f->models = absl::StrSplit(v, ',', absl::SkipEmpty());
    else if (k == "--host") f->host = v;
    else if (k == "--port") ok = absl::SimpleAtoi(v, &f->port);
    else if (k == "--metrics_port") ok = absl::SimpleAtoi(v, &f->metrics_port);
    else if (k == "--poll_seconds") ok = absl::SimpleAtod(v, &f->poll_seconds);
    else if (k == "--drain_seconds") ok = absl::SimpleAtod(v, &f->drain_seconds);
    else if (k == "--max_sessions") ok = absl::SimpleAtoi(v, &f->max_sessions);
    else if (k == "--idle_timeout_seconds") ok = absl::SimpleAtod(v, &f->idle_timeout_seconds);
    else {
      std::fprintf(stderr, "undriven-server: unknown flag %s\n", k.c_str());
      return false;
    }
    if (!ok) {
      std::fprintf(stderr, "undriven-server: bad value for %s: '%s'\n", k.c_str(), v.c_str());
      return false;
    }
  }
  if (f->models.empty()) {
    std::fprintf(stderr, "undriven-server: --models must name at least one model\n");
    return false;
  }
  return true;
}

int Main(int argc, char** argv) {
  ServerFlags flags;
  if (!ParseFlags(argc, argv, &flags)) {
    std::fputs("usage: undriven-server --model_root=DIR --models=a,b [--host=0.0.0.0 --port=50051 --metrics_port=9464 "
               "--poll_seconds=5 --drain_seconds=10 --max_sessions=4096 --idle_timeout_seconds=30]\n",
               stderr);
    return 2;
  }
  // Signals are taken by a thread of ours (sigwait), not a handler.
  sigset_t sigs;
  sigemptyset(&sigs);
  sigaddset(&sigs, SIGTERM);
  sigaddset(&sigs, SIGINT);
  pthread_sigmask(SIG_BLOCK, &sigs, nullptr);

  auto registry = std::make_shared<prometheus::Registry>();
  ServerMetrics metrics(registry.get());
  std::unique_ptr<prometheus::Exposer> exposer;
  if (flags.metrics_port > 0) {
    try {
      exposer = std::make_unique<prometheus::Exposer>(absl::StrCat(flags.host, ":", flags.metrics_port));
      exposer->RegisterCollectable(registry);
    } catch (const std::exception& e) {
      LogWarning(absl::StrCat("cannot serve metrics on port ", flags.metrics_port, ": ", e.what()));
      return 1;
    }
  }
  RealClock clock;
  ModelManager models(flags.model_root, flags.models, &metrics);
  for (const auto& r : models.Poll()) {
    LogInfo(absl::StrCat("model ", r.model, ": version ", r.version, " (", r.outcome, ")"));
  }
  EngineOptions eo;
  eo.max_sessions = flags.max_sessions;
  eo.idle_timeout = absl::Seconds(flags.idle_timeout_seconds);
  MotionEngine engine(&models, &clock, &metrics, eo);
  MotionServiceImpl motion(&engine, &models, &metrics, &clock);
  AdminServiceImpl admin(&models);

  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  int bound_port = 0;
  builder.AddListeningPort(absl::StrCat(flags.host, ":", flags.port), grpc::InsecureServerCredentials(), &bound_port);
  builder.RegisterService(&motion);
  builder.RegisterService(&admin);
  builder.SetMaxReceiveMessageSize(4 << 20);
  // Keep hour-long streams alive through idle proxies; allow client pings.
  builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_TIME_MS, 20000);
  builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_TIMEOUT_MS, 10000);
  builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_PERMIT_WITHOUT_CALLS, 1);
  builder.AddChannelArgument(GRPC_ARG_HTTP2_MIN_RECV_PING_INTERVAL_WITHOUT_DATA_MS, 5000);
  builder.AddChannelArgument(GRPC_ARG_HTTP2_MAX_PINGS_WITHOUT_DATA, 0);
  std::unique_ptr<grpc::Server> server = builder.BuildAndStart();
  if (!server || bound_port == 0) {
    LogWarning(absl::StrCat("cannot listen on ", flags.host, ":", flags.port));
    return 1;
  }
  auto set_health = [&](bool serving) {
    auto* h = server->GetHealthCheckService();
    h->SetServingStatus(serving);
    h->SetServingStatus("undriven.v1.MotionService", serving);
  };
  set_health(models.AnyLoaded());
  engine.Start();
  models.StartPolling(absl::Seconds(flags.poll_seconds));
  // Health follows model availability (a model may appear later).
  std::atomic<bool> stopping{false};
  std::thread health([&] {
    while (!stopping.load()) {
      set_health(models.AnyLoaded());
      std::this_thread::sleep_for(std::chrono::milliseconds(500));
    }
  });
  LogInfo(absl::StrCat("serving on ", flags.host, ":", bound_port, ", metrics on ", flags.metrics_port,
                       ", models under ", flags.model_root));
  std::printf("listening on port %d\n", bound_port);
  std::fflush(stdout);

  int sig = 0;
  sigwait(&sigs, &sig);
  LogInfo(absl::StrCat("signal ", sig, ": draining for up to ", flags.drain_seconds, " s"));
  stopping = true;
  health.join();
  set_health(false);
  engine.CloseAll(absl::UnavailableError("server is shutting down; reconnect with initial_frames to resume"));
  server->Shutdown(std::chrono::system_clock::now() +
                   std::chrono::milliseconds(static_cast<int64_t>(flags.drain_seconds * 1000)));
  engine.Stop();
  models.Stop();
  LogInfo("stopped");
  return 0;
}

}  // namespace
}  // namespace undriven

int main(int argc, char** argv) { return undriven::Main(argc, argv); }
