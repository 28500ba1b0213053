#!/usr/bin/env bash
# The crowd sweep (RESULTS §9), with its floors in the same run:
#   1. the engine's own rate for the batch (crowd_benchmark: a crowd's tick
#      on a fake clock, no gRPC), 1 and 2 stepping threads;
#   2. the bare gRPC floor for the bytes: undriven-bare-server streaming one
#      session whose "frame" is one crowd message (up to 4,096 characters x 61
#      floats, the 1 MiB messages a crowd is cut into) at the rate that moves
#      a tick of N characters 30 times a second, read by undriven-load;
#   3. undriven-server with crowds: C crowds x N characters at 30 fps
#      (undriven-load --crowd), server CPU per character frame from /proc;
#      float and 16-bit values.
# Output: benchmarks/results/crowd_sweep.txt (key=value lines; SWEEP_NAME=x
# writes x.txt instead).
#
#   benchmarks/crowd_sweep.sh [build]      CROWD_POINTS="crowds,characters ..." SECS=8
# KERNELS="auto eigen" runs every crowd point once per server --kernel
# (16-bit values with the first only); LOW_RANKS="0,0 64,96" once per server
# --window_rank,--hidden_rank pair likewise; WEIGHTS="fp32 int16" once per
# server --weights likewise.
set -euo pipefail
cd "$(dirname "$0")/.."
B=${1:-build}/benchmarks
SERVER_BIN=${1:-build}/server/undriven-server
OUT=benchmarks/results
SECS=${SECS:-8}
POINTS=${CROWD_POINTS:-"1,10000 10,1000 100,100 1,2000 1,3000 1,4000 1,4500 1,5000"}
mkdir -p "$OUT"
LOG="$OUT/${SWEEP_NAME:-crowd_sweep}.txt"
{
  echo "# $(date -u +%Y-%m-%dT%H:%MZ) $(lscpu | sed -n 's/^Model name: *//p'), $(nproc) cores; load generator beside the server"
  echo "# engine floor (crowd_benchmark, fake clock, no gRPC):"
  $B/crowd_benchmark --benchmark_filter='BM_CrowdTick/face|BM_CrowdPack' --benchmark_repetitions=3 \
    --benchmark_report_aggregates_only=true 2>/dev/null | grep -E 'mean|BM_CrowdPack' | sed 's/^/# /'
} | tee "$LOG"

# CPU seconds of a process's threads by name ("engine=8.36 stepper=7.44 ..."):
# where the server's CPU goes (the engine thread, the helper stepping thread,
# the writer, gRPC's threads). thread_cpu PID > before; thread_cpu PID before.
thread_cpu() {
  local t
  for t in /proc/"$1"/task/*; do
    echo "$(tr ' ' _ < "$t/comm") $(awk '{print $14 + $15}' "$t/stat")"
  done 2>/dev/null | awk -v tck="$(getconf CLK_TCK)" -v before="${2:-}" '
    { cpu[$1] += $2 }
    END {
      if (before != "") while ((getline l < before) > 0) { split(l, f, " "); cpu[f[1]] -= f[2] }
      for (k in cpu) if (before == "") print k, cpu[k]; else if (cpu[k] > 0) printf "%s=%.2f ", k, cpu[k] / tck
    }'
}

wait_listening() {
  for _ in $(seq 100); do grep -q listening "$1" 2>/dev/null && return 0; sleep 0.1; done
  return 1
}

# 2. Bare gRPC: one "session" of N x 61 floats a frame.
for n in 1000 10000; do
  per=$((n < 4096 ? n : 4096))
  fps=$(python3 -c "print(30 * $n / $per)")
  $B/undriven-bare-server --port=50171 --dim=$((per * 61)) > /tmp/undriven-crowd-bare.out 2>/dev/null &
  pid=$!
  wait_listening /tmp/undriven-crowd-bare.out
  line=$($B/undriven-load --server=127.0.0.1:50171 --sessions=1 --fps="$fps" --seconds="$SECS" \
    --ramp=0 --channels=1 --server_pid=$pid)
  kill -TERM $pid; wait $pid 2>/dev/null || true
  echo "server=bare tick_of_characters=$n $line" | tee -a "$LOG"
done

# 3. Crowds against undriven-server on the shipped face model, after the
# same characters as single sessions (one stream each: the baseline).
ROOT=$(mktemp -d)
trap 'rm -rf "$ROOT"' EXIT
cp -r models/face "$ROOT/face"
for n in ${SESSION_POINTS:-2000}; do
  "$SERVER_BIN" --model_root="$ROOT" --models=face --host=127.0.0.1 --port=50172 --admin_port=0 \
    --metrics_port=0 --max_sessions=10000 > /tmp/undriven-crowd-srv.out 2>/dev/null &
  pid=$!
  wait_listening /tmp/undriven-crowd-srv.out
  line=$($B/undriven-load --server=127.0.0.1:50172 --sessions="$n" --fps=30 --seconds="$SECS" \
    --ramp=3 --server_pid=$pid)
  kill -TERM $pid; wait $pid 2>/dev/null || true
  echo "server=undriven single_sessions $line" | tee -a "$LOG"
done
KERNELS=${KERNELS:-auto}
LOW_RANKS=${LOW_RANKS:-0,0}
WEIGHTS=${WEIGHTS:-fp32}
for point in $POINTS; do
  IFS=, read -r c n <<< "$point"
  for w in $WEIGHTS; do
  for k in $KERNELS; do
  for lr in $LOW_RANKS; do
  IFS=, read -r r h <<< "$lr"
  for q in 0 1; do
    [ "$q" = 1 ] && [ "$c,$n" != "1,10000" ] && [ "$c,$n" != "1,3000" ] && continue
    [ "$q" = 1 ] && { [ "$k" != "${KERNELS%% *}" ] || [ "$lr" != "${LOW_RANKS%% *}" ] ||
      [ "$w" != "${WEIGHTS%% *}" ]; } && continue
    "$SERVER_BIN" --model_root="$ROOT" --models=face --host=127.0.0.1 --port=50172 --admin_port=0 \
      --metrics_port=0 --max_crowd_characters=20000 --kernel="$k" --window_rank="$r" --hidden_rank="$h" --weights="$w" \
      > /tmp/undriven-crowd-srv.out 2>/dev/null &
    pid=$!
    wait_listening /tmp/undriven-crowd-srv.out
    extra=""
    [ "$q" = 1 ] && extra="--quantize"
    thread_cpu $pid > /tmp/undriven-crowd-threads.before
    line=$($B/undriven-load --server=127.0.0.1:50172 --crowd --crowds="$c" --characters="$n" \
      --fps=30 --seconds="$SECS" --ramp=1 --channels=$((c < 4 ? c : 4)) --server_pid=$pid $extra)
    threads=$(thread_cpu $pid /tmp/undriven-crowd-threads.before)
    kill -TERM $pid; wait $pid 2>/dev/null || true
    echo "server=undriven kernel=$k window_rank=$r hidden_rank=$h weights=$w $line server_threads_cpu_s: $threads" | tee -a "$LOG"
  done
  done
  done
  done
done
