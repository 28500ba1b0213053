include(GoogleTest)

function(undriven_test name)
  cmake_parse_arguments(ARG "" "" "SRCS;DEPS;LABELS" ${ARGN})
  add_executable(${name} ${ARG_SRCS})
  target_compile_options(${name} PRIVATE ${UNDRIVEN_WARNINGS})
  target_link_libraries(${name} PRIVATE ${ARG_DEPS} GTest::gtest GTest::gtest_main)
  target_compile_definitions(${name} PRIVATE
    UNDRIVEN_SHARED_DATA="${PROJECT_SOURCE_DIR}/../shared/data"
    UNDRIVEN_MODELS_DIR="${PROJECT_SOURCE_DIR}/models"
    UNDRIVEN_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
    UNDRIVEN_TOOLS_DIR="$<TARGET_FILE_DIR:undriven-train>")
  if(ARG_LABELS)
    gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600 LABELS ${ARG_LABELS})
  else()
    gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600)
  endif()
endfunction()

undriven_test(util_test SRCS util_test.cc DEPS undriven::util)
undriven_test(bvh_test SRCS bvh_test.cc DEPS undriven::data)
undriven_test(livelink_test SRCS livelink_test.cc DEPS undriven::data)
undriven_test(features_test SRCS features_test.cc DEPS undriven::data)
undriven_test(head_pose_test SRCS head_pose_test.cc DEPS undriven::data)
undriven_test(mirror_test SRCS mirror_test.cc DEPS undriven::data undriven::load_data)
undriven_test(dataset_test SRCS dataset_test.cc DEPS undriven::data)
undriven_test(labels_test SRCS labels_test.cc DEPS undriven::data undriven::model undriven::metrics)
undriven_test(nn_test SRCS nn_test.cc DEPS undriven::nn)
undriven_test(nn_alloc_test SRCS nn_alloc_test.cc DEPS undriven::nn undriven::policy)
undriven_test(packed_mlp_test SRCS packed_mlp_test.cc DEPS undriven::nn)
undriven_test(checkpoint_test SRCS checkpoint_test.cc DEPS undriven::checkpoint undriven::vqvae)
undriven_test(vqvae_test SRCS vqvae_test.cc DEPS undriven::vqvae)
undriven_test(metrics_test SRCS metrics_test.cc DEPS undriven::metrics undriven::baselines)
undriven_test(tools_test SRCS tools_test.cc DEPS undriven::checkpoint undriven::data undriven::model)
add_dependencies(tools_test undriven-train undriven-eval undriven-server undriven undriven-load undriven-bare-server
  undriven-mlp-io)
target_compile_definitions(tools_test PRIVATE
  UNDRIVEN_SERVER_BIN="$<TARGET_FILE:undriven-server>" UNDRIVEN_CLI_BIN="$<TARGET_FILE:undriven>"
  UNDRIVEN_LOAD_BIN="$<TARGET_FILE:undriven-load>" UNDRIVEN_BARE_SERVER_BIN="$<TARGET_FILE:undriven-bare-server>"
  UNDRIVEN_MLP_IO_BIN="$<TARGET_FILE:undriven-mlp-io>")
undriven_test(cli_test SRCS cli_test.cc DEPS absl::strings)
add_dependencies(cli_test undriven-server undriven)
target_compile_definitions(cli_test PRIVATE
  UNDRIVEN_SERVER_BIN="$<TARGET_FILE:undriven-server>" UNDRIVEN_CLI_BIN="$<TARGET_FILE:undriven>")
undriven_test(shared_data_test SRCS shared_data_test.cc DEPS undriven::data)
undriven_test(server_engine_test SRCS server_engine_test.cc DEPS undriven::server_core)
undriven_test(model_manager_test SRCS model_manager_test.cc DEPS undriven::server_core)
undriven_test(crowd_test SRCS crowd_test.cc DEPS undriven::server_core undriven::client)
undriven_test(crowd_alloc_test SRCS crowd_alloc_test.cc DEPS undriven::server_core)
undriven_test(resume_test SRCS resume_test.cc DEPS undriven::client)
undriven_test(server_e2e_test SRCS server_e2e_test.cc DEPS undriven::server_core undriven::client undriven::health_proto undriven::vqvae)

# A client not written in C++: Python gRPC against the server binary.
add_executable(make_test_model make_test_model.cc)
target_link_libraries(make_test_model PRIVATE undriven::policy undriven::tokens undriven::checkpoint)
# undriven_python_test(<name> <script> <timeout> ARGS...): a Python program
# (Debian's python3) that exits 0, or 77 to skip with its message.
function(undriven_python_test name script timeout)
  add_test(NAME ${name} COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/${script} ${ARGN})
  set_tests_properties(${name} PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT ${timeout})
endfunction()
set(SERVER_BIN $<TARGET_FILE:undriven-server>)
set(CLI_BIN $<TARGET_FILE:undriven>)
set(MODELS ${PROJECT_SOURCE_DIR}/models)
undriven_python_test(PythonClient.EndToEnd python/e2e_client_test.py 120
  ${SERVER_BIN} $<TARGET_FILE:make_test_model> ${CMAKE_BINARY_DIR}/python)
# Unreal's Live Link Face protocol: the CLI's datagrams decoded in Python from the spec.
undriven_python_test(LiveLinkBridge.PythonDecoderReadsEveryFrame python/livelink_receiver_test.py 60
  ${SERVER_BIN} ${CLI_BIN} ${MODELS})
# The VMC protocol (OSC over UDP): the CLI's bundles received by liblo.
undriven_python_test(VmcBridge.LibloReceivesEveryFrame python/vmc_receiver_test.py 60
  ${SERVER_BIN} ${CLI_BIN} ${MODELS})
# `undriven vmc --listen` (Assistant): liblo as the tracker and as the receiver.
undriven_python_test(VmcBridge.FollowsATrackerThenIdles python/vmc_assistant_test.py 90
  ${SERVER_BIN} ${CLI_BIN} ${MODELS})
# `undriven web` in headless Chromium on the shipped face and body.
undriven_python_test(WebBridge.ChromiumShowsFaceAndBody web/web_test.py 300
  ${SERVER_BIN} ${CLI_BIN} ${MODELS} ${CMAKE_BINARY_DIR}/web ${CMAKE_BINARY_DIR}/web-test)
# The Python client's resume through nginx and a killed replica.
undriven_python_test(PythonClient.ResumesThroughNginxAfterAKill python/failover_test.py 120
  ${PROJECT_SOURCE_DIR} ${SERVER_BIN} ${MODELS})
set_tests_properties(PythonClient.ResumesThroughNginxAfterAKill PROPERTIES LABELS cluster)
# deploy/: Kubernetes manifests, Dockerfile, Grafana dashboard, Prometheus config.
undriven_python_test(Deploy.ManifestsDockerfileDashboardCheckOut deploy/check_deploy.py 60
  ${PROJECT_SOURCE_DIR})
# The installable Python package (client/python) against the shipped face.
undriven_python_test(PythonPackage.StreamPushDrive python/package_test.py 90
  ${SERVER_BIN} ${MODELS} ${CMAKE_BINARY_DIR}/python)
undriven_test(policy_test SRCS policy_test.cc DEPS undriven::policy undriven::baselines undriven::tokens undriven::vqvae)
undriven_test(tokens_test SRCS tokens_test.cc DEPS undriven::tokens)
undriven_test(command_line_test SRCS command_line_test.cc DEPS undriven::util absl::flags absl::flags_reflection)
undriven_test(motion_model_test SRCS motion_model_test.cc DEPS undriven::model)
undriven_test(motion_stream_test SRCS motion_stream_test.cc DEPS undriven::model)
undriven_test(output_stage_test SRCS output_stage_test.cc DEPS undriven::model undriven::metrics)
undriven_test(channel_drive_test SRCS channel_drive_test.cc DEPS undriven::model)
undriven_test(security_test SRCS security_test.cc DEPS undriven::server_core undriven::client undriven::health_proto)
undriven_test(bridges_test SRCS bridges_test.cc DEPS undriven::client)
undriven_test(vmc_body_test SRCS vmc_body_test.cc DEPS undriven::vmc_body undriven::model)
# Three replicas behind nginx: failover of live sessions (deploy/local-cluster.sh).
undriven_test(cluster_test SRCS cluster_test.cc DEPS undriven::client LABELS cluster)
