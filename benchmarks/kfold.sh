#!/usr/bin/env bash
# Take-level K-fold cross-validation (issue 13): trains one model per fold
# with `undriven-train all --folds=K --fold=k` (the shipped recipe otherwise)
# and scores each with undriven-eval against its own held-out takes; the
# per-fold tables go to benchmarks/results/kfold_<kind>_fold<k>.md and the
# mean and spread over folds to benchmarks/results/kfold_<kind>.md.
#   benchmarks/kfold.sh face|body [K=5] [parallel jobs=2] [work root]
# FOLDS="1 2" runs only those folds (the summary still reads every fold's
# table that benchmarks/results holds).
# Data: $UNDRIVEN_DATA or ../shared/data. Faces get --head_from_body (as face/1).
set -euo pipefail
cd "$(dirname "$0")/.."
KIND="$1"; K="${2:-5}"; JOBS="${3:-2}"; ROOT="${4:-/tmp/undriven-kfold-$KIND}"
DATA="${UNDRIVEN_DATA:-../shared/data}"
TRAIN="${TRAIN:-build/engine/undriven-train}"; EVAL="${EVAL:-build/engine/undriven-eval}"
EXTRA=""
[ "$KIND" = face ] && EXTRA="--head_from_body"
mkdir -p "$ROOT" benchmarks/results
run_fold() {
  local k="$1" m="$KIND-fold$1"
  if [ ! -d "$ROOT/$m" ]; then
    "$TRAIN" all --kind="$KIND" --data="$DATA" --out="$ROOT" --model="$m" \
      --folds="$K" --fold="$k" $EXTRA $([ -d "$ROOT/.train-$m" ] && echo --resume) \
      > "$ROOT/$m.train.log" 2>&1
  fi
  "$EVAL" --kind="$KIND" --data="$DATA" --model_root="$ROOT" --model="$m" \
    --policies="$m:Ours-R" --seqs=8 --length=2000 --long=0 --seed=1 \
    > "benchmarks/results/kfold_${KIND}_fold$k.md" 2> "$ROOT/$m.eval.log"
  echo "fold $k done: benchmarks/results/kfold_${KIND}_fold$k.md"
}
export -f run_fold
export KIND K ROOT DATA EXTRA TRAIN EVAL
echo "${FOLDS:-$(seq 0 $((K - 1)))}" | tr ' ' '\n' | xargs -P "$JOBS" -I{} bash -c 'run_fold {}'
python3 benchmarks/kfold_summary.py "$KIND" "$K" "$ROOT" > "benchmarks/results/kfold_$KIND.md"
cat "benchmarks/results/kfold_$KIND.md"
