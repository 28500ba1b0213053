#!/usr/bin/env bash
# The exact commands that made the default models in models/face and
# models/body, and the comparison models of the quality report.
#   models/train_defaults.sh face|body [work_dir]
# Trains into work_dir (default /tmp/undriven-train-<kind>) with
# `undriven-train all` (data checks, vqvae, prior, policy, output, mode), then
# copies the published version to models/<kind>/1/model.ckpt.
# BASELINES=1 also trains the report's comparison models (ar, norl, amp, ase).
# Data: $UNDRIVEN_DATA or ../shared/data.
set -euo pipefail
cd "$(dirname "$0")/.."
KIND="$1"
WORK="${2:-/tmp/undriven-train-$KIND}"
DATA="${UNDRIVEN_DATA:-../shared/data}"
T="${TRAIN:-./build/engine/undriven-train}"
STEPS="${POLICY_STEPS:-1500}"
ABLATION_STEPS="${ABLATION_STEPS:-$STEPS}"
rm -rf "$WORK" && mkdir -p "$WORK"
log() { echo "[$(date +%H:%M:%S)] $*"; }
time_it() { local s=$(date +%s); "$@"; log "took $(( $(date +%s) - s )) s: $*"; }

# Faces take their head motion from the body mocap (the face takes have none;
# this makes the face model CC BY-NC like the body data). HEAD=0: without.
HEAD_FLAG=""
[ "$KIND" = face ] && [ "${HEAD:-1}" = 1 ] && HEAD_FLAG="--head_from_body"
# Bodies get 2,048 tokens (RESULTS §11.10: the clips default streams PCA FD-5
# 0.985x the 1,024-token body's on the shared split, named actions
# recognised 0.99x the real rate, 0.92x before; 1,024 had been 0.91-1.01x
# the 256-token body's, §11.9, and 256 0.71-0.85x the 64-token body's,
# §7.4); faces keep 64. Bodies also normalise every channel by at least
# 0.02 (--norm_floor: a toe's rotation, deviation 3e-5, otherwise weighs as
# much as an arm's) and stream the eight channels that move less than 0.002
# (knee / elbow off-axis 6-D components, toes) at their training mean
# (--hold_below: the floored model does not resolve them); RESULTS §11.11:
# the default streams 1.48x the training data's own distance (1.54x). The
# body's policy may make any frame-to-frame change the data makes
# (--step_bound=1: the step bound is 1.1x the largest change where that
# exceeds 4x the RMS change; at 4x RMS alone 99.8 % of a dash's frames and
# 75 % of a run's change more than the policy could, RESULTS §11.12). Its
# training draws every action alike (--action_balance=1: a dash is 1 % of
# the frames, a call 0.3 %) and pulls a frame that follows a take's tokens
# to the take's own frame (--corr_target=take); RESULTS §11.13: pooled over
# five folds 19 of 21 actions closer to their held-out takes than their own
# clips shuffled (18), actions recognised 0.97x the real rate (0.94x).
BODY_FLAGS=""
[ "$KIND" = body ] && BODY_FLAGS="--codebook=2048 --norm_floor=0.02 --hold_below=0.002 --step_bound=1 --action_balance=1 --corr_target=take"
# The shipped model: every stage, the VQ-VAE from configs/<kind>-vqvae.flags'
# settings (K = 64 faces / 2,048 bodies, latent 16, 40 epochs faces / 30 bodies), all three
# rewards, 48-frame differentiable rollouts, the default token source measured.
time_it $T all --kind=$KIND --data="$DATA" --out="$WORK" --model=$KIND --steps=$STEPS $HEAD_FLAG $BODY_FLAGS
if [ "${BASELINES:-0}" = 1 ]; then
  # Baselines and ablations for the report (published under other names),
  # on the staging root's token space.
  S="$WORK/.train-$KIND"
  time_it $T ar --data="$DATA" --out="$S" --model=$KIND --publish=$KIND-ar --steps=3000
  for preset in norl amp ase; do
    time_it $T policy --data="$DATA" --out="$S" --model=$KIND --preset=$preset --steps=$ABLATION_STEPS \
      --publish=$KIND-$preset
  done
fi
mkdir -p models/$KIND/1
latest=$(ls "$WORK/$KIND" | grep -E '^[0-9]+$' | sort -n | tail -1)
cp "$WORK/$KIND/$latest/model.ckpt" models/$KIND/1/model.ckpt.tmp
mv models/$KIND/1/model.ckpt.tmp models/$KIND/1/model.ckpt
log "default model: models/$KIND/1/model.ckpt (from $WORK/$KIND/$latest)"
