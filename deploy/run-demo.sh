#!/usr/bin/env bash
# The main job: install, build, then run Undriven on the shared data.
# Until the motion server lands this trains a small VQ-VAE token space on the
# Live Link Face takes and prints the quality table (paper Table 1 shape) for
# it next to the GT / Random-5 / SRandom-5 references, then exports decoded
# tokens as a Live Link Face CSV a person can open.
set -euo pipefail
cd "$(dirname "$0")/.."
bash deploy/install-deps.sh
bash deploy/build.sh
DATA="${UNDRIVEN_DATA:-../shared/data}"
OUT="${UNDRIVEN_DEMO_OUT:-out/demo}"
rm -rf "$OUT" && mkdir -p "$OUT"
./build/engine/undriven-train vqvae --kind=face --data="$DATA" --out="$OUT/models" --model=face \
  --config=models/configs/face-vqvae.conf --epochs=20
./build/engine/undriven-eval --kind=face --data="$DATA" --model_root="$OUT/models" --model=face
echo "demo: models under $OUT/models"
