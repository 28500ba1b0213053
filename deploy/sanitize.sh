#!/usr/bin/env bash
# Builds the whole suite under a sanitizer and runs it:
#   deploy/sanitize.sh asan    AddressSanitizer + UndefinedBehaviorSanitizer (build-asan/)
#   deploy/sanitize.sh tsan    ThreadSanitizer (build-tsan/)
# Any sanitizer report fails the test it happens in (halt_on_error), so a
# green run is a clean one. Debian's gRPC, protobuf and abseil are not
# instrumented: for TSan, tests/tsan/absl_mutex_annotations.cc makes
# absl::Mutex visible, and deploy/tsan.supp says what else is suppressed.
set -euo pipefail
cd "$(dirname "$0")/.."
KIND="${1:-}"
case "$KIND" in
  asan) FLAGS="-fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer"
        export ASAN_OPTIONS="detect_leaks=1:halt_on_error=1:abort_on_error=1"
        export UBSAN_OPTIONS="halt_on_error=1:print_stacktrace=1" ;;
  tsan) FLAGS="-fsanitize=thread -fno-omit-frame-pointer -Wno-tsan"
        EXTRA=-DUNDRIVEN_TSAN=ON
        export TSAN_OPTIONS="halt_on_error=1:second_deadlock_stack=1:suppressions=$PWD/deploy/tsan.supp" ;;
  *) echo "usage: deploy/sanitize.sh asan|tsan" >&2; exit 2 ;;
esac
B="build-$KIND"
cmake -S . -B "$B" -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_FLAGS="$FLAGS" \
  -DCMAKE_EXE_LINKER_FLAGS="${FLAGS%% -fno*}" ${EXTRA:-} > /dev/null
cmake --build "$B" -j"$(nproc)"
ctest --test-dir "$B" --output-on-failure -j"$(nproc)" --timeout 1200
