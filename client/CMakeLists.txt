undriven_library(client
  SRCS client.cc livelink_udp.cc osc.cc vmc.cc
  DEPS undriven::proto gRPC::grpc++ absl::status absl::statusor absl::time Eigen3::Eigen)

undriven_binary(undriven
  SRCS cli_main.cc
  DEPS undriven::client undriven::data undriven::util absl::flags absl::strings absl::str_format)
