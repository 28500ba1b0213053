#!/usr/bin/env python3
"""Markdown tables for RESULTS.md from benchmarks/results/ (written by
run_all.sh): the policy step against its floors, the load sweep with the ratio
to the bare floor, and hot reload under load.

usage: results_tables.py benchmarks/results
"""
import json
import os
import re
import sys

out = sys.argv[1]


def kv(line):
    return dict(re.findall(r"(\w+)=([^\s]+)", line))


def policy_tables():
    bench = json.load(open(os.path.join(out, "policy_benchmark.json")))
    rows = {}
    for b in bench["benchmarks"]:
        name = b["name"]
        if name.startswith("BM_FmaPeak/"):
            print(f"- FMA peak, {name.split('/')[1]}: {b['GFLOP/s'] / 1e9 if b['GFLOP/s'] > 1e6 else b['GFLOP/s']:.1f} GFLOP/s")
        elif name.startswith("BM_WeightRead/"):
            print(f"- weight read, {name.split('/')[1]}: {b['MB']:.2f} MB in {b['us/frame']:.2f} us "
                  f"({b['GB/s'] / 1e9 if b['GB/s'] > 1e6 else b['GB/s']:.0f} GB/s)")
        else:
            m = re.match(r"BM_(PolicyStep|Floor)/(\w+?)(?:_(eigen|avx512bf16|avx512))?/(\d+)$", name)
            if m:
                rows.setdefault(m.group(2), {}).setdefault(int(m.group(4)), {})[m.group(3) or "floor"] = b
    for kind, by_batch in rows.items():
        print(f"\n{kind}:\n")
        print("| batch | step, AVX-512 kernel us/frame | GFLOP/s | step, Eigen us/frame | Eigen GEMM floor us/frame "
              "| AVX-512 / Eigen step | step, AVX-512 bf16 weights us/frame (opt-in) |")
        print("|---|---|---|---|---|---|---|")
        for batch in sorted(by_batch):
            r = by_batch[batch]
            a, e, f, h = r.get("avx512"), r.get("eigen"), r.get("floor"), r.get("avx512bf16")
            g = lambda x, k: (x[k] / 1e9 if x and x[k] > 1e6 else x[k]) if x else float("nan")
            print(f"| {batch} | {a['us/frame'] if a else float('nan'):.2f} | {g(a, 'GFLOP/s'):.0f} | "
                  f"{e['us/frame']:.2f} | {f['us/frame']:.2f} | "
                  f"{(e['us/frame'] / a['us/frame']) if a else float('nan'):.2f}x | "
                  f"{h['us/frame'] if h else float('nan'):.2f} |")


def load_table():
    rows = [kv(l) for l in open(os.path.join(out, "load_sweep.txt")) if "sessions=" in l]
    bare = {(r["sessions"], r.get("frames_per_message", "1")): r for r in rows if r["server"] == "bare"}
    print("\n| frames/msg | sessions | server | frames / expected | gaps | p50 ms | p99 ms | max ms "
          "| server CPU us/frame | ratio to floor |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        fpm = r.get("frames_per_message", "1")
        share = 100.0 * float(r["frames"]) / max(1.0, float(r["expected"]))
        ratio = ""
        b = bare.get((r["sessions"], fpm))
        cpu = float(r["server_cpu_us_per_frame"])
        if r["server"] == "undriven" and b and float(b["server_cpu_us_per_frame"]) > 0 and r.get("mode") == "random":
            ratio = f"{cpu / float(b['server_cpu_us_per_frame']):.2f}"
        valid = 95.0 <= share <= 103.0 and cpu > 0
        note = "" if valid or r["server"] != "bare" else " (invalid)"
        mode = "" if r.get("mode") == "random" else f" ({r.get('mode')} mode)"
        print(f"| {fpm} | {r['sessions']}{mode} | {r['server']}{note} | {share:.1f} % | {r['gaps']} | {r['p50']} | "
              f"{r['p99']} | {r['max']} | {cpu:.1f} | {ratio} |")


def reload_table():
    path = os.path.join(out, "reload.txt")
    if not os.path.exists(path):
        return
    print("\n| sessions | frames/msg | reload every 5 s | reloads done / failed | gaps | p50 ms | p99 ms | max ms |")
    print("|---|---|---|---|---|---|---|---|")
    for line in open(path):
        r = kv(line)
        if "sessions" in r:
            every = "yes" if line.startswith("reloads=every") else "no"
            print(f"| {r['sessions']} | {r.get('frames_per_message', '1')} | {every} | "
                  f"{line.split('reloads=')[-1].split()[0]} / {r['reload_failures']} "
                  f"| {r['gaps']} | {r['p50']} | {r['p99']} | {r['max']} |")


policy_tables()
load_table()
reload_table()
