// AdminService: Reload, on the admin port (loopback) or with an admin key.
#ifndef UNDRIVEN_SERVER_ADMIN_SERVICE_H_
#define UNDRIVEN_SERVER_ADMIN_SERVICE_H_

#include "grpcpp/grpcpp.h"
#include "proto/undriven/v1/motion.grpc.pb.h"
#include "server/auth.h"
#include "server/model_manager.h"

namespace undriven {

class AdminServiceImpl final : public undriven::v1::AdminService::CallbackService {
 public:
  // `trusted`: callers need no admin key while API keys are off (the admin
  // port, bound to loopback). With keys on, every caller needs an admin key.
  AdminServiceImpl(ModelManager* models, const Authenticator* auth, bool trusted)
      : models_(models), auth_(auth), trusted_(trusted) {}
  grpc::ServerUnaryReactor* Reload(grpc::CallbackServerContext* ctx,
                                   const undriven::v1::ReloadRequest* req,
                                   undriven::v1::ReloadResponse* resp) override;

 private:
  ModelManager* models_;
  const Authenticator* auth_;
  const bool trusted_;
};

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_ADMIN_SERVICE_H_
