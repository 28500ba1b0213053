#!/usr/bin/env bash
# The quality report (paper Tables 1-2 and the "unlimited" measures) for both
# datasets, from the models that models/train_defaults.sh trained.
#   benchmarks/quality_report.sh [face_work_dir] [body_work_dir]
# Writes benchmarks/results/quality_<kind>.md and benchmarks/figures/<kind>_*.png.
set -euo pipefail
cd "$(dirname "$0")/.."
FACE="${1:-/tmp/undriven-train-face}"
BODY="${2:-/tmp/undriven-train-body}"
DATA="${UNDRIVEN_DATA:-../shared/data}"
mkdir -p benchmarks/results benchmarks/figures
E=./build/engine/undriven-eval
policies() {  # kind work_dir
  local list="$1:Ours-R (rollout trainer)"
  for extra in ppo-init:"Ours-R (PPO from rollout result)" ppo:"Ours-R (PPO from scratch)" norl:"Ours-R (No RL; single step)" amp:"AMP (realism only)" ase:"ASE (realism + diversity)"; do
    local name="$1-${extra%%:*}"
    [ -d "$2/$name" ] && list="$list,$name:${extra#*:}"
  done
  echo "$list"
}
KINDS="${KINDS:-face body}"
if [[ " $KINDS " == *" face "* ]]; then
$E --kind=face --data="$DATA" --model_root="$FACE" --model=face --ar_model=face-ar --policies="$(policies face "$FACE")" \
  --seqs=8 --length=2000 --long=20000 --long_seqs=4 --seed=1 --figures=benchmarks/figures --figure_feature=JawOpen \
  | tee benchmarks/results/quality_face.md
fi
if [[ " $KINDS " == *" body "* ]]; then
$E --kind=body --data="$DATA" --model_root="$BODY" --model=body --ar_model=body-ar --policies="$(policies body "$BODY")" \
  --seqs=8 --length=2000 --long=20000 --long_seqs=4 --seed=1 --figures=benchmarks/figures --figure_feature=root_height \
  | tee benchmarks/results/quality_body.md
fi
