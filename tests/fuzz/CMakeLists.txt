# libFuzzer targets (clang only; tests/fuzz/run.sh configures a build with
# -DUNDRIVEN_FUZZ=ON, where every library is compiled with the fuzzer's
# coverage instrumentation and ASan + UBSan).
function(undriven_fuzzer name)
  cmake_parse_arguments(ARG "" "" "DEPS" ${ARGN})
  add_executable(${name} ${name}.cc)
  target_link_libraries(${name} PRIVATE ${ARG_DEPS})
  target_link_options(${name} PRIVATE -fsanitize=fuzzer)
endfunction()

undriven_fuzzer(bvh_fuzzer DEPS undriven::data)
undriven_fuzzer(livelink_fuzzer DEPS undriven::data)
undriven_fuzzer(checkpoint_fuzzer DEPS undriven::model undriven::checkpoint)
undriven_fuzzer(request_fuzzer DEPS undriven::request_validation)
undriven_fuzzer(osc_fuzzer DEPS undriven::client)

add_executable(make_seeds make_seeds.cc)
target_include_directories(make_seeds PRIVATE ${PROJECT_SOURCE_DIR}/tests)
target_link_libraries(make_seeds PRIVATE undriven::client undriven::policy undriven::tokens undriven::checkpoint undriven::proto)
