#!/usr/bin/env bash
# Installs everything Undriven needs to build, test and run, from Debian's
# packages. Idempotent: a second run installs nothing new. Run as root.
set -euo pipefail

PACKAGES=(
  build-essential cmake pkg-config
  libeigen3-dev libabsl-dev libgtest-dev libgmock-dev libbenchmark-dev
  libgrpc++-dev protobuf-compiler-grpc libprotobuf-dev protobuf-compiler
  prometheus-cpp-dev zlib1g-dev
  python3 python3-grpcio python3-protobuf python3-liblo
  gnuplot-nox clang-format openssl clang libclang-rt-14-dev
  libcivetweb-dev chromium nginx-core curl python3-yaml
)
# The browser page (client/web) is bundled with npm; the machine's Node.js
# and npm where present, else Debian's.
command -v npm >/dev/null || PACKAGES+=(nodejs npm)

missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ]; then
  echo "install-deps: all ${#PACKAGES[@]} packages present"
  exit 0
fi
if [ "$(id -u)" -ne 0 ]; then
  echo "install-deps: need root to install: ${missing[*]}" >&2
  exit 1
fi
echo "install-deps: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends "${missing[@]}"
