# The checks on client requests, alone (the fuzz target links only this).
undriven_library(request_validation
  SRCS request_validation.cc session_options.cc
  DEPS undriven::proto Eigen3::Eigen absl::status absl::statusor absl::strings)

# The server, one library a concept; a library's dependencies are PUBLIC
# only where its headers need them.
undriven_library(server_metrics
  SRCS metrics.cc
  DEPS prometheus-cpp::core)
undriven_library(server_auth
  SRCS auth.cc
  DEPS absl::status absl::statusor absl::strings absl::synchronization
  PRIVATE_DEPS undriven::util)
undriven_library(server_accept_guard
  SRCS accept_guard.cc
  DEPS absl::status absl::statusor
  PRIVATE_DEPS absl::strings ${CMAKE_DL_LIBS})
undriven_library(server_rate_limiter
  SRCS rate_limiter.cc
  DEPS absl::synchronization absl::time)
# The served model versions (loading, the quality gate, hot reload).
undriven_library(server_models
  SRCS model_manager.cc
  DEPS undriven::server_metrics undriven::model absl::status absl::statusor absl::strings
       absl::synchronization absl::time
  PRIVATE_DEPS undriven::request_validation undriven::checkpoint undriven::policy)
# Sessions, crowds and the engine that steps them.
undriven_library(server_engine
  SRCS frame_outbox.cc session.cc crowd.cc motion_engine.cc
  DEPS undriven::server_models undriven::server_metrics undriven::request_validation
       undriven::model undriven::policy undriven::tokens undriven::proto Eigen3::Eigen
       absl::status absl::statusor absl::synchronization absl::time
  PRIVATE_DEPS undriven::server_auth undriven::server_accept_guard absl::strings
               absl::str_format)
# The gRPC services: MotionService (its key-first front, the streams) and AdminService.
undriven_library(server_service
  SRCS service.cc admin_service.cc frame_streams.cc key_first_service.cc
  DEPS undriven::server_engine undriven::server_auth undriven::server_rate_limiter
       undriven::request_validation undriven::proto gRPC::grpc++ absl::synchronization
  PRIVATE_DEPS undriven::model absl::strings)
# The whole server: services, engine, health, TLS, the accept guard.
undriven_library(server_core
  SRCS server.cc
  DEPS undriven::server_service undriven::server_engine undriven::server_models
       undriven::server_metrics undriven::server_auth undriven::server_accept_guard
       gRPC::grpc++ prometheus-cpp::core absl::status absl::statusor absl::synchronization
  PRIVATE_DEPS undriven::util absl::strings ${CMAKE_DL_LIBS})
# accept4 is interposed (server/accept_guard.h): every binary that links the
# server exports it, so that libgrpc's calls resolve to it.
target_link_options(undriven_server_core INTERFACE "LINKER:--export-dynamic-symbol=accept4")
# Reflection is loaded only when asked for (--reflection): linking
# libgrpc++_reflection registers it in every server at static
# initialisation, whatever the flag says.
target_compile_definitions(undriven_server_core PRIVATE
  UNDRIVEN_GRPC_REFLECTION_SO="$<TARGET_SONAME_FILE_NAME:gRPC::grpc++_reflection>")

undriven_binary(undriven-server
  SRCS main.cc
  DEPS undriven::server_core undriven::util prometheus-cpp::pull absl::flags)
