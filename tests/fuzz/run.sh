#!/usr/bin/env bash
# Builds the libFuzzer targets with clang (ASan + UBSan) into build-fuzz/ and
# runs each for SECONDS (default 30) on a seed corpus made from the test
# fixtures, plus tests/fuzz/regressions/<target>/ (inputs that once crashed).
# Fails if any target finds a crash; the crashing input is left in
# build-fuzz/findings/. Prints each target's executions.
#   tests/fuzz/run.sh [SECONDS]
set -euo pipefail
cd "$(dirname "$0")/../.."
SECS="${1:-30}"
B=build-fuzz
if ! command -v clang++ >/dev/null; then
  echo "fuzz: clang++ is not installed (deploy/install-deps.sh installs clang and libclang-rt-14-dev)" >&2
  exit 1
fi
mkdir -p "$B"
cmake -S . -B "$B" -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_C_COMPILER=clang -DCMAKE_CXX_COMPILER=clang++ \
  -DUNDRIVEN_FUZZ=ON -DBUILD_TESTING=OFF > "$B/configure.log" 2>&1 || { cat "$B/configure.log"; exit 1; }
TARGETS=(bvh_fuzzer livelink_fuzzer checkpoint_fuzzer request_fuzzer osc_fuzzer)
cmake --build "$B" -j"$(nproc)" --target "${TARGETS[@]}" make_seeds > "$B/build.log" 2>&1 ||
  { tail -50 "$B/build.log"; exit 1; }
rm -rf "$B/corpus" "$B/findings"
mkdir -p "$B/findings"
"$B/tests/fuzz/make_seeds" "$B/corpus"
status=0
for t in "${TARGETS[@]}"; do
  kind="${t%_fuzzer}"
  dirs=("$B/corpus/$kind")
  [ -d "tests/fuzz/regressions/$kind" ] && dirs+=("tests/fuzz/regressions/$kind")
  log="$B/findings/$t.log"
  if "$B/tests/fuzz/$t" -max_total_time="$SECS" -timeout=10 -rss_limit_mb=2048 -print_final_stats=1 \
      -artifact_prefix="$B/findings/$t-" "${dirs[@]}" > "$log" 2>&1; then
    execs=$(grep -m1 'stat::number_of_executed_units' "$log" | awk '{print $2}')
    cov=$(grep -E '^#[0-9]+.*(DONE|INITED)' "$log" | tail -1 | grep -o 'cov: [0-9]*' || true)
    echo "fuzz: $t: ${execs:-?} executions in ${SECS} s, ${cov:-cov: ?}, no crash"
  else
    echo "fuzz: $t FOUND A CRASH (input in $B/findings/):" >&2
    grep -E 'ERROR|SUMMARY|==[0-9]+==|_fuzzer:' "$log" | head -20 >&2
    # The CI machine's build-fuzz/ is gone after the run: print the input so
    # the log alone reproduces it (base64 -d > input; build-fuzz/.../$t input).
    for a in "$B/findings/$t-"*; do
      [ -f "$a" ] || continue
      echo "fuzz: $(basename "$a") ($(stat -c %s "$a") bytes), base64:" >&2
      head -c 8192 "$a" | base64 -w 100 >&2
    done
    status=1
  fi
done
exit $status
