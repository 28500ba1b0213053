#!/usr/bin/env bash
# The whole test suite from a fresh clone: install, check formatting, build,
# check the locking annotations with clang, 30 s of each fuzz target, then
# every test.
# Tests that need ../shared/data skip with a message when it is absent.
set -euo pipefail
cd "$(dirname "$0")/.."
bash deploy/install-deps.sh
bash deploy/check-format.sh
bash deploy/build.sh
# The locking annotations, checked by clang (GCC builds ignore them).
bash deploy/check-thread-safety.sh
# Fuzz smoke runs: 30 s per target (tests/fuzz/run.sh SECONDS for longer),
# before the suite so that ctest's summary is the last line.
bash tests/fuzz/run.sh "${UNDRIVEN_FUZZ_SECONDS:-30}"
ctest --test-dir build --output-on-failure -j"$(nproc)" --timeout 900
