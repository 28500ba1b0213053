#!/usr/bin/env bash
# The main job: install, build, start the server on the shipped default
# models, stream frames to the terminal, and write files a person can open.
# The server listens on a free port (UNDRIVEN_DEMO_PORT to choose one), so a
# server already running on the default ports is no obstacle.
set -euo pipefail
cd "$(dirname "$0")/.."
bash deploy/install-deps.sh
bash deploy/build.sh
OUT="${UNDRIVEN_DEMO_OUT:-out/demo}"
PORT="${UNDRIVEN_DEMO_PORT:-0}"
mkdir -p "$OUT"
./build/server/undriven-server --model_root=models --models=face,body --host=127.0.0.1 --port="$PORT" \
  --admin_port=-1 --metrics_port=0 > "$OUT/server.out" 2> "$OUT/server.log" &
SERVER=$!
trap 'kill -TERM $SERVER 2>/dev/null; wait $SERVER 2>/dev/null || true' EXIT
for _ in $(seq 300); do
  grep -q "listening on port" "$OUT/server.out" 2>/dev/null && break
  kill -0 $SERVER 2>/dev/null || break
  sleep 0.1
done
if ! grep -q "listening on port" "$OUT/server.out" 2>/dev/null; then
  echo "demo: the server did not start; the end of $OUT/server.log:" >&2
  tail -n 15 "$OUT/server.log" >&2
  exit 1
fi
PORT=$(sed -n 's/^listening on port //p' "$OUT/server.out")
echo "demo: server on 127.0.0.1:$PORT (log: $OUT/server.log)"
C="./build/client/undriven --server=127.0.0.1:$PORT"
$C info --model=face
$C info --model=body
echo "--- 5 s of the face model, its default tokens (undriven info), on the terminal ---"
$C stream --model=face --seconds=5
$C stream --model=face --seconds=10 --format=livelink --out="$OUT/face.csv"
$C stream --model=body --seconds=10 --format=bvh --out="$OUT/body.bvh"
echo "demo: open $OUT/face.csv in Unreal (Live Link Face) and $OUT/body.bvh in Blender"
