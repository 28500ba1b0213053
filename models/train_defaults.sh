#!/usr/bin/env bash
# The exact commands that made the default models in models/face and
# models/body, and the comparison models of the quality report.
#   models/train_defaults.sh face|body [work_dir]
# Trains into work_dir (default /tmp/undriven-train-<kind>), then copies the
# final checkpoint to models/<kind>/1/model.ckpt. Data: $UNDRIVEN_DATA or ../shared/data.
set -euo pipefail
cd "$(dirname "$0")/.."
KIND="$1"
WORK="${2:-/tmp/undriven-train-$KIND}"
DATA="${UNDRIVEN_DATA:-../shared/data}"
T=./build/engine/undriven-train
STEPS="${POLICY_STEPS:-1500}"
ABLATION_STEPS="${ABLATION_STEPS:-$STEPS}"
rm -rf "$WORK" && mkdir -p "$WORK"
log() { echo "[$(date +%H:%M:%S)] $*"; }
time_it() { local s=$(date +%s); "$@"; log "took $(( $(date +%s) - s )) s: $*"; }

# Faces take their head motion from the body mocap (the face takes have none;
# this makes the face model CC BY-NC like the body data). HEAD=0: without.
HEAD_FLAG=""
[ "$KIND" = face ] && [ "${HEAD:-1}" = 1 ] && HEAD_FLAG="--head_from_body"
time_it $T vqvae --flagfile=models/configs/$KIND-vqvae.flags --data="$DATA" --out="$WORK" --model=$KIND $HEAD_FLAG
time_it $T prior --data="$DATA" --out="$WORK" --model=$KIND --context=4 --prior_hidden=256 --prior_epochs=30
# The shipped policy: all three rewards, 48-frame differentiable rollouts.
time_it $T policy --data="$DATA" --out="$WORK" --model=$KIND --preset=ours --steps=$STEPS --unroll=48 --batch=128
# Baselines and ablations for the report (published under other names).
time_it $T ar --data="$DATA" --out="$WORK" --model=$KIND --publish=$KIND-ar --steps=3000
for preset in norl amp ase; do
  time_it $T policy --data="$DATA" --out="$WORK" --model=$KIND --preset=$preset --steps=$ABLATION_STEPS \
    --publish=$KIND-$preset
done
# Last: the output stage's statistics (ranges, feet, blinks) on the shipped policy.
time_it $T output --data="$DATA" --out="$WORK" --model=$KIND
mkdir -p models/$KIND/1
latest=$(ls "$WORK/$KIND" | grep -E '^[0-9]+$' | sort -n | tail -1)
cp "$WORK/$KIND/$latest/model.ckpt" models/$KIND/1/model.ckpt.tmp
mv models/$KIND/1/model.ckpt.tmp models/$KIND/1/model.ckpt
log "default model: models/$KIND/1/model.ckpt (from $WORK/$KIND/$latest)"
