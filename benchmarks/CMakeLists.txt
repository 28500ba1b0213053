add_executable(nn_benchmark nn_benchmark.cc)
target_compile_options(nn_benchmark PRIVATE ${UNDRIVEN_WARNINGS})
target_link_libraries(nn_benchmark PRIVATE undriven::nn undriven::vqvae benchmark::benchmark)

add_executable(policy_benchmark policy_benchmark.cc)
target_compile_options(policy_benchmark PRIVATE ${UNDRIVEN_WARNINGS})
target_compile_definitions(policy_benchmark PRIVATE UNDRIVEN_MODELS_DIR="${PROJECT_SOURCE_DIR}/models")
target_link_libraries(policy_benchmark PRIVATE undriven::policy undriven::checkpoint benchmark::benchmark)

undriven_binary(undriven-load SRCS load_main.cc
  DEPS undriven::proto undriven::checkpoint undriven::util gRPC::grpc++ absl::flags absl::strings)
undriven_binary(undriven-bare-server SRCS bare_server.cc
  DEPS undriven::proto undriven::util gRPC::grpc++ absl::flags absl::strings)
undriven_binary(undriven-mlp-io SRCS mlp_io.cc DEPS undriven::model undriven::policy undriven::checkpoint undriven::util)

add_executable(load_benchmark load_benchmark.cc)
target_compile_options(load_benchmark PRIVATE ${UNDRIVEN_WARNINGS})
target_compile_definitions(load_benchmark PRIVATE UNDRIVEN_MODELS_DIR="${PROJECT_SOURCE_DIR}/models")
target_link_libraries(load_benchmark PRIVATE undriven::model undriven::checkpoint benchmark::benchmark)
undriven_binary(undriven-soak SRCS soak_main.cc
  DEPS undriven::proto undriven::checkpoint undriven::util gRPC::grpc++ absl::flags absl::strings)

add_executable(crowd_benchmark crowd_benchmark.cc)
target_compile_options(crowd_benchmark PRIVATE ${UNDRIVEN_WARNINGS})
target_compile_definitions(crowd_benchmark PRIVATE UNDRIVEN_MODELS_DIR="${PROJECT_SOURCE_DIR}/models")
target_link_libraries(crowd_benchmark PRIVATE undriven::server_core benchmark::benchmark)
