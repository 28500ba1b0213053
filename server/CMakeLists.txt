undriven_library(server_core
  SRCS metrics.cc model_manager.cc session.cc engine.cc service.cc
  DEPS undriven::proto undriven::policy undriven::tokens undriven::checkpoint gRPC::grpc++
       prometheus-cpp::core absl::synchronization absl::time)

undriven_binary(undriven-server
  SRCS main.cc
  DEPS undriven::server_core gRPC::grpc++_reflection prometheus-cpp::pull)
