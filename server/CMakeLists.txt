# The checks on client requests, alone (the fuzz target links only this).
undriven_library(request_validation
  SRCS request_validation.cc
  DEPS undriven::proto Eigen3::Eigen absl::status absl::statusor absl::strings)

undriven_library(server_core
  SRCS accept_guard.cc metrics.cc model_manager.cc frame_outbox.cc session.cc crowd.cc motion_engine.cc auth.cc rate_limiter.cc service.cc admin_service.cc frame_streams.cc key_first_service.cc server.cc
  DEPS undriven::request_validation undriven::util undriven::proto undriven::model undriven::policy undriven::tokens undriven::checkpoint gRPC::grpc++
       prometheus-cpp::core absl::synchronization absl::time ${CMAKE_DL_LIBS})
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
