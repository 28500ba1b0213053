#!/usr/bin/env python3
"""Channel driving as a user gets it (issue 37): `undriven follow` drives the
chosen channels of real takes into the shipped face, and this measures what
streams against three things, per take and seed:

  follow   the take's channels driven (--channels), the rest generated
  free     the same seed with nothing driven
  overlay  free with the take's driven channels pasted on (what layering
           tools do; on the channels not driven it is `free`)

Measures: exactness (max |out - take| on the driven channels once caught up,
and the frames until then), the jumps at start and after the take ends
(largest frame-to-frame change of a driven channel over that channel's p99
in the take), PCA FD-5 against the take itself on the channels not driven
and on all channels, blinks per minute and head motion (std of HeadYaw,
HeadPitch, HeadRoll).

usage: follow_fit.py --cli=build/client/undriven --server=HOST:PORT
           --channels='JawOpen,Mouth*' --seeds=1,2 TAKE.csv ...
Needs python3-numpy and python3-scipy (deploy/install-bench-deps.sh installs them).
"""
import argparse
import csv
import fnmatch
import os
import subprocess
import sys
import tempfile

import numpy as np
from scipy import linalg


def read_livelink(path):
    """(names, frames x channels) of a CSV the CLI wrote: Live Link's (Timecode,
    BlendshapeCount, then the channels) or its own (the channels)."""
    with open(path) as f:
        rows = list(csv.reader(f))
    skip = 2 if rows[0][0] == "Timecode" else 0
    head = rows[0][skip:]
    data = np.array([[float(v) for v in r[skip:]] for r in rows[1:] if len(r) == len(rows[0])])
    return head, data


def basis(pool, k=12):
    """Standardisation and PCA of the pooled takes' channels (the data's space)."""
    mu, sd = pool.mean(0), pool.std(0) + 1e-6
    z = (pool - mu) / sd
    _, _, vt = np.linalg.svd(z - z.mean(0), full_matrices=False)
    return mu, sd, vt[:min(k, vt.shape[0])].T


def fd5(gen, ref, space):
    """FD over 5-frame windows in `space` (basis())."""
    mu, sd, p = space
    r, g = ((ref - mu) / sd) @ p, ((gen - mu) / sd) @ p

    def windows(x):
        n = x.shape[0] - 4
        return np.stack([x[i:i + n] for i in range(5)], axis=1).reshape(n, -1)

    a, b = windows(g), windows(r)
    m1, m2 = a.mean(0), b.mean(0)
    c1, c2 = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
    cs = linalg.sqrtm(c1 @ c2).real
    return float(((m1 - m2) ** 2).sum() + np.trace(c1 + c2 - 2 * cs))


def blinks_per_minute(x, fps=30.0):
    up = (x[1:] > 0.5) & (x[:-1] <= 0.5)
    return float(up.sum()) / (len(x) / fps / 60)


def run(cmd):
    r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if r.returncode != 0:
        sys.exit(f"failed ({r.returncode}): {' '.join(cmd)}\n{r.stdout}")
    return r.stdout


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cli", default="build/client/undriven")
    ap.add_argument("--server", default="127.0.0.1:50051")
    ap.add_argument("--model", default="face")
    ap.add_argument("--channels", default="JawOpen,Mouth*")
    ap.add_argument("--seeds", default="1,2")
    ap.add_argument("--extra", default="", help="more flags for both streams, e.g. --mode=random")
    ap.add_argument("--format", default="livelink", help="livelink (faces) or csv (bodies)")
    ap.add_argument("--p99_takes", nargs="*", default=[],
                    help="takes whose frame-to-frame change sets the normal p99 (the training "
                         "data's); default: the measured takes")
    ap.add_argument("takes", nargs="+")
    a = ap.parse_args()
    tmp = tempfile.mkdtemp()
    extra = a.extra.split() if a.extra else []
    rows = []
    globs = [g.strip() for g in a.channels.split(",") if g.strip()]

    def as_followed(take, out):
        run([a.cli, "follow", f"--server={a.server}", f"--model={a.model}", "--unpaced",
             f"--file={take}", f"--channels={a.channels}", f"--write_take={out}",
             f"--format={a.format}", "--seconds=0.1", f"--out={out}.x"])
        return read_livelink(out)

    # The normal frame-to-frame p99 of each channel, over the p99 takes pooled.
    diffs, pool = [], []
    for i, take in enumerate(a.p99_takes or a.takes):
        pnames, x = as_followed(take, os.path.join(tmp, f"p99_{i}.csv"))
        diffs.append(np.abs(np.diff(x, axis=0)))
        pool.append(x)
    p99_all = np.percentile(np.concatenate(diffs), 99, axis=0)
    pool = np.concatenate(pool)
    spaces = {}
    for take in a.takes:
        for seed in [int(s) for s in a.seeds.split(",")]:
            base = [a.cli, f"--server={a.server}", f"--model={a.model}", "--unpaced",
                    f"--seed={seed}", f"--format={a.format}"] + extra
            fol, fre = os.path.join(tmp, "follow.csv"), os.path.join(tmp, "free.csv")
            ref_path = os.path.join(tmp, "take.csv")
            # The take as followed (the model's channels at its rate), then a second past its end.
            run(base[:1] + ["follow", f"--file={take}", f"--channels={a.channels}",
                            f"--write_take={ref_path}", "--seconds=0.1", f"--out={fol}"] + base[1:])
            names, ref = read_livelink(ref_path)
            secs = ref.shape[0] / 30.0 + 1.0
            run(base[:1] + ["follow", f"--file={take}", f"--channels={a.channels}",
                            f"--seconds={secs}", f"--out={fol}"] + base[1:])
            run(base[:1] + ["stream", f"--seconds={secs}", f"--out={fre}"] + base[1:])
            gnames, g = read_livelink(fol)
            _, f = read_livelink(fre)
            idx = [gnames.index(n) for n in gnames if any(fnmatch.fnmatch(n, p) for p in globs)]
            rest = [i for i in range(len(gnames)) if i not in idx]
            tidx = [names.index(gnames[i]) for i in range(len(gnames))]
            refm = ref[:, tidx]
            T = refm.shape[0]
            gd, rd = g[:T, idx], refm[:, idx]
            err = np.abs(gd - rd).max(1)
            caught = int(np.argmax(err < 2e-5)) if (err < 2e-5).any() else T
            exact = float(np.abs(gd[caught:] - rd[caught:]).max()) if caught < T else float("nan")
            p99 = np.maximum(p99_all[[pnames.index(gnames[i]) for i in idx]], 1e-3)
            # The jumps, as a channel's change a frame over its p99 in the data: while a driven
            # channel catches up (not yet at its driven value), and in the second after the take
            # (held, then generated again; beside free generation's own over the same frames).
            dg = np.abs(np.diff(g[:, idx], axis=0)) / p99
            behind = np.abs(g[1:T, idx] - rd[1:]) > 2e-5
            start = float(dg[:T - 1][behind].max()) if behind.any() else 0.0
            end = float(dg[T - 1:].max())
            end_free = float((np.abs(np.diff(f[:, idx], axis=0)) / p99)[T - 1:].max())
            cols = [pnames.index(n) for n in gnames]
            for key, sub in (("rest", rest), ("all", list(range(len(gnames))))):
                if key not in spaces:
                    spaces[key] = basis(pool[:, [cols[i] for i in sub]])
            over = f[:T].copy()
            over[:, idx] = rd
            head = [gnames.index(h) for h in ("HeadYaw", "HeadPitch", "HeadRoll") if h in gnames]
            blink = gnames.index("EyeBlinkLeft") if "EyeBlinkLeft" in gnames else None
            rows.append(dict(
                take=os.path.basename(take), seed=seed, frames=T, caught=caught, exact=exact,
                start=start, end=end, end_free=end_free,
                fd_rest_follow=fd5(g[:T, rest], refm[:, rest], spaces["rest"]),
                fd_rest_free=fd5(f[:T, rest], refm[:, rest], spaces["rest"]),
                fd_all_follow=fd5(g[:T], refm, spaces["all"]),
                fd_all_overlay=fd5(over, refm, spaces["all"]),
                fd_all_free=fd5(f[:T], refm, spaces["all"]),
                blinks_take=blinks_per_minute(refm[:, blink]) if blink is not None else float("nan"),
                blinks_follow=blinks_per_minute(g[:T, blink]) if blink is not None else float("nan"),
                blinks_free=blinks_per_minute(f[:T, blink]) if blink is not None else float("nan"),
                head_take=float(refm[:, head].std(0).mean()) if head else float("nan"),
                head_follow=float(g[:T, head].std(0).mean()) if head else float("nan"),
                head_free=float(f[:T, head].std(0).mean()) if head else float("nan")))
            r = rows[-1]
            print(f"{r['take']} seed {seed}: {T} frames; exact after {caught} frames, max error "
                  f"{exact:.2g}; jumps / p99 catching up {start:.2f}, after the take {end:.2f} (free "
                  f"{end_free:.2f}); FD-5 not driven "
                  f"follow {r['fd_rest_follow']:.2f} free=overlay {r['fd_rest_free']:.2f}; all "
                  f"follow {r['fd_all_follow']:.2f} overlay {r['fd_all_overlay']:.2f} free "
                  f"{r['fd_all_free']:.2f}; blinks/min take {r['blinks_take']:.1f} follow "
                  f"{r['blinks_follow']:.1f} free {r['blinks_free']:.1f}; head std take "
                  f"{r['head_take']:.3f} follow {r['head_follow']:.3f} free {r['head_free']:.3f}",
                  flush=True)
    def mean(k):
        return sum(r[k] for r in rows) / len(rows)
    print(f"mean over {len(rows)}: FD-5 not driven follow {mean('fd_rest_follow'):.2f} vs "
          f"free=overlay {mean('fd_rest_free'):.2f} ({mean('fd_rest_follow') / mean('fd_rest_free'):.2f}x); "
          f"all channels follow {mean('fd_all_follow'):.2f} overlay {mean('fd_all_overlay'):.2f} "
          f"({mean('fd_all_follow') / mean('fd_all_overlay'):.2f}x) free {mean('fd_all_free'):.2f}; "
          f"caught up after {mean('caught'):.1f} frames; worst jump catching up "
          f"{max(r['start'] for r in rows):.2f}x p99, after the take {max(r['end'] for r in rows):.2f}x "
          f"(free generation there: {max(r['end_free'] for r in rows):.2f}x)")


if __name__ == "__main__":
    main()
