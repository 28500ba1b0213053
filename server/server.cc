#include "server/server.h"

#include <dlfcn.h>

#include <chrono>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "engine/util/file.h"
#include "grpcpp/health_check_service_interface.h"
#include "grpcpp/resource_quota.h"
#include "grpcpp/security/auth_metadata_processor.h"
#include "server/accept_guard.h"
#include "server/log.h"

namespace undriven {

UndrivenServer::UndrivenServer(ServerOptions options, const Clock* clock)
    : options_(std::move(options)), clock_(clock ? clock : &real_clock_) {
  registry_ = std::make_shared<prometheus::Registry>();
  metrics_ = std::make_unique<ServerMetrics>(registry_.get());
  models_ = std::make_unique<ModelManager>(
      ModelManagerOptions{options_.model_root, options_.models, options_.weights,
                          options_.quality_margin, options_.kernel, options_.low_rank},
      metrics_.get());
  // Health follows model availability (a model may appear later).
  models_->AddSwapListener([this](const ServableModel&) { UpdateHealth(); });
  // One set of session limits: the engine checks what the requests were checked against.
  EngineOptions engine = options_.engine;
  engine.session_limits = options_.service.limits.session;
  engine_ = std::make_unique<MotionEngine>(models_.get(), clock_, metrics_.get(), engine);
  auth_ = std::make_unique<Authenticator>(options_.api_keys_file);
  ServiceOptions service = options_.service;
  // The large requests are bounded by what the transport receives at all.
  service.limits.max_large_request_bytes = static_cast<size_t>(options_.max_receive_message_bytes);
  motion_ = std::make_unique<MotionServiceImpl>(engine_.get(), models_.get(), metrics_.get(),
                                                clock_, auth_.get(), service);
  key_first_ =
      std::make_unique<KeyFirstService>(motion_.get(), service.limits, options_.memory_quota_bytes);
  admin_ = std::make_unique<AdminServiceImpl>(models_.get(), auth_.get(), /*trusted=*/false);
  trusted_admin_ = std::make_unique<AdminServiceImpl>(models_.get(), auth_.get(), /*trusted=*/true);
}

UndrivenServer::~UndrivenServer() { Shutdown(absl::ZeroDuration()); }

absl::Status UndrivenServer::ReloadApiKeys() {
  absl::Status s = auth_->Reload();
  if (s.ok()) {
    LogInfo(absl::StrCat("API keys: ", auth_->num_keys(), " from ", options_.api_keys_file));
    // A key removed, or given a new secret, takes its sessions and crowds with it.
    const int closed = engine_->CloseOwnedExcept(
        auth_->Owners(), absl::UnauthenticatedError("the API key of this session was revoked"));
    if (closed > 0)
      LogInfo(absl::StrCat("closed ", closed, " sessions and crowds of revoked keys"));
  } else {
    LogWarning(absl::StrCat("API keys not reloaded (the old ones stay): ", s.message()));
  }
  return s;
}

namespace {

absl::StatusOr<std::shared_ptr<grpc::ServerCredentials>> ServerCredentials(const ServerOptions& o) {
  if (o.tls_cert_file.empty() && o.tls_key_file.empty()) {
    if (!o.tls_client_ca_file.empty()) {
      return absl::InvalidArgumentError("a TLS client CA needs --tls_cert and --tls_key");
    }
    return grpc::InsecureServerCredentials();
  }
  if (o.tls_cert_file.empty() || o.tls_key_file.empty()) {
    return absl::InvalidArgumentError("TLS needs both --tls_cert and --tls_key");
  }
  grpc::SslServerCredentialsOptions ssl;
  absl::StatusOr<std::string> cert = ReadFile(o.tls_cert_file), key = ReadFile(o.tls_key_file);
  if (!cert.ok()) return cert.status();
  if (!key.ok()) return key.status();
  ssl.pem_key_cert_pairs.push_back({*key, *cert});
  if (!o.tls_client_ca_file.empty()) {
    absl::StatusOr<std::string> ca = ReadFile(o.tls_client_ca_file);
    if (!ca.ok()) return ca.status();
    ssl.pem_root_certs = *ca;
    ssl.client_certificate_request = GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY;
  }
  return grpc::SslServerCredentials(ssl);
}

// With TLS and API keys: the key is checked when a call's headers arrive,
// before gRPC reads its message, so a caller without a valid key cannot make
// the server parse (and hold) megabytes of request. Health checks and
// reflection need no key. Without TLS gRPC 1.51 runs no processor
// (InsecureServerCredentials ignores it); the service checks every call
// itself then, after the message is read.
class KeyCheckAtCallStart : public grpc::AuthMetadataProcessor {
 public:
  KeyCheckAtCallStart(const Authenticator* auth, ServerMetrics* metrics)
      : auth_(auth), metrics_(metrics) {}
  bool IsBlocking() const override { return false; }  // constant-time compares only
  grpc::Status Process(const InputMetadata& md, grpc::AuthContext*, OutputMetadata*,
                       OutputMetadata*) override {
    if (auto path = md.find(":path"); path != md.end()) {
      const absl::string_view p(path->second.data(), path->second.size());
      if (absl::StartsWith(p, "/grpc.health.v1.") || absl::StartsWith(p, "/grpc.reflection."))
        return grpc::Status::OK;
    }
    auto it = md.find("authorization");
    absl::StatusOr<Principal> who = auth_->Authenticate(
        it == md.end() ? absl::string_view()
                       : absl::string_view(it->second.data(), it->second.size()));
    if (who.ok()) return grpc::Status::OK;
    metrics_->Rejected("unauthenticated_at_call_start").Increment();
    return grpc::Status(grpc::StatusCode::UNAUTHENTICATED, std::string(who.status().message()));
  }

 private:
  const Authenticator* auth_;
  ServerMetrics* metrics_;
};

bool IsLoopback(const std::string& address) {
  return absl::StartsWith(address, "127.") || absl::StartsWith(address, "localhost:") ||
         absl::StartsWith(address, "[::1]:");
}

void SetTransportLimits(const ServerOptions& o, grpc::ServerBuilder* b) {
  b->SetMaxReceiveMessageSize(o.max_receive_message_bytes);
  grpc::ResourceQuota quota("undriven");
  quota.Resize(static_cast<size_t>(o.memory_quota_bytes));
  b->SetResourceQuota(quota);
  b->AddChannelArgument(GRPC_ARG_MAX_CONCURRENT_STREAMS, o.max_concurrent_streams);
  if (o.receive_window_bytes > 0) {
    // A fixed window: a keyless caller's message is refused before it is
    // read (KeyFirstService), and what it may send meanwhile is this much.
    b->AddChannelArgument(GRPC_ARG_HTTP2_BDP_PROBE, 0);
    b->AddChannelArgument(GRPC_ARG_HTTP2_STREAM_LOOKAHEAD_BYTES, o.receive_window_bytes);
  }
  // gRPC binds with SO_REUSEPORT by default: a second server on a port in use
  // would start and silently take half of its connections.
  b->AddChannelArgument(GRPC_ARG_ALLOW_REUSEPORT, 0);
  b->AddChannelArgument(GRPC_ARG_MAX_CONNECTION_IDLE_MS,
                        static_cast<int>(absl::ToInt64Milliseconds(o.max_connection_idle)));
  if (o.max_connection_age > absl::ZeroDuration()) {
    b->AddChannelArgument(GRPC_ARG_MAX_CONNECTION_AGE_MS,
                          static_cast<int>(absl::ToInt64Milliseconds(o.max_connection_age)));
    b->AddChannelArgument(GRPC_ARG_MAX_CONNECTION_AGE_GRACE_MS,
                          static_cast<int>(absl::ToInt64Milliseconds(o.max_connection_age_grace)));
  }
  // Keep hour-long streams alive through idle proxies; accept client pings
  // at most every 5 s (more often is a ping flood: the connection is closed
  // after two strikes).
  b->AddChannelArgument(GRPC_ARG_KEEPALIVE_TIME_MS, 20000);
  b->AddChannelArgument(GRPC_ARG_KEEPALIVE_TIMEOUT_MS, 10000);
  b->AddChannelArgument(GRPC_ARG_KEEPALIVE_PERMIT_WITHOUT_CALLS, 1);
  b->AddChannelArgument(GRPC_ARG_HTTP2_MIN_RECV_PING_INTERVAL_WITHOUT_DATA_MS, 5000);
  b->AddChannelArgument(GRPC_ARG_HTTP2_MAX_PING_STRIKES, 2);
  b->AddChannelArgument(GRPC_ARG_HTTP2_MAX_PINGS_WITHOUT_DATA, 0);
}

}  // namespace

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
  if (auth_->enabled()) {
    if (absl::Status st = ReloadApiKeys(); !st.ok()) return st;
  }
  absl::StatusOr<std::shared_ptr<grpc::ServerCredentials>> creds = ServerCredentials(options_);
  if (!creds.ok()) return creds.status();
  const bool tls = !options_.tls_cert_file.empty();
  if (tls && auth_->enabled()) {
    (*creds)->SetAuthMetadataProcessor(
        std::make_shared<KeyCheckAtCallStart>(auth_.get(), metrics_.get()));
  }
  if (!IsLoopback(options_.address) && !tls && !auth_->enabled()) {
    LogWarning(absl::StrCat("INSECURE: listening on ", options_.address,
                            " without TLS and without API keys: anyone who can reach it can "
                            "create, read and close sessions (see README, Security)"));
  }
  if (!options_.admin_address.empty() && !IsLoopback(options_.admin_address) && !auth_->enabled()) {
    return absl::InvalidArgumentError(
        absl::StrCat("the admin address ", options_.admin_address,
                     " is not loopback: without API keys anyone who reaches it could reload models "
                     "(--admin_host=127.0.0.1, or --api_keys_file with an :admin key)"));
  }
  // Connections never take the last descriptors, and the file limit never
  // kills the listener (gRPC 1.51's; server/accept_guard.h).
  absl::StatusOr<FileLimit> files = ArmAcceptGuard(options_.fd_reserve);
  if (!files.ok()) return files.status();
  metrics_->fd_limit().Set(static_cast<double>(files->now));
  LogInfo(absl::StrCat(
      "file descriptors: limit ", files->now,
      files->before != files->now ? absl::StrCat(" (raised from ", files->before, ")") : "",
      "; connections are refused within ", options_.fd_reserve, " of it"));
  grpc::EnableDefaultHealthCheckService(true);
  // The admin port first: reflection, when asked for, is for the main port only.
  if (!options_.admin_address.empty()) {
    grpc::ServerBuilder admin;
    admin.AddListeningPort(options_.admin_address, *creds, &admin_port_);
    admin.AddChannelArgument(GRPC_ARG_ALLOW_REUSEPORT, 0);
    admin.RegisterService(trusted_admin_.get());
    admin_server_ = admin.BuildAndStart();
    if (!admin_server_ || admin_port_ == 0) {
      return absl::UnavailableError(absl::StrCat("cannot listen on the admin address ",
                                                 options_.admin_address,
                                                 " (in use by another process?)"));
    }
  }
  if (options_.reflection) {
    // Loading the library registers its ServerBuilder plugin (a static
    // initialiser): every server built from here on serves reflection.
    if (dlopen(UNDRIVEN_GRPC_REFLECTION_SO, RTLD_NOW | RTLD_GLOBAL) == nullptr) {
      return absl::UnavailableError(
          absl::StrCat("--reflection: cannot load ", UNDRIVEN_GRPC_REFLECTION_SO, ": ", dlerror()));
    }
  }
  grpc::ServerBuilder builder;
  int port = 0;
  builder.AddListeningPort(options_.address, *creds, &port);
  builder.RegisterService(motion_.get());
  builder.RegisterCallbackGenericService(key_first_.get());
  builder.RegisterService(admin_.get());
  SetTransportLimits(options_, &builder);
  server_ = builder.BuildAndStart();
  if (!server_ || port == 0) {
    return absl::UnavailableError(
        absl::StrCat("cannot listen on ", options_.address, " (in use by another process?)"));
  }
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
  // Each served model is a service name of its own (`undriven health
  // --model=face`): SERVING while a version of it is loaded.
  for (const std::string& name : models_->models())
    h->SetServingStatus(name, !draining_.load() && models_->Get(name) != nullptr);
}

void UndrivenServer::Shutdown(absl::Duration drain, absl::Duration grace) {
  if (shut_down_) return;
  shut_down_ = true;
  draining_ = true;
  engine_->SetDraining(true);
  UpdateHealth();
  if (drain > absl::ZeroDuration() && server_) absl::SleepFor(drain);
  engine_->CloseAll(
      absl::UnavailableError("server is shutting down; reconnect with initial_frames to resume"));
  const auto deadline = std::chrono::system_clock::now() +
                        std::chrono::microseconds(absl::ToInt64Microseconds(grace));
  if (server_) server_->Shutdown(deadline);
  if (admin_server_) admin_server_->Shutdown(deadline);
  models_->Stop();
  engine_->Stop();
}

}  // namespace undriven
