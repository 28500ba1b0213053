// The reactors that stream frames: a session's (Subscribe, Drive) and a
// crowd's (SubscribeCrowd). One base (EntityStream, in the .cc) writes the
// header, then the entity's messages as the engine makes them, one write in
// flight, then a StreamStatus; it watches the final write once the entity
// is closed and ends on cancellation. Subscribe and SubscribeCrowd are
// served key first (server/key_first_service.h): the key at call start,
// then their one request is read; Drive reads only after its key.
#ifndef UNDRIVEN_SERVER_FRAME_STREAMS_H_
#define UNDRIVEN_SERVER_FRAME_STREAMS_H_

#include "grpcpp/grpcpp.h"
#include "proto/undriven/v1/motion.grpc.pb.h"
#include "server/key_first_service.h"
#include "server/service.h"

namespace undriven {

// KeyFirstService::Factory for Subscribe and SubscribeCrowd.
grpc::ServerGenericBidiReactor* NewSubscribeStream(MotionServiceImpl* service,
                                                   grpc::GenericCallbackServerContext* ctx,
                                                   const KeyFirstService::Method* method,
                                                   KeyFirstService* budget);
grpc::ServerGenericBidiReactor* NewCrowdStream(MotionServiceImpl* service,
                                               grpc::GenericCallbackServerContext* ctx,
                                               const KeyFirstService::Method* method,
                                               KeyFirstService* budget);
// MotionService.Drive's reactor.
grpc::ServerBidiReactor<undriven::v1::DriveRequest, undriven::v1::FrameStreamMessage>*
NewDriveStream(MotionServiceImpl* service, grpc::CallbackServerContext* ctx);

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_FRAME_STREAMS_H_
