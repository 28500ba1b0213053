#!/usr/bin/env bash
# Whether two server binaries stream the same frames for the same requests:
# the check a refactor that must not change behaviour runs (issue 36).
# Starts each on the shipped models in turn, streams every case through one
# CLI (unpaced CSV), and compares the files byte for byte.
#   benchmarks/same_frames.sh OLD_SERVER NEW_SERVER [CLI] [OUT_DIR]
# Prints "identical: CASE (N frames)" or "DIFFERENT: CASE"; exits 1 on any
# difference.
set -euo pipefail
OLD="$1"; NEW="$2"
CLI="${3:-build/client/undriven}"
OUT="${4:-$(mktemp -d)}"
mkdir -p "$OUT"
MODELS="${MODELS:-models}"
cases=(
  "face_default|--model=face --mode=default --seconds=10"
  "face_random|--model=face --mode=random --seconds=10"
  "face_ar|--model=face --mode=ar --seconds=10"
  "face_clips_sad|--model=face --mode=clips --style=sad --seconds=10"
  "face_uniform|--model=face --mode=random --draw=uniform --seconds=10"
  "face_datafreq|--model=face --mode=random --draw=data_frequency --seconds=10"
  "face_tokens|--model=face --mode=tokens --tokens=3:40,17:60 --seconds=5"
  "body_default|--model=body --mode=default --seconds=10"
  "body_random|--model=body --mode=random --seconds=10"
  "body_ar|--model=body --mode=ar --seconds=10"
  "body_walk|--model=body --action=walk --seconds=10"
  "body_tokens_tired|--model=body --mode=tokens --tokens=5:30 --style=tired --seconds=5"
)
status=0
for which in old new; do
  bin="$OLD"; [ "$which" = new ] && bin="$NEW"
  port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
  "$bin" --model_root="$MODELS" --models=face,body --host=127.0.0.1 --port="$port" --admin_port=0 \
    --metrics_port=0 --drain_seconds=0 >"$OUT/$which.log" 2>&1 &
  pid=$!
  for _ in $(seq 100); do
    "$CLI" info --server=127.0.0.1:"$port" >/dev/null 2>&1 && break
    sleep 0.2
  done
  for c in "${cases[@]}"; do
    name="${c%%|*}"; flags="${c#*|}"
    # shellcheck disable=SC2086
    "$CLI" stream --server=127.0.0.1:"$port" $flags --seed=5 --unpaced --format=csv \
      --out="$OUT/${which}_$name.csv" >/dev/null 2>&1 || echo "stream failed: $which $name" >&2
  done
  kill "$pid"; wait "$pid" 2>/dev/null || true
done
for c in "${cases[@]}"; do
  name="${c%%|*}"
  if cmp -s "$OUT/old_$name.csv" "$OUT/new_$name.csv" && [ -s "$OUT/new_$name.csv" ]; then
    echo "identical: $name ($(($(wc -l <"$OUT/new_$name.csv") - 1)) frames)"
  else
    echo "DIFFERENT: $name"; status=1
  fi
done
exit $status
