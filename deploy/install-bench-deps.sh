#!/usr/bin/env bash
# Extra packages for benchmarks/run_all.sh only: PyTorch (with OpenBLAS, as a
# user would run it: without libopenblas0-pthread Debian's PyTorch falls back
# to reference BLAS) for the side-by-side comparison; NumPy and SciPy for
# benchmarks/follow_fit.py (channel driving's FD against held-out takes).
set -euo pipefail
bash "$(dirname "$0")/install-deps.sh"
export DEBIAN_FRONTEND=noninteractive
dpkg -s python3-torch libopenblas0-pthread python3-numpy python3-scipy >/dev/null 2>&1 && exit 0
apt-get update -qq
apt-get install -y -qq --no-install-recommends python3-torch libopenblas0-pthread python3-numpy \
  python3-scipy
