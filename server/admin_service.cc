#include "server/admin_service.h"

#include <vector>

#include "server/service.h"

namespace undriven {

namespace {

grpc::ServerUnaryReactor* Respond(grpc::CallbackServerContext* ctx, const grpc::Status& s) {
  grpc::ServerUnaryReactor* r = ctx->DefaultReactor();
  r->Finish(s);
  return r;
}

}  // namespace

grpc::ServerUnaryReactor* AdminServiceImpl::Reload(grpc::CallbackServerContext* ctx,
                                                   const undriven::v1::ReloadRequest* req,
                                                   undriven::v1::ReloadResponse* resp) {
  absl::StatusOr<Principal> who = AuthenticateCall(auth_, ctx);
  if (!who.ok()) return Respond(ctx, ToGrpc(who.status()));
  const bool keys_on = auth_ != nullptr && auth_->enabled();
  if (keys_on ? !who->admin : !trusted_) {
    return Respond(ctx, grpc::Status(grpc::StatusCode::PERMISSION_DENIED,
                                     keys_on ? "Reload needs an admin API key"
                                             : "Reload is served on the admin port (--admin_port, "
                                               "loopback) or with an admin API key"));
  }
  if (!req->model().empty() && !models_->Serves(req->model())) {
    return Respond(ctx, ToGrpc(models_->NotServed(req->model())));
  }
  // The model manager's loader thread does the pass and answers from there;
  // this callback thread is not held.
  grpc::ServerUnaryReactor* reactor = ctx->DefaultReactor();
  models_->RequestReload(req->model(), req->force(),
                         [reactor, resp](std::vector<ReloadResult> results) {
                           for (const ReloadResult& r : results) {
                             auto* out = resp->add_results();
                             out->set_model(r.model);
                             out->set_version(r.version);
                             out->set_outcome(r.Describe());
                           }
                           reactor->Finish(grpc::Status::OK);
                         });
  return reactor;
}

}  // namespace undriven
