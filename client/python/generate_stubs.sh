#!/usr/bin/env bash
# Regenerates undriven/v1/motion_pb2*.py from proto/undriven/v1/motion.proto
# with Debian's protoc and grpc_python_plugin (the same command the CMake
# build runs into build/python; ctest checks the committed copies match it).
set -euo pipefail
cd "$(dirname "$0")"
protoc --proto_path=../../proto --python_out=. --grpc_out=. \
  --plugin=protoc-gen-grpc="$(command -v grpc_python_plugin)" undriven/v1/motion.proto
