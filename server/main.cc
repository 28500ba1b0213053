// undriven-server: serves motion sessions over gRPC.
//
//   undriven-server --model_root=models --models=face,body [--port=50051] [--metrics_port=9464]
//
// The first model is the default. New versions under the model root are
// picked up every --poll_seconds (or on AdminService.Reload). SIGTERM /
// SIGINT: health goes NOT_SERVING, every session ends with an UNAVAILABLE
// status, and the server drains for up to --drain_seconds. --help lists
// every flag.
#include <csignal>
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "engine/util/command_line.h"
#include "prometheus/exposer.h"
#include "server/log.h"
#include "server/server.h"

ABSL_FLAG(std::string, model_root, "models", "folder of <model>/<version>/model.ckpt");
ABSL_FLAG(std::vector<std::string>, models, {"face"},
          "models to serve, comma-separated; the first is the default");
ABSL_FLAG(
    bool, wait_for_models, false,
    "start even when a model has no loadable version yet (warn, and load it once one appears); "
    "without it that is an error");
ABSL_FLAG(std::string, host, "0.0.0.0", "address the gRPC and metrics ports bind to");
ABSL_FLAG(int, port, 50051, "gRPC port (0 picks a free one; the chosen port is printed)");
ABSL_FLAG(int, metrics_port, 9464, "Prometheus metrics port (0: no metrics endpoint)");
ABSL_FLAG(double, poll_seconds, 5, "how often to look for new model versions (0: only on Reload)");
ABSL_FLAG(double, drain_seconds, 10, "on SIGTERM / SIGINT, how long in-flight calls get to finish");
ABSL_FLAG(int, max_sessions, 4096, "sessions the server holds at most");
ABSL_FLAG(double, idle_timeout_seconds, 30,
          "a session without a subscriber is closed after this long");
ABSL_FLAG(double, tick_ms, 4,
          "the engine batches the frames due within one tick into one step per model (0.1 .. 50)");
ABSL_FLAG(std::string, weights, "fp32",
          "precision of the policies' step weights: fp32, or bf16 (half the bytes per small batch, "
          "relative "
          "weight error <= 2^-8; AVX-512 CPUs only, fp32 elsewhere, as the log says)");

namespace undriven {
namespace {

constexpr char kUsage[] =
    "undriven-server: serves motion sessions over gRPC.\n"
    "usage: undriven-server --model_root=DIR --models=face,body [--port=50051] [flags]";

struct ServerCommand {
  ServerOptions server;
  std::string host;
  int metrics_port = 0;
  double drain_seconds = 0;
};

absl::StatusOr<ServerCommand> ServerCommandFromFlags() {
  ServerCommand c;
  ServerOptions& so = c.server;
  so.model_root = absl::GetFlag(FLAGS_model_root);
  so.models.clear();
  for (const std::string& m : absl::GetFlag(FLAGS_models)) {
    if (!m.empty()) so.models.push_back(m);
  }
  if (so.models.empty()) return absl::InvalidArgumentError("--models must name at least one model");
  so.wait_for_models = absl::GetFlag(FLAGS_wait_for_models);
  c.host = absl::GetFlag(FLAGS_host);
  const int port = absl::GetFlag(FLAGS_port);
  c.metrics_port = absl::GetFlag(FLAGS_metrics_port);
  if (port < 0 || port > 65535)
    return absl::InvalidArgumentError(absl::StrCat("--port=", port, ": must be 0..65535"));
  if (c.metrics_port < 0 || c.metrics_port > 65535) {
    return absl::InvalidArgumentError(
        absl::StrCat("--metrics_port=", c.metrics_port, ": must be 0..65535"));
  }
  so.address = absl::StrCat(c.host, ":", port);
  const double poll = absl::GetFlag(FLAGS_poll_seconds), tick = absl::GetFlag(FLAGS_tick_ms);
  c.drain_seconds = absl::GetFlag(FLAGS_drain_seconds);
  const double idle = absl::GetFlag(FLAGS_idle_timeout_seconds);
  if (!(poll >= 0)) return absl::InvalidArgumentError("--poll_seconds must be >= 0");
  if (!(c.drain_seconds >= 0)) return absl::InvalidArgumentError("--drain_seconds must be >= 0");
  if (!(idle > 0)) return absl::InvalidArgumentError("--idle_timeout_seconds must be > 0");
  if (!(tick >= 0.1 && tick <= 50))
    return absl::InvalidArgumentError(absl::StrCat("--tick_ms=", tick, ": must be 0.1 .. 50"));
  so.poll_period = absl::Seconds(poll);
  so.engine.max_sessions = absl::GetFlag(FLAGS_max_sessions);
  if (so.engine.max_sessions < 1) return absl::InvalidArgumentError("--max_sessions must be >= 1");
  so.engine.idle_timeout = absl::Seconds(idle);
  so.engine.tick_interval = absl::Microseconds(static_cast<int64_t>(tick * 1000));
  const std::string weights = absl::GetFlag(FLAGS_weights);
  if (absl::Status s = CheckChoice("weights", weights, {"fp32", "bf16"}); !s.ok()) return s;
  so.weights = weights == "bf16" ? PackedMlp::Precision::kBf16 : PackedMlp::Precision::kFp32;
  return c;
}

absl::Status Run(const ServerCommand& c) {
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

  UndrivenServer server(c.server);
  std::unique_ptr<prometheus::Exposer> exposer;
  if (c.metrics_port > 0) {
    try {
      exposer = std::make_unique<prometheus::Exposer>(absl::StrCat(c.host, ":", c.metrics_port));
      exposer->RegisterCollectable(server.registry());
    } catch (const std::exception& e) {
      return absl::UnavailableError(
          absl::StrCat("cannot serve metrics on port ", c.metrics_port, ": ", e.what()));
    }
  }
  absl::StatusOr<int> port = server.Start();
  if (!port.ok()) return port.status();
  LogInfo(absl::StrCat("serving on ", c.host, ":", *port, ", metrics on port ", c.metrics_port,
                       ", models under ", c.server.model_root));
  std::printf("listening on port %d\n", *port);
  std::fflush(stdout);
  int sig = 0;
  sigwait(&sigs, &sig);
  LogInfo(absl::StrCat("signal ", sig, ": draining for up to ", c.drain_seconds, " s"));
  server.Shutdown(absl::Seconds(c.drain_seconds));
  LogInfo("stopped");
  return absl::OkStatus();
}

}  // namespace
}  // namespace undriven

int main(int argc, char** argv) {
  const undriven::ParsedCommandLine cl =
      undriven::ParseCommandLineOrExit(argc, argv, undriven::kUsage);
  if (!cl.positional.empty()) {
    return undriven::ExitCode(
        "undriven-server",
        absl::InvalidArgumentError("unexpected argument '" + cl.positional[0] + "'"));
  }
  absl::StatusOr<undriven::ServerCommand> c = undriven::ServerCommandFromFlags();
  if (!c.ok()) return undriven::ExitCode("undriven-server", c.status());
  absl::Status s = undriven::Run(*c);
  // A model with nothing to serve is a setup error, like a bad flag.
  if (s.code() == absl::StatusCode::kFailedPrecondition)
    s = absl::InvalidArgumentError(s.message());
  return undriven::ExitCode("undriven-server", s);
}
