#!/usr/bin/env python3
"""Mean and spread over folds of benchmarks/results/kfold_<kind>_fold<k>.md.

usage: kfold_summary.py face|body K [work root] [tag]
A tag (kfold.sh's TAG, e.g. k256) reads kfold_<kind>_fold<k>_<tag>.md and the
logs of models <kind>-<tag>-fold<k>.
Reads each fold's first table (undriven-eval's FD table) and the fold's
default token source from its mode log (<kind>-fold<k>.mode.log, a later
`undriven-train mode` run) or else its training log, and prints one Markdown table:
per method, FD-5 / FD-10 / velocity FD-5 as mean ± std (min-max) over the
folds, then how often Ours-R with its default tokens beats both SRandom-5
variants on FD-5 and FD-10.
"""
import os
import re
import statistics
import sys

SUFFIX = {"uniform": "", "data_frequency": " (data-frequency random tokens)",
          "autoregressive": " (AR tokens)"}


def table(path):
    rows, header = {}, None
    for line in open(path):
        if not line.startswith("|"):
            if header:
                break
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if header is None:
            header = cells
            continue
        if set(cells[0]) <= set("-"):
            continue
        rows[cells[0]] = dict(zip(header[1:], cells[1:]))
    return header, rows


def number(s):
    try:
        return float(s)
    except ValueError:
        return None


def main():
    kind, k = sys.argv[1], int(sys.argv[2])
    root = sys.argv[3] if len(sys.argv) > 3 else f"/tmp/undriven-kfold-{kind}"
    tag = sys.argv[4] if len(sys.argv) > 4 else ""
    model = f"{kind}-{tag}" if tag else kind
    fold_table = lambda f: f"benchmarks/results/kfold_{kind}_fold{f}{'_' + tag if tag else ''}.md"
    cols = ["PCA FD-5", "PCA FD-10", "Vel FD-5"]
    per_fold, defaults, order = [], [], []
    present = [f for f in range(k) if os.path.exists(fold_table(f))]
    for f in present:
        header, rows = table(fold_table(f))
        per_fold.append(rows)
        for name in rows:
            if name not in order:
                order.append(name)
        # A later `undriven-train mode` re-run (<kind>-fold<k>.mode.log) wins
        # over the choice the training's own mode stage made.
        m = None
        for log, pattern in ((f"{model}-fold{f}.mode.log", r"default token source (\w+)"),
                             (f"{model}-fold{f}.train.log", r"default tokens: (\w+)")):
            log = os.path.join(root, log)
            if m is None and os.path.exists(log):
                m = re.search(pattern, open(log).read())
        defaults.append(m.group(1) if m else "uniform")
    done = "" if len(present) == k else f", folds {', '.join(map(str, present))} of {k}"
    print(f"### {kind}{' (' + tag + ')' if tag else ''}: take-level {k}-fold cross-validation{done} (mean ± std, min–max over folds)\n")
    print("| Method | " + " | ".join(cols) + " |")
    print("|---|" + "---|" * len(cols))
    for name in order:
        cells = []
        # A row some folds' tables lack (added to undriven-eval later) says
        # which folds its numbers are over.
        have = [f for f, r in zip(present, per_fold) if name in r]
        label = name if len(have) == len(present) else \
            f"{name} (folds {', '.join(map(str, have))} only)"
        for c in cols:
            v = [number(r[name][c]) for r in per_fold if name in r and c in r[name]]
            v = [x for x in v if x is not None]
            if not v:
                cells.append("—")
                continue
            sd = statistics.stdev(v) if len(v) > 1 else 0.0
            cells.append(f"{statistics.mean(v):.3f} ± {sd:.3f} ({min(v):.3f}–{max(v):.3f})")
        print(f"| {label} | " + " | ".join(cells) + " |")
    wins = {c: 0 for c in cols[:2]}
    lines = []
    for f, rows in zip(present, per_fold):
        ours = rows.get("Ours-R" + SUFFIX[defaults[present.index(f)]])
        refs = [rows.get("SRandom-5"), rows.get("SRandom-5 (clips by take)")]
        if not ours or not all(refs):
            continue
        verdict = []
        for c in cols[:2]:
            o = number(ours[c])
            beat = all(o < number(r[c]) for r in refs)
            wins[c] += beat
            verdict.append(f"{c} {o:.3f} vs {min(number(r[c]) for r in refs):.3f}"
                           f"{' (wins)' if beat else ' (loses)'}")
        lines.append(f"- fold {f}: default tokens {defaults[f]}; " + "; ".join(verdict))
    print(f"\nOurs-R with each fold's default tokens below both SRandom-5 variants: "
          f"FD-5 in {wins['PCA FD-5']}/{len(present)} folds, FD-10 in {wins['PCA FD-10']}/{len(present)}.")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
