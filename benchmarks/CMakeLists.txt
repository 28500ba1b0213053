add_executable(nn_benchmark nn_benchmark.cc)
target_compile_options(nn_benchmark PRIVATE ${UNDRIVEN_WARNINGS})
target_link_libraries(nn_benchmark PRIVATE undriven::nn undriven::vqvae benchmark::benchmark)
