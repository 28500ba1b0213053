// undriven-server: serves motion sessions over gRPC.
//
//   undriven-server --model_root=models --models=face,body [--port=50051] [--metrics_port=9464]
//
// The first model is the default. New versions under the model root are
// picked up every --poll_seconds (or on AdminService.Reload). --tick_ms (4):
// the engine batches the frames due within one tick into one step per model.
// --weights=fp32|bf16 (fp32): the policies' weights in the step; bf16 halves
// what a small batch streams from memory, at a relative weight error <= 2^-8
// (AVX-512 CPUs only; fp32 elsewhere, as the log says).
// SIGTERM / SIGINT:
// health goes NOT_SERVING, every session ends with an UNAVAILABLE status,
// and the server drains for up to --drain_seconds.
#include <csignal>
#include <cstdio>
#include <memory>
#include <string>
#include <thread>

#include "absl/strings/numbers.h"
#include "absl/synchronization/mutex.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "prometheus/exposer.h"
#include "server/log.h"
#include "server/server.h"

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
  double tick_ms = 4;
  std::string weights = "fp32";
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
    else if (k == "--tick_ms") ok = absl::SimpleAtod(v, &f->tick_ms) && f->tick_ms >= 0.1 && f->tick_ms <= 50;
    else if (k == "--weights") ok = (f->weights = v) == "fp32" || v == "bf16";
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
  // absl::Mutex's deadlock detector builds a lock graph on every acquisition
  // (about 4 % of server CPU under load in a profile); the lock order is
  // fixed by design (engine, then session), so it is off in the binary.
  absl::SetMutexDeadlockDetectionMode(absl::OnDeadlockCycle::kIgnore);
  // Signals are taken by a thread of ours (sigwait), not a handler.
  sigset_t sigs;
  sigemptyset(&sigs);
  sigaddset(&sigs, SIGTERM);
  sigaddset(&sigs, SIGINT);
  pthread_sigmask(SIG_BLOCK, &sigs, nullptr);

  ServerOptions so;
  so.model_root = flags.model_root;
  so.models = flags.models;
  so.address = absl::StrCat(flags.host, ":", flags.port);
  so.poll_period = absl::Seconds(flags.poll_seconds);
  so.engine.max_sessions = flags.max_sessions;
  so.engine.idle_timeout = absl::Seconds(flags.idle_timeout_seconds);
  so.engine.tick_interval = absl::Microseconds(static_cast<int64_t>(flags.tick_ms * 1000));
  so.weights = flags.weights == "bf16" ? PackedMlp::Precision::kBf16 : PackedMlp::Precision::kFp32;
  UndrivenServer server(so);
  std::unique_ptr<prometheus::Exposer> exposer;
  if (flags.metrics_port > 0) {
    try {
      exposer = std::make_unique<prometheus::Exposer>(absl::StrCat(flags.host, ":", flags.metrics_port));
      exposer->RegisterCollectable(server.registry());
    } catch (const std::exception& e) {
      LogWarning(absl::StrCat("cannot serve metrics on port ", flags.metrics_port, ": ", e.what()));
      return 1;
    }
  }
  absl::StatusOr<int> port = server.Start();
  if (!port.ok()) {
    LogWarning(std::string(port.status().message()));
    return 1;
  }
  LogInfo(absl::StrCat("serving on ", flags.host, ":", *port, ", metrics on port ", flags.metrics_port,
                       ", models under ", flags.model_root));
  std::printf("listening on port %d\n", *port);
  std::fflush(stdout);
  int sig = 0;
  sigwait(&sigs, &sig);
  LogInfo(absl::StrCat("signal ", sig, ": draining for up to ", flags.drain_seconds, " s"));
  server.Shutdown(absl::Seconds(flags.drain_seconds));
  LogInfo("stopped");
  return 0;
}

}  // namespace
}  // namespace undriven

int main(int argc, char** argv) { return undriven::Main(argc, argv); }
