cmake_minimum_required(VERSION 3.22)
project(undriven VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_CXX_FLAGS_RELEASE "-O2 -DNDEBUG")
# AVX2 + FMA rather than -march=native: the binaries and benchmark numbers stay the
# same on every x86-64 machine of the last decade, and GCC 12's AVX-512 headers
# trip -Werror=uninitialized inside Eigen.
option(UNDRIVEN_AVX2 "Compile engine code with -mavx2 -mfma" ON)

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(absl REQUIRED CONFIG)
find_package(GTest REQUIRED CONFIG)
find_package(benchmark REQUIRED CONFIG)
find_package(Threads REQUIRED)
find_package(ZLIB REQUIRED)  # crc32: the checkpoint checksum
find_package(Protobuf REQUIRED)  # module mode, as Debian ships it
find_package(gRPC REQUIRED CONFIG)
find_package(prometheus-cpp REQUIRED CONFIG)
find_package(civetweb REQUIRED CONFIG)  # undriven web: the browser bridge

# Eigen's matrix products take their packing buffers from the stack up to this
# size and from the heap above it; serving-size products (weights up to ~600 x
# 512 floats) must not allocate per frame, so the limit covers them. Set for
# every target so all translation units agree.
add_compile_definitions(EIGEN_STACK_ALLOCATION_LIMIT=2097152)

# Warnings for project code only; third-party headers come in as SYSTEM.
# GCC 12 reports false maybe-uninitialized warnings inside Eigen's AVX-512 kernels.
set(UNDRIVEN_WARNINGS -Wall -Wextra -Werror -Wno-maybe-uninitialized)

# The fuzzing build (tests/fuzz/run.sh; clang only): every target compiled
# with libFuzzer's coverage instrumentation, ASan and UBSan.
option(UNDRIVEN_FUZZ "Build the libFuzzer targets of tests/fuzz" OFF)
if(UNDRIVEN_FUZZ)
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-omit-frame-pointer -g)
  add_link_options(-fsanitize=address,undefined)
  set(UNDRIVEN_WARNINGS -Wall)
endif()

# undriven_library(<name> SRCS ... DEPS ...): one library per engine concept,
# exported as undriven::<name>.
function(undriven_library name)
  cmake_parse_arguments(ARG "" "" "SRCS;DEPS;PRIVATE_DEPS" ${ARGN})
  add_library(undriven_${name} STATIC ${ARG_SRCS})
  add_library(undriven::${name} ALIAS undriven_${name})
  target_include_directories(undriven_${name} PUBLIC ${PROJECT_SOURCE_DIR})
  target_compile_options(undriven_${name} PRIVATE ${UNDRIVEN_WARNINGS})
  if(UNDRIVEN_AVX2)
    target_compile_options(undriven_${name} PUBLIC -mavx2 -mfma)
  endif()
  target_link_libraries(undriven_${name} PUBLIC ${ARG_DEPS} PRIVATE ${ARG_PRIVATE_DEPS})
endfunction()

function(undriven_binary name)
  cmake_parse_arguments(ARG "" "" "SRCS;DEPS" ${ARGN})
  add_executable(${name} ${ARG_SRCS})
  target_compile_options(${name} PRIVATE ${UNDRIVEN_WARNINGS})
  target_link_libraries(${name} PRIVATE ${ARG_DEPS})
endfunction()

# The ThreadSanitizer build (deploy/sanitize.sh tsan): every executable gets
# the annotations that make Debian's uninstrumented absl::Mutex visible to TSan.
option(UNDRIVEN_TSAN "Link the absl::Mutex TSan annotations into every executable" OFF)
if(UNDRIVEN_TSAN)
  add_library(undriven_tsan_annotations OBJECT tests/tsan/absl_mutex_annotations.cc)
  target_link_libraries(undriven_tsan_annotations PUBLIC absl::synchronization)
  link_libraries(undriven_tsan_annotations ${CMAKE_DL_LIBS})
endif()

add_subdirectory(engine)
add_subdirectory(proto)
add_subdirectory(server)
add_subdirectory(client)

if(UNDRIVEN_FUZZ)
  add_subdirectory(tests/fuzz)
endif()

include(CTest)
if(BUILD_TESTING AND NOT UNDRIVEN_FUZZ)
  enable_testing()
  add_subdirectory(tests)
endif()
add_subdirectory(benchmarks)
