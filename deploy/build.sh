#!/usr/bin/env bash
# Configures and builds Undriven (Release) into ./build, and the web page into build/web. Usage: deploy/build.sh [cmake args]
set -euo pipefail
cd "$(dirname "$0")/.."
cmake -S . -B build -DCMAKE_BUILD_TYPE=Release -DCMAKE_EXPORT_COMPILE_COMMANDS=ON "$@" >/dev/null
cmake --build build -j"$(nproc)"
# The browser page `undriven web` serves (npm: three.js, @pixiv/three-vrm), into build/web.
client/web/build.sh "$PWD/build/web"
