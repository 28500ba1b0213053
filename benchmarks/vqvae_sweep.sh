#!/usr/bin/env bash
# VQ-VAE size sweep: codebook size K x latent size x width, per dataset.
# Prints one markdown row per setting with the training-set code usage and
# perplexity after the last epoch and the reconstruction error (normalised
# units, MSE per feature) on the training and test splits.
#   benchmarks/vqvae_sweep.sh [face|body] [epochs]
set -euo pipefail
cd "$(dirname "$0")/.."
KIND="${1:-face}"
EPOCHS="${2:-20}"
DATA="${UNDRIVEN_DATA:-../shared/data}"
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT
echo "| kind | K | latent | hidden | epochs | usage | perplexity | train recon | test recon | seconds |"
echo "|---|---|---|---|---|---|---|---|---|---|"
for K in 32 64 128 256; do
  for LAT in 8 16 32; do
    for H in 256; do
      start=$(date +%s.%N)
      log=$(./build/engine/undriven-train vqvae --kind="$KIND" --data="$DATA" --out="$TMP" \
        --model="s-$K-$LAT-$H" --codebook="$K" --latent="$LAT" --hidden="$H" --epochs="$EPOCHS")
      end=$(date +%s.%N)
      last=$(echo "$log" | grep '^epoch' | tail -1)
      test=$(echo "$log" | grep '^test:')
      usage=$(echo "$last" | sed -E 's/.*\(([0-9]+)%\).*/\1/')
      ppl=$(echo "$last" | sed -E 's/.*perplexity ([0-9.]+).*/\1/')
      trec=$(echo "$last" | sed -E 's/.*recon ([0-9.]+).*/\1/')
      terec=$(echo "$test" | sed -E 's/.*recon ([0-9.]+).*/\1/')
      printf "| %s | %d | %d | %d | %d | %s%% | %s | %s | %s | %.0f |\n" "$KIND" "$K" "$LAT" "$H" "$EPOCHS" \
        "$usage" "$ppl" "$trec" "$terec" "$(awk "BEGIN{print $end - $start}")"
    done
  done
done
