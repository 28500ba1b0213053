#!/usr/bin/env bash
# Take-level K-fold cross-validation (issue 13): trains one model per fold
# with `undriven-train all --folds=K --fold=k` (the shipped recipe otherwise)
# and scores each with undriven-eval against its own held-out takes; the
# per-fold tables go to benchmarks/results/kfold_<kind>_fold<k>.md and the
# mean and spread over folds to benchmarks/results/kfold_<kind>.md.
#   benchmarks/kfold.sh face|body [K=5] [parallel jobs=2] [work root]
# FOLDS="1 2" runs only those folds (the summary still reads every fold's
# table that benchmarks/results holds).
# TAG=k256 TRAIN_FLAGS="--codebook=256" trains a variant of the recipe: models
# <kind>-<tag>-fold<k>, tables kfold_<kind>_fold<k>_<tag>.md and the summary
# kfold_<kind>_<tag>.md.
# Data: $UNDRIVEN_DATA or ../shared/data. Faces get --head_from_body (as face/1).
set -euo pipefail
cd "$(dirname "$0")/.."
KIND="$1"; K="${2:-5}"; JOBS="${3:-2}"; ROOT="${4:-/tmp/undriven-kfold-$KIND}"
DATA="${UNDRIVEN_DATA:-../shared/data}"
TRAIN="${TRAIN:-build/engine/undriven-train}"; EVAL="${EVAL:-build/engine/undriven-eval}"
EXTRA="${TRAIN_FLAGS:-}"
TAG="${TAG:-}"
[ "$KIND" = face ] && EXTRA="$EXTRA --head_from_body"
mkdir -p "$ROOT" benchmarks/results
run_fold() {
  local k="$1" m="$KIND${TAG:+-$TAG}-fold$1" table="benchmarks/results/kfold_${KIND}_fold$1${TAG:+_$TAG}.md"
  if [ ! -d "$ROOT/$m" ]; then
    "$TRAIN" all --kind="$KIND" --data="$DATA" --out="$ROOT" --model="$m" \
      --folds="$K" --fold="$k" $EXTRA $([ -d "$ROOT/.train-$m" ] && echo --resume) \
      > "$ROOT/$m.train.log" 2>&1
  fi
  "$EVAL" --kind="$KIND" --data="$DATA" --model_root="$ROOT" --model="$m" \
    --policies="$m:Ours-R" --seqs=8 --length=2000 --long=0 --seed=1 \
    > "$table" 2> "$ROOT/$m.eval.log"
  echo "fold $k done: $table"
}
export -f run_fold
export KIND K ROOT DATA EXTRA TAG TRAIN EVAL
echo "${FOLDS:-$(seq 0 $((K - 1)))}" | tr ' ' '\n' | xargs -P "$JOBS" -I{} bash -c 'run_fold {}'
SUMMARY="benchmarks/results/kfold_$KIND${TAG:+_$TAG}.md"
python3 benchmarks/kfold_summary.py "$KIND" "$K" "$ROOT" "$TAG" > "$SUMMARY"
cat "$SUMMARY"
