#!/usr/bin/env bash
# Re-runs every benchmark on this machine and writes raw results and plots to
# benchmarks/results/ (see RESULTS.md for what they mean).
#   benchmarks/run_all.sh [seconds_per_load_point]
#   SECTIONS="reload plots" benchmarks/run_all.sh    # only some of: engine torch load reload plots
#   SERVER_BIN=/path/to/other/undriven-server ...      # the server under test (A/B against another build)
#   OUT=/tmp/x RELOAD_POINTS="500,1" ...               # elsewhere; reload points "sessions,frames_per_msg ..."
#   LOAD_POINTS="1,1500 1,2000" REPEATS=3 SECTIONS=load ...   # chosen "frames_per_msg,sessions" points, repeated
# Needs the shipped models (models/face, models/body) and, for the PyTorch
# comparison, python3-torch + libopenblas0-pthread (deploy/install-bench-deps.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
SECS="${1:-10}"
OUT="${OUT:-benchmarks/results}"
mkdir -p "$OUT"
B=./build/benchmarks
SERVER_BIN="${SERVER_BIN:-./build/server/undriven-server}"
SECTIONS="${SECTIONS:-engine torch load reload plots}"
want() { [[ " $SECTIONS " == *" $1 "* ]]; }
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(date -u +%F)" | tee "$OUT/machine.txt"

# 1. Engine speed: policy step vs matrix-product floor, per batch size.
want engine && $B/policy_benchmark --benchmark_counters_tabular=true --benchmark_min_time=0.3 \
  --benchmark_out="$OUT/policy_benchmark.json" --benchmark_out_format=json | tee "$OUT/policy_benchmark.txt"

# 1b. What a hot reload costs, stage by stage (read, checksum, parse, build).
want engine && $B/load_benchmark --benchmark_repetitions=3 --benchmark_report_aggregates_only=true \
  | tee "$OUT/load_benchmark.txt"

# 2. The same network in PyTorch (same weights, same run).
want torch && for kind in face body; do
  /usr/bin/python3 benchmarks/torch_compare.py models/$kind/1/model.ckpt $B/undriven-mlp-io | tee "$OUT/torch_$kind.md" || true
done

# 3. Service load: sessions sweep at 30 fps against undriven-server and the bare gRPC floor.
run_point() {  # server_cmd... ; prints the load line
  local port=$1 kind=$2 n=$3 mode=$4 extra=$5
  if [ "$kind" = bare ]; then
    $B/undriven-bare-server --port=$port --dim=61 > /tmp/undriven-bench-srv.out 2>/dev/null &
  else
    "$SERVER_BIN" --model_root="$ROOT" --models=face --host=127.0.0.1 --port=$port \
      --metrics_port=0 --max_sessions=10000 > /tmp/undriven-bench-srv.out 2>/dev/null &
  fi
  local pid=$!
  for _ in $(seq 100); do grep -q listening /tmp/undriven-bench-srv.out 2>/dev/null && break; sleep 0.1; done
  $B/undriven-load --server=127.0.0.1:$port --sessions=$n --fps=30 --seconds=$SECS --ramp=3 --mode=$mode \
    --server_pid=$pid $extra
  kill -TERM $pid; wait $pid 2>/dev/null || true
}
ROOT=$(mktemp -d)
trap 'rm -rf "$ROOT"' EXIT
cp -r models/face "$ROOT/face"
if want load; then
: > "$OUT/load_sweep.txt"
# One frame per message (each frame sent at its time), then two (the server
# makes each frame one period ahead and sends pairs: half the messages).
# LOAD_POINTS="fpm,sessions ..." and REPEATS re-run chosen points (each rep
# runs both servers back to back); the default is the whole sweep, once.
DEFAULT_POINTS=$(for fpm in 1 2; do for n in 250 500 1000 1500 2000 2500 3000; do echo -n "$fpm,$n "; done; done)
for rep in $(seq "${REPEATS:-1}"); do
  for point in ${LOAD_POINTS:-$DEFAULT_POINTS}; do
    IFS=, read -r fpm n <<< "$point"
    for kind in undriven bare; do
      line=$(run_point 50151 $kind $n random "--frames_per_message=$fpm")
      echo "server=$kind $line" | tee -a "$OUT/load_sweep.txt"
    done
  done
done
if [ -z "${LOAD_POINTS:-}" ]; then
  line=$(run_point 50151 undriven 1000 tokens "")
  echo "server=undriven $line" | tee -a "$OUT/load_sweep.txt"
fi
fi

# 4. Hot reload under load, with and without a reload every 5 s: 500 sessions
# at one frame per message, 2000 at two.
if want reload; then
: > "$OUT/reload.txt"
for point in ${RELOAD_POINTS:-500,1 2000,2}; do
  IFS=, read -r -a pt <<< "$point"
  set -- "${pt[@]}"
  for rep in 1 2; do
    echo "reloads=no $(run_point 50151 undriven $1 random "--frames_per_message=$2")" | tee -a "$OUT/reload.txt"
    echo "reloads=every5s $(run_point 50151 undriven $1 random "--frames_per_message=$2 --reload_root=$ROOT --reload_model=face --reload_every=5")" | tee -a "$OUT/reload.txt"
  done
done
fi

# 5. Plots.
if want plots; then /usr/bin/python3 benchmarks/plot_results.py "$OUT"; fi
