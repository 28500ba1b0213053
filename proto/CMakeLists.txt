# Generates C++ (and, for tests, Python) code from the wire contract.
set(UNDRIVEN_PROTO ${CMAKE_CURRENT_SOURCE_DIR}/undriven/v1/motion.proto)
set(GEN ${CMAKE_CURRENT_BINARY_DIR})
set(GEN_SRCS ${GEN}/undriven/v1/motion.pb.cc ${GEN}/undriven/v1/motion.grpc.pb.cc)
set(GEN_HDRS ${GEN}/undriven/v1/motion.pb.h ${GEN}/undriven/v1/motion.grpc.pb.h)
get_target_property(GRPC_CPP_PLUGIN gRPC::grpc_cpp_plugin LOCATION)
add_custom_command(
  OUTPUT ${GEN_SRCS} ${GEN_HDRS}
  COMMAND ${Protobuf_PROTOC_EXECUTABLE}
  ARGS --proto_path=${CMAKE_CURRENT_SOURCE_DIR} --cpp_out=${GEN} --grpc_out=${GEN}
       --plugin=protoc-gen-grpc=${GRPC_CPP_PLUGIN} ${UNDRIVEN_PROTO}
  DEPENDS ${UNDRIVEN_PROTO}
  COMMENT "protoc undriven/v1/motion.proto")
add_library(undriven_proto STATIC ${GEN_SRCS})
add_library(undriven::proto ALIAS undriven_proto)
# Generated code is included as "proto/undriven/v1/motion.pb.h" from the build root.
target_include_directories(undriven_proto PUBLIC ${CMAKE_BINARY_DIR} ${GEN})
target_link_libraries(undriven_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)

# Python stubs for the cross-language end-to-end test.
get_target_property(GRPC_PY_PLUGIN gRPC::grpc_python_plugin LOCATION)
set(PY_GEN ${CMAKE_BINARY_DIR}/python)
add_custom_command(
  OUTPUT ${PY_GEN}/undriven/v1/motion_pb2.py ${PY_GEN}/undriven/v1/motion_pb2_grpc.py
  COMMAND ${CMAKE_COMMAND} -E make_directory ${PY_GEN}
  COMMAND ${Protobuf_PROTOC_EXECUTABLE}
  ARGS --proto_path=${CMAKE_CURRENT_SOURCE_DIR} --python_out=${PY_GEN} --grpc_out=${PY_GEN}
       --plugin=protoc-gen-grpc=${GRPC_PY_PLUGIN} ${UNDRIVEN_PROTO}
  DEPENDS ${UNDRIVEN_PROTO}
  COMMENT "protoc (python) undriven/v1/motion.proto")
add_custom_target(undriven_proto_python ALL DEPENDS ${PY_GEN}/undriven/v1/motion_pb2.py)

# Client side of grpc.health.v1, for probes and tests.
set(HEALTH_PROTO ${CMAKE_CURRENT_SOURCE_DIR}/grpc/health/v1/health.proto)
set(HEALTH_SRCS ${GEN}/grpc/health/v1/health.pb.cc ${GEN}/grpc/health/v1/health.grpc.pb.cc)
add_custom_command(
  OUTPUT ${HEALTH_SRCS} ${GEN}/grpc/health/v1/health.pb.h ${GEN}/grpc/health/v1/health.grpc.pb.h
  COMMAND ${Protobuf_PROTOC_EXECUTABLE}
  ARGS --proto_path=${CMAKE_CURRENT_SOURCE_DIR} --cpp_out=${GEN} --grpc_out=${GEN}
       --plugin=protoc-gen-grpc=${GRPC_CPP_PLUGIN} ${HEALTH_PROTO}
  DEPENDS ${HEALTH_PROTO}
  COMMENT "protoc grpc/health/v1/health.proto")
add_library(undriven_health_proto STATIC ${HEALTH_SRCS})
add_library(undriven::health_proto ALIAS undriven_health_proto)
target_include_directories(undriven_health_proto PUBLIC ${CMAKE_BINARY_DIR} ${GEN})
target_link_libraries(undriven_health_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)
