#!/usr/bin/env bash
# N replicas of undriven-server and nginx in front of them, on loopback, for
# tests and for trying failover by hand. No root, no system paths: all state
# (logs, pids, the generated nginx.conf) lives in $UNDRIVEN_CLUSTER_DIR.
#
#   deploy/local-cluster.sh up [N=3]   start N replicas + nginx; prints the ports
#   deploy/local-cluster.sh status     which processes are alive
#   deploy/local-cluster.sh down       SIGTERM everything (replicas drain)
#
# Environment: UNDRIVEN_CLUSTER_DIR (default build/cluster),
# UNDRIVEN_CLUSTER_PORT (nginx's port, default 50050; replica i listens on
# PORT+i, its metrics on PORT+100+i), UNDRIVEN_SERVER (build/server/undriven-server),
# UNDRIVEN_MODELS (models), UNDRIVEN_MODEL_NAMES (face,body),
# UNDRIVEN_DRAIN_SECONDS (2). Then: undriven stream --server=127.0.0.1:50050
set -euo pipefail
cd "$(dirname "$0")/.."
DIR="${UNDRIVEN_CLUSTER_DIR:-$PWD/build/cluster}"
PORT="${UNDRIVEN_CLUSTER_PORT:-50050}"
SERVER="${UNDRIVEN_SERVER:-$PWD/build/server/undriven-server}"
MODELS="${UNDRIVEN_MODELS:-$PWD/models}"
NAMES="${UNDRIVEN_MODEL_NAMES:-face,body}"
DRAIN="${UNDRIVEN_DRAIN_SECONDS:-2}"
NGINX="$(command -v nginx || echo /usr/sbin/nginx)"

wait_port() {  # host port seconds
  local end=$((SECONDS + $3))
  while ! (exec 3<>"/dev/tcp/$1/$2") 2>/dev/null; do
    [ $SECONDS -ge $end ] && return 1
    sleep 0.1
  done
}

up() {
  local n="${1:-3}"
  [ -x "$NGINX" ] || { echo "local-cluster: nginx is not installed (deploy/install-deps.sh)" >&2; exit 1; }
  [ -x "$SERVER" ] || { echo "local-cluster: no server binary at $SERVER (deploy/build.sh)" >&2; exit 1; }
  if [ -f "$DIR/nginx.pid" ] && kill -0 "$(cat "$DIR/nginx.pid")" 2>/dev/null; then
    echo "local-cluster: already up in $DIR (down first)" >&2; exit 1
  fi
  mkdir -p "$DIR/nginx/logs" "$DIR/nginx/tmp"
  local servers=""
  for i in $(seq 1 "$n"); do
    "$SERVER" --model_root="$MODELS" --models="$NAMES" --host=127.0.0.1 --port=$((PORT + i)) \
      --admin_port=-1 --metrics_port=$((PORT + 100 + i)) --drain_seconds="$DRAIN" \
      > "$DIR/replica-$i.log" 2>&1 &
    echo $! > "$DIR/replica-$i.pid"
    servers+="    server 127.0.0.1:$((PORT + i)) max_fails=1 fail_timeout=5s;\n"
  done
  for i in $(seq 1 "$n"); do
    wait_port 127.0.0.1 $((PORT + i)) 60 ||
      { echo "local-cluster: replica $i did not start:" >&2; tail -5 "$DIR/replica-$i.log" >&2; down; exit 1; }
  done
  # deploy/nginx/undriven.conf with these replicas and port, inside a
  # complete nginx.conf whose paths are all under $DIR.
  {
    echo "worker_processes 2;"
    echo "pid $DIR/nginx.pid;"
    echo "events { worker_connections 8192; }"
    echo "http {"
    echo "  access_log off;"
    for t in client_body proxy fastcgi uwsgi scgi; do echo "  ${t}_temp_path $DIR/nginx/tmp/$t;"; done
    sed -e "/# BEGIN replicas/,/# END replicas/c\\
$(printf "%b" "$servers" | sed 's/$/\\/')
" -e "s/^    listen 50051 http2;/    listen 127.0.0.1:$PORT http2;/" deploy/nginx/undriven.conf
    echo "}"
  } > "$DIR/nginx/nginx.conf"
  "$NGINX" -p "$DIR/nginx" -c "$DIR/nginx/nginx.conf" -e "$DIR/nginx/error.log"
  wait_port 127.0.0.1 "$PORT" 10 || { echo "local-cluster: nginx did not start" >&2; cat "$DIR/nginx/error.log" >&2; down; exit 1; }
  echo "local-cluster: nginx 127.0.0.1:$PORT -> $n replicas on 127.0.0.1:$((PORT + 1))..$((PORT + n)) ($DIR)"
}

down() {
  if [ -f "$DIR/nginx.pid" ]; then
    "$NGINX" -p "$DIR/nginx" -c "$DIR/nginx/nginx.conf" -e "$DIR/nginx/error.log" -s quit 2>/dev/null ||
      kill "$(cat "$DIR/nginx.pid")" 2>/dev/null || true
    rm -f "$DIR/nginx.pid"
  fi
  for p in "$DIR"/replica-*.pid; do
    [ -f "$p" ] || continue
    kill -TERM "$(cat "$p")" 2>/dev/null || true
  done
  for p in "$DIR"/replica-*.pid; do
    [ -f "$p" ] || continue
    local pid; pid="$(cat "$p")"
    for _ in $(seq 1 100); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
    kill -KILL "$pid" 2>/dev/null || true
    rm -f "$p"
  done
}

status() {
  local any=0
  for p in "$DIR"/replica-*.pid "$DIR/nginx.pid"; do
    [ -f "$p" ] || continue
    any=1
    if kill -0 "$(cat "$p")" 2>/dev/null; then echo "$(basename "$p" .pid): up (pid $(cat "$p"))"
    else echo "$(basename "$p" .pid): down"; fi
  done
  [ $any = 1 ] || echo "local-cluster: nothing started in $DIR"
}

case "${1:-}" in
  up) up "${2:-3}" ;;
  down) down ;;
  status) status ;;
  *) echo "usage: deploy/local-cluster.sh up [N] | status | down" >&2; exit 2 ;;
esac
