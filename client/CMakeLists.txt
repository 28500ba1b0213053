undriven_library(client
  SRCS client.cc livelink_udp.cc osc.cc resume.cc terminal_view.cc vmc.cc
  DEPS undriven::proto gRPC::grpc++ absl::status absl::statusor absl::strings absl::str_format
       absl::synchronization
       absl::time
       Eigen3::Eigen)

undriven_library(vmc_body
  SRCS vmc_body.cc
  DEPS undriven::client undriven::data absl::strings)

undriven_library(web_bridge
  SRCS web_bridge.cc
  DEPS undriven::client undriven::vmc_body undriven::data civetweb::civetweb absl::strings absl::str_format)

undriven_binary(undriven
  SRCS cli_main.cc cli/cli_flags.cc cli/cli_common.cc cli/stream_commands.cc cli/bridge_commands.cc
       cli/model_commands.cc cli/crowd_command.cc
  DEPS undriven::client undriven::vmc_body undriven::web_bridge undriven::health_proto undriven::data undriven::util absl::flags
       absl::strings absl::str_format)
# The page `undriven web` serves by default: client/web/build.sh writes it here.
target_compile_definitions(undriven PRIVATE UNDRIVEN_WEB_ROOT="${PROJECT_BINARY_DIR}/web"
  UNDRIVEN_VMC_MAP="${PROJECT_SOURCE_DIR}/client/vmc/bandai_humanoid.txt")
