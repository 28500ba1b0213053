// MotionService's calls, the key first. gRPC reads a unary or
// server-streaming request whole before a typed handler runs; a generic
// handler runs at call start. KeyFirstService serves every such method so:
// the key is checked before a byte of the message is read, then the
// message's size against its method's limit, then it is parsed and handed to
// the typed handler (service.h) or to its stream (frame_streams.h). A budget
// (--memory_quota_mb) bounds the request bytes being read at once.
#ifndef UNDRIVEN_SERVER_KEY_FIRST_SERVICE_H_
#define UNDRIVEN_SERVER_KEY_FIRST_SERVICE_H_

#include <cstdint>
#include <string>

#include "absl/container/flat_hash_map.h"
#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "grpcpp/generic/async_generic_service.h"
#include "grpcpp/grpcpp.h"
#include "server/request_validation.h"
#include "server/service.h"

namespace undriven {

// Serves MotionService's unary and server-streaming methods as generic
// calls, the key first: it is checked at call start, before the message is
// read (a caller without one costs at most the receive window of its bytes,
// not its message); with a key the message is read, its size bounded by the
// method's limit (RESOURCE_EXHAUSTED), then parsed (INVALID_ARGUMENT if it
// does not) and given to the typed handler, or for Subscribe and
// SubscribeCrowd, to their stream. Any other method is UNIMPLEMENTED, as it
// would be without a generic service.
class KeyFirstService final : public grpc::CallbackGenericService {
 public:
  struct Method;
  // A unary method: its request (read, or none: `ok` false) into its
  // response.
  using Handler = grpc::Status (*)(MotionServiceImpl*, grpc::CallbackServerContext*, const Method&,
                                   bool ok, grpc::ByteBuffer* in, grpc::ByteBuffer* out);
  // The reactor of a call, created at its start.
  using Factory = grpc::ServerGenericBidiReactor* (*)(MotionServiceImpl*,
                                                      grpc::GenericCallbackServerContext*,
                                                      const Method*, KeyFirstService*);
  struct Method {
    const char* name;
    size_t max_bytes;  // its request's
    Handler handle;    // null for a stream (Subscribe, SubscribeCrowd)
    Factory make;
  };

  // `motion` must outlive this. `budget_bytes`: the request bytes that may
  // be being read at once over all calls (0: no limit); each call takes its
  // method's limit from it before reading and gives it back when it ends, so
  // a call that would go over is RESOURCE_EXHAUSTED before it is read.
  KeyFirstService(MotionServiceImpl* motion, const RequestLimits& limits, int64_t budget_bytes = 0);

  // Takes `bytes` of the budget (false: it would go over); Give returns them.
  bool Take(int64_t bytes);
  void Give(int64_t bytes);
  int64_t budget_in_use() const;

  grpc::ServerGenericBidiReactor* CreateReactor(grpc::GenericCallbackServerContext* ctx) override;

 private:
  MotionServiceImpl* const motion_;
  absl::flat_hash_map<std::string, Method> methods_;  // by "/package.Service/Method"
  const int64_t budget_bytes_;
  mutable absl::Mutex budget_mu_;
  int64_t in_use_ ABSL_GUARDED_BY(budget_mu_) = 0;
};

// The one request message of a key-first call (KeyFirstService), after the
// key: `ok` false (the client sent none) is INVALID_ARGUMENT, a message over
// the method's limit RESOURCE_EXHAUSTED before it is parsed, one that does
// not parse INVALID_ARGUMENT.
template <typename Req>
grpc::Status ParseRequest(const MotionServiceImpl& service, const KeyFirstService::Method& m,
                          bool ok, grpc::ByteBuffer* in, Req* req) {
  if (!ok) {
    service.Reject("bad_request");
    return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                        absl::StrCat("a ", m.name, " call without a request message"));
  }
  if (in->Length() > m.max_bytes) {
    service.Reject("request_too_large");
    return grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED,
                        absl::StrCat("a ", m.name, " request of ", in->Length(),
                                     " bytes; the limit is ", m.max_bytes));
  }
  if (!grpc::SerializationTraits<Req>::Deserialize(in, req).ok()) {
    service.Reject("bad_request");
    return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                        absl::StrCat("a ", m.name, " request that does not parse"));
  }
  return grpc::Status::OK;
}

// Bytes of a KeyFirstService's budget a call holds while it reads its
// request: taken before the read, given back by Release or at destruction.
class BudgetHold {
 public:
  BudgetHold() = default;
  BudgetHold(const BudgetHold&) = delete;
  BudgetHold& operator=(const BudgetHold&) = delete;
  ~BudgetHold() { Release(); }

  // OK, or RESOURCE_EXHAUSTED naming what is in use (and counted).
  grpc::Status Take(KeyFirstService* service, const MotionServiceImpl& motion,
                    const KeyFirstService::Method& m) {
    const int64_t need = static_cast<int64_t>(m.max_bytes);
    if (!service->Take(need)) {
      motion.Reject("memory_quota");
      return grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED,
                          absl::StrCat("the server is reading ", service->budget_in_use(),
                                       " bytes of requests; its --memory_quota_mb allows no ",
                                       m.name, " (up to ", need, " bytes) more now: retry"));
    }
    service_ = service;
    bytes_ = need;
    return grpc::Status::OK;
  }
  void Release() {
    if (service_ != nullptr) service_->Give(bytes_);
    service_ = nullptr;
  }

 private:
  KeyFirstService* service_ = nullptr;
  int64_t bytes_ = 0;
};

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_KEY_FIRST_SERVICE_H_
