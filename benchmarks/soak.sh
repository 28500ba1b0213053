#!/usr/bin/env bash
# Soak: the server on a copy of the shipped face model, undriven-soak against
# it (SESSIONS paced avatars with churn, pushes, dropped and resumed streams,
# a reload every 30 s) for SECONDS; prints the soak's key=value line and the
# server's log of warnings. Exit status: the soak's (gaps, undocumented
# endings or failed creates fail it).
#   benchmarks/soak.sh [SECONDS=3600] [SESSIONS=500]
set -euo pipefail
cd "$(dirname "$0")/.."
SECS="${1:-3600}"
N="${2:-500}"
B=build/benchmarks
ROOT=$(mktemp -d)
trap 'rm -rf "$ROOT"' EXIT
cp -r models/face "$ROOT/face"
build/server/undriven-server --model_root="$ROOT" --models=face --port=50171 --admin_port=50173 \
  --metrics_port=0 --max_sessions=10000 --poll_seconds=0 > "$ROOT/server.out" 2> "$ROOT/server.log" &
PID=$!
for _ in $(seq 100); do grep -q listening "$ROOT/server.out" 2>/dev/null && break; sleep 0.1; done
rc=0
$B/undriven-soak --server=127.0.0.1:50171 --admin_server=127.0.0.1:50173 --sessions="$N" --seconds="$SECS" \
  --server_pid=$PID --reload_root="$ROOT" --reload_model=face --reload_every=30 || rc=$?
kill -TERM $PID; wait $PID 2>/dev/null || true
echo "server warnings: $(grep -c 'level=warning' "$ROOT/server.log" || true)"
grep 'level=warning' "$ROOT/server.log" | head -5 || true
exit $rc
