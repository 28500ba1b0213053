// undriven-server: serves motion sessions over gRPC.
//
//   undriven-server --model_root=models --models=face,body [--port=50051] [--metrics_port=9464]
//
// The first model is the default. New versions under the model root are
// picked up every --poll_seconds (or on AdminService.Reload). SIGTERM /
// SIGINT: health goes NOT_SERVING, every session ends with an UNAVAILABLE
// status, and the server drains for up to --drain_seconds. --help lists
// every flag; README "Security" says how to run it on a network.
#include <signal.h>
#include <unistd.h>

#include <cmath>
#include <csignal>
#include <cstdio>
#include <map>
#include <memory>
#include <string>
#include <thread>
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
ABSL_FLAG(std::string, host, "127.0.0.1",
          "address the gRPC port binds to (0.0.0.0: every interface; then use TLS and API keys)");
ABSL_FLAG(int, port, 50051, "gRPC port (0 picks a free one; the chosen port is printed)");
ABSL_FLAG(int, metrics_port, -2,
          "Prometheus metrics port (0: no metrics endpoint; default: 9464 with the default "
          "--port, --port + 3 with another, none with --port=0)");
ABSL_FLAG(std::string, metrics_host, "127.0.0.1", "address the metrics port binds to");
ABSL_FLAG(int, admin_port, -2,
          "port of the admin listener (AdminService.Reload without a key; -1: none, 0: any free; "
          "default: --port + 2, so 50053, and any free one with --port=0)");
ABSL_FLAG(std::string, admin_host, "127.0.0.1", "address the admin port binds to");
ABSL_FLAG(bool, reflection, false, "serve gRPC server reflection on the main port");
ABSL_FLAG(std::string, tls_cert, "", "PEM certificate chain: the gRPC ports speak TLS only");
ABSL_FLAG(std::string, tls_key, "", "PEM private key of --tls_cert");
ABSL_FLAG(std::string, tls_client_ca, "",
          "PEM CA: clients must present a certificate it signed (mTLS; needs --tls_cert)");
ABSL_FLAG(std::string, api_keys_file, "",
          "API keys, one 'key-id:secret[:admin]' a line; clients send 'authorization: Bearer "
          "<secret>'; re-read on SIGHUP. Sessions belong to the key that made them");
ABSL_FLAG(int, max_sessions_per_key, 256, "with API keys: sessions one key may hold at once");
ABSL_FLAG(int, max_crowd_characters_per_key, 16384,
          "with API keys: crowd characters one key may animate at once, over all its crowds "
          "(0: only --max_crowd_characters bounds them)");
ABSL_FLAG(double, create_rate_per_key, 50,
          "with API keys: CreateSession calls per second one key may make (bursts of twice that)");
ABSL_FLAG(double, stall_timeout_seconds, 7,
          "a session whose reader takes no frames for this long (paced or unpaced) is ended");
ABSL_FLAG(double, final_write_timeout_seconds, 5,
          "a closed session's stream that cannot deliver its last frames and status within this is "
          "cancelled");
ABSL_FLAG(int, max_concurrent_streams, 1024, "concurrent calls per client connection");
ABSL_FLAG(double, max_connection_idle_seconds, 300,
          "connections without calls are closed after this");
ABSL_FLAG(double, max_connection_age_seconds, 0,
          "connections are closed after this long, their streams getting "
          "--max_connection_age_grace_seconds (0: no limit)");
ABSL_FLAG(double, max_connection_age_grace_seconds, 30, "see --max_connection_age_seconds");
ABSL_FLAG(int, receive_window_kb, 256,
          "bytes (KiB) a client may send on a call before the server reads them (a fixed HTTP/2 "
          "window; 0: gRPC's adaptive one): bounds what a call refused at its start, without a "
          "key, has in flight");
ABSL_FLAG(int, memory_quota_mb, 2048,
          "request bytes being read at once over all calls: each call reserves its method's "
          "limit (EncodeFrames and crowds 4 MiB, CreateSession 1 MiB, PushTokens 64 KiB, the "
          "rest 4 KiB) before its message is read, and a call over it is RESOURCE_EXHAUSTED "
          "unread; the server's memory for them is about twice it (parsed copies, transport "
          "buffers: RESULTS §4.6). gRPC's transport gets the same quota (soft: it shrinks reads)");
ABSL_FLAG(double, quality_margin, 0.25,
          "a new version whose held-out score is worse than the serving one's by more than this "
          "(relative) is not served (AdminService.Reload with force serves it); < 0: no check");
ABSL_FLAG(double, poll_seconds, 5, "how often to look for new model versions (0: only on Reload)");
ABSL_FLAG(double, drain_seconds, 10, "on SIGTERM / SIGINT, how long in-flight calls get to finish");
ABSL_FLAG(int, max_sessions, 4096, "sessions the server holds at most");
ABSL_FLAG(int, max_crowd_characters, 65536,
          "characters the server animates in crowds at most (all crowds together; one crowd "
          "may hold them all)");
ABSL_FLAG(int, step_threads, 0,
          "threads that step a large batch (1 or 2; 0: 2 where the machine has 2+ cores)");
ABSL_FLAG(double, idle_timeout_seconds, 30,
          "a session without a subscriber is closed after this long");
ABSL_FLAG(double, tick_ms, 4,
          "the engine batches the frames due within one tick into one step per model (0.1 .. 50)");
ABSL_FLAG(std::string, kernel, "auto",
          "the policy step's inference kernel: auto (AVX-512 where the CPU has it, else AVX2 + "
          "FMA, else Eigen), avx512, avx2 or eigen (a kernel this CPU cannot run is an error)");
ABSL_FLAG(std::string, weights, "fp32",
          "precision of the policies' step: fp32; bf16 weights (half the bytes per small batch, "
          "relative weight error <= 2^-8; AVX-512 CPUs only, fp32 elsewhere, as the log says); or "
          "int16 (16-bit fixed-point weights and layer inputs, exact int32 sums: 1.1-2.3x the "
          "fp32 step's frames per second on AVX2 CPUs, RESULTS 9.6; fp32 on CPUs without AVX2)");
ABSL_FLAG(std::string, window_rank, "0",
          "0: the exact step; R > 0: the policies' past-frame window enters the first layer "
          "through R directions (fewer multiply-adds per frame, an approximation whose FD cost "
          "RESULTS measures; the load log says how much of the window term it leaves out); "
          "R for every model, or MODEL:R,... (a bare R: the models not named)");
ABSL_FLAG(std::string, hidden_rank, "0",
          "0: exact; R > 0: the policies' first hidden layer enters the second through R "
          "directions; R or MODEL:R,... as --window_rank");

namespace undriven {
namespace {

constexpr char kUsage[] =
    "undriven-server: serves motion sessions over gRPC.\n"
    "usage: undriven-server --model_root=DIR --models=face,body [--port=50051] [flags]";

// --admin_port / --metrics_port unset: placed by --port.
constexpr int kFollowPort = -2;
constexpr int kDefaultPort = 50051, kDefaultMetricsPort = 9464;

struct ServerCommand {
  ServerOptions server;
  std::string host, metrics_host;
  int port = 0;
  int metrics_port = 0;
  double drain_seconds = 0;
};

// The security and transport flags.
absl::Status SecurityFromFlags(ServerCommand* c) {
  ServerOptions& so = c->server;
  so.tls_cert_file = absl::GetFlag(FLAGS_tls_cert);
  so.tls_key_file = absl::GetFlag(FLAGS_tls_key);
  so.tls_client_ca_file = absl::GetFlag(FLAGS_tls_client_ca);
  so.api_keys_file = absl::GetFlag(FLAGS_api_keys_file);
  so.reflection = absl::GetFlag(FLAGS_reflection);
  int admin_port = absl::GetFlag(FLAGS_admin_port);
  // Unset: beside the main port, so that servers on other ports never clash.
  if (admin_port == kFollowPort) admin_port = c->port == 0 ? 0 : c->port + 2;
  if (admin_port < -1 || admin_port > 65535) {
    return absl::InvalidArgumentError(
        absl::StrCat("--admin_port=", admin_port, ": must be -1 (none) or 0..65535"));
  }
  so.admin_address =
      admin_port < 0 ? "" : absl::StrCat(absl::GetFlag(FLAGS_admin_host), ":", admin_port);
  so.service.max_sessions_per_key = absl::GetFlag(FLAGS_max_sessions_per_key);
  so.service.max_crowd_characters_per_key = absl::GetFlag(FLAGS_max_crowd_characters_per_key);
  if (so.service.max_crowd_characters_per_key < 0)
    return absl::InvalidArgumentError("--max_crowd_characters_per_key must be >= 0");
  so.service.create_rate_per_key = absl::GetFlag(FLAGS_create_rate_per_key);
  const double stall = absl::GetFlag(FLAGS_stall_timeout_seconds);
  const double idle = absl::GetFlag(FLAGS_max_connection_idle_seconds);
  const double age = absl::GetFlag(FLAGS_max_connection_age_seconds);
  const double grace = absl::GetFlag(FLAGS_max_connection_age_grace_seconds);
  if (!(stall > 0) || !(idle > 0) || !(age >= 0) || !(grace >= 0)) {
    return absl::InvalidArgumentError(
        "--stall_timeout_seconds and --max_connection_idle_seconds must be > 0, the age flags >= "
        "0");
  }
  if (so.service.max_sessions_per_key < 0 || !(so.service.create_rate_per_key >= 0)) {
    return absl::InvalidArgumentError(
        "--max_sessions_per_key and --create_rate_per_key must be >= 0");
  }
  so.engine.slow_client_timeout = absl::Seconds(stall);
  const double final_write = absl::GetFlag(FLAGS_final_write_timeout_seconds);
  if (!(final_write > 0))
    return absl::InvalidArgumentError("--final_write_timeout_seconds must be > 0");
  so.service.final_write_timeout = absl::Seconds(final_write);
  so.max_connection_idle = absl::Seconds(idle);
  so.max_connection_age = absl::Seconds(age);
  so.max_connection_age_grace = absl::Seconds(grace);
  so.max_concurrent_streams = absl::GetFlag(FLAGS_max_concurrent_streams);
  const int quota = absl::GetFlag(FLAGS_memory_quota_mb);
  if (so.max_concurrent_streams < 1 || quota < 16) {
    return absl::InvalidArgumentError("--max_concurrent_streams >= 1 and --memory_quota_mb >= 16");
  }
  so.memory_quota_bytes = int64_t{quota} << 20;
  const int window = absl::GetFlag(FLAGS_receive_window_kb);
  if (window < 0 || window > (1 << 20)) {
    return absl::InvalidArgumentError("--receive_window_kb must be in [0, 1048576]");
  }
  so.receive_window_bytes = window << 10;
  c->metrics_host = absl::GetFlag(FLAGS_metrics_host);
  return absl::OkStatus();
}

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
  c.port = port;
  c.metrics_port = absl::GetFlag(FLAGS_metrics_port);
  if (port < 0 || port > 65535)
    return absl::InvalidArgumentError(absl::StrCat("--port=", port, ": must be 0..65535"));
  if (c.metrics_port == kFollowPort) {
    c.metrics_port = port == kDefaultPort ? kDefaultMetricsPort : port == 0 ? 0 : port + 3;
  }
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
  so.engine.max_crowd_characters = absl::GetFlag(FLAGS_max_crowd_characters);
  if (so.engine.max_crowd_characters < 1)
    return absl::InvalidArgumentError("--max_crowd_characters must be >= 1");
  so.service.limits.max_crowd_characters = so.engine.max_crowd_characters;
  const int step_threads = absl::GetFlag(FLAGS_step_threads);
  if (step_threads < 0 || step_threads > 2)
    return absl::InvalidArgumentError("--step_threads must be 0, 1 or 2");
  so.engine.step_threads =
      step_threads > 0 ? step_threads : (std::thread::hardware_concurrency() >= 2 ? 2 : 1);
  so.engine.tick_interval = absl::Microseconds(static_cast<int64_t>(tick * 1000));
  const std::string weights = absl::GetFlag(FLAGS_weights);
  if (absl::Status s = CheckChoice("weights", weights, {"fp32", "bf16", "int16"}); !s.ok())
    return s;
  so.weights = *PackedMlp::PrecisionFromName(weights);
  const std::string kernel = absl::GetFlag(FLAGS_kernel);
  if (absl::Status s = CheckChoice("kernel", kernel, {"auto", "avx512", "avx2", "eigen"}); !s.ok())
    return s;
  so.kernel = *PackedMlp::KernelFromName(kernel);
  if (!PackedMlp::CpuRuns(so.kernel)) {
    return absl::InvalidArgumentError(
        absl::StrCat("--kernel=", kernel, ": this CPU cannot run it (it has ",
                     PackedMlp::CpuHasAvx512() ? "AVX-512F"
                     : PackedMlp::CpuHasAvx2() ? "AVX2 + FMA, no AVX-512F"
                                               : "neither AVX-512F nor AVX2 + FMA",
                     ")"));
  }
  absl::StatusOr<std::map<std::string, PolicyLowRank>> ranks =
      ParseLowRanks(absl::GetFlag(FLAGS_window_rank), absl::GetFlag(FLAGS_hidden_rank));
  if (!ranks.ok()) return ranks.status();
  so.low_rank = *std::move(ranks);
  so.quality_margin = absl::GetFlag(FLAGS_quality_margin);
  if (std::isnan(so.quality_margin)) return absl::InvalidArgumentError("--quality_margin is NaN");
  if (absl::Status s = SecurityFromFlags(&c); !s.ok()) return s;
  return c;
}

// Signals, taken by this thread (sigwait), not a handler: SIGHUP re-reads
// the API keys; the first SIGTERM / SIGINT drains (a thread of its own), a
// second one exits at once; SIGUSR1 says the drain is done.
void WaitForSignals(UndrivenServer* server, const sigset_t& sigs, double drain_seconds) {
  std::thread drainer;
  for (;;) {
    int sig = 0;
    sigwait(&sigs, &sig);
    if (sig == SIGHUP) {
      (void)server->ReloadApiKeys();
    } else if (sig == SIGUSR1 && drainer.joinable()) {
      break;
    } else if (sig == SIGTERM || sig == SIGINT) {
      if (drainer.joinable()) {
        LogWarning(absl::StrCat("signal ", sig, " while draining: exiting now"));
        std::fflush(stderr);
        std::_Exit(1);
      }
      LogInfo(absl::StrCat("signal ", sig, ": NOT_SERVING, draining for ", drain_seconds, " s"));
      drainer = std::thread([server, drain_seconds] {
        server->Shutdown(absl::Seconds(drain_seconds));
        kill(getpid(), SIGUSR1);
      });
    }
  }
  drainer.join();
}

absl::Status Run(const ServerCommand& c) {
  // absl::Mutex's deadlock detector builds a lock graph on every acquisition
  // (about 4 % of server CPU under load in a profile); the lock order is
  // fixed by design (engine, then session), so it is off in the binary.
  absl::SetMutexDeadlockDetectionMode(absl::OnDeadlockCycle::kIgnore);
  sigset_t sigs;
  sigemptyset(&sigs);
  for (int sig : {SIGTERM, SIGINT, SIGHUP, SIGUSR1}) sigaddset(&sigs, sig);
  pthread_sigmask(SIG_BLOCK, &sigs, nullptr);

  UndrivenServer server(c.server);
  std::unique_ptr<prometheus::Exposer> exposer;
  if (c.metrics_port > 0) {
    try {
      exposer =
          std::make_unique<prometheus::Exposer>(absl::StrCat(c.metrics_host, ":", c.metrics_port));
      exposer->RegisterCollectable(server.registry());
    } catch (const std::exception& e) {
      return absl::UnavailableError(absl::StrCat(
          "cannot serve metrics on ", c.metrics_host, ":", c.metrics_port,
          " (in use by another process? --metrics_port=N for another port, 0 for none): ",
          e.what()));
    }
  }
  absl::StatusOr<int> port = server.Start();
  if (!port.ok()) return port.status();
  LogInfo(absl::StrCat("serving on ", c.host, ":", *port,
                       c.server.tls_cert_file.empty() ? "" : " (TLS)", ", admin on ",
                       c.server.admin_address.empty() ? "none" : c.server.admin_address, " (port ",
                       server.admin_port(), "), metrics on ", c.metrics_host, ":", c.metrics_port,
                       ", models under ", c.server.model_root));
  std::printf("listening on port %d\n", *port);
  std::fflush(stdout);
  WaitForSignals(&server, sigs, c.drain_seconds);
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
