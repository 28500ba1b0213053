#!/usr/bin/env bash
# Builds the server image, runs it, waits until it is SERVING, streams frames
# through it with the host's CLI, and stops it. Too slow for the test command
# (the image compiles the project); benchmarks/RESULTS.md says when it last
# passed. Needs Docker's daemon (Debian's docker.io) and the host's build
# (deploy/build.sh) for the CLI.
#   deploy/docker/test.sh [IMAGE_TAG]
# Without a registry, the base images are made from Debian's mirror with
# debootstrap and `docker import`ed as debian:bookworm and debian:bookworm-slim
# when they are missing.
set -euo pipefail
cd "$(dirname "$0")/../.."
TAG="${1:-undriven:test}"
CLI=build/client/undriven
[ -x "$CLI" ] || { echo "docker-test: build the CLI first (bash deploy/build.sh)" >&2; exit 1; }
if ! docker info >/dev/null 2>&1; then
  echo "docker-test: no Docker daemon (apt-get install docker.io; dockerd &)" >&2
  exit 1
fi
for base in debian:bookworm debian:bookworm-slim; do
  if ! docker image inspect "$base" >/dev/null 2>&1; then
    root=$(mktemp -d)
    echo "docker-test: making $base with debootstrap (minbase)"
    debootstrap --variant=minbase bookworm "$root" http://deb.debian.org/debian >/dev/null
    tar -C "$root" -c . | docker import - "$base" >/dev/null
    rm -rf "$root"
  fi
done
echo "docker-test: building $TAG"
docker build -q -f deploy/docker/Dockerfile -t "$TAG" . >/dev/null
NAME="undriven-test-$$"
docker run -d --rm --name "$NAME" -p 127.0.0.1::50051 "$TAG" >/dev/null
trap 'docker stop -t 15 "$NAME" >/dev/null 2>&1 || true' EXIT
PORT=$(docker port "$NAME" 50051/tcp | head -n1 | sed 's/.*://')
for _ in $(seq 60); do
  if $CLI health --server=127.0.0.1:"$PORT" >/dev/null 2>&1; then break; fi
  sleep 1
done
$CLI health --server=127.0.0.1:"$PORT"
$CLI stream --server=127.0.0.1:"$PORT" --model=face --seconds=1 --unpaced --format=csv --out=/tmp/"$NAME".csv
rows=$(wc -l < /tmp/"$NAME".csv)
rm -f /tmp/"$NAME".csv
[ "$rows" -eq 31 ] || { echo "docker-test: $rows CSV rows, want 31"; docker logs "$NAME"; exit 1; }
# The image's own HEALTHCHECK (undriven health inside the container).
state=none
for _ in $(seq 60); do
  state=$(docker inspect -f '{{.State.Health.Status}}' "$NAME" 2>/dev/null || echo none)
  [ "$state" = healthy ] && break
  sleep 1
done
[ "$state" = healthy ] || { echo "docker-test: container health '$state', want healthy"; docker logs "$NAME"; exit 1; }
docker stop -t 15 "$NAME" >/dev/null
trap - EXIT
echo "docker-test: ok: $TAG served 30 frames on port $PORT (container health: $state)"
