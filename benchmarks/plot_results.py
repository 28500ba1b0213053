#!/usr/bin/env python3
"""Turns benchmarks/results/*.txt|json into gnuplot PNGs:
load_p99.png (sessions vs p99 lateness), load_cpu.png (sessions vs server
CPU per frame, Undriven and the bare floor), batch_cost.png (batch vs
us/frame for the policy step and its floor)."""
import json
import os
import re
import subprocess
import sys

out = sys.argv[1]


def parse_load(path):
    rows = []
    for line in open(path):
        kv = dict(re.findall(r"(\w+)=([^\s]+)", line))
        if "sessions" in kv:
            rows.append(kv)
    return rows


rows = parse_load(os.path.join(out, "load_sweep.txt"))
SERIES = [("undriven", "1"), ("bare", "1"), ("undriven", "2"), ("bare", "2")]
with open(os.path.join(out, "load.dat"), "w") as f:
    f.write("sessions " + " ".join(f"{s}_fpm{m}_p99" for s, m in SERIES) + " "
            + " ".join(f"{s}_fpm{m}_cpu" for s, m in SERIES) + "\n")
    by_n = {}
    for r in rows:
        if r.get("mode") != "random":
            continue
        by_n.setdefault(int(r["sessions"]), {})[(r["server"], r.get("frames_per_message", "1"))] = r
    for n in sorted(by_n):
        cells = [by_n[n].get(k, {}).get("p99", "NaN") for k in SERIES]
        cells += [by_n[n].get(k, {}).get("server_cpu_us_per_frame", "NaN") for k in SERIES]
        f.write(f"{n} " + " ".join(cells) + "\n")

bench = json.load(open(os.path.join(out, "policy_benchmark.json")))
series = {}
for b in bench["benchmarks"]:
    m = re.match(r"BM_(\w+)/(\w+)/(\d+)", b["name"])
    if m and "us/frame" in b:
        series.setdefault(f"{m.group(1)}_{m.group(2)}", {})[int(m.group(3))] = b["us/frame"]
names = sorted(series)
with open(os.path.join(out, "batch.dat"), "w") as f:
    f.write("batch " + " ".join(names) + "\n")
    for batch in sorted({k for s in series.values() for k in s}):
        f.write(f"{batch} " + " ".join(str(series[n].get(batch, "NaN")) for n in names) + "\n")

gp = f"""
set terminal pngcairo size 900,450 noenhanced
set grid
set key left top
set output '{out}/load_p99.png'
set title 'p99 frame lateness vs concurrent 30 fps sessions (2 cores, client and server together)'
set xlabel 'sessions'; set ylabel 'p99 lateness (ms)'; set logscale y
plot '{out}/load.dat' using 1:2 with linespoints title 'undriven-server, 1 frame/msg', \
     '' using 1:3 with linespoints title 'bare gRPC floor, 1 frame/msg', \
     '' using 1:4 with linespoints title 'undriven-server, 2 frames/msg', \
     '' using 1:5 with linespoints title 'bare gRPC floor, 2 frames/msg', \
     20 with lines dt 2 title '20 ms target'
set output '{out}/load_cpu.png'
set title 'Server CPU per delivered frame'
unset logscale y; set ylabel 'CPU us / frame'
plot '{out}/load.dat' using 1:6 with linespoints title 'undriven-server, 1 frame/msg', \
     '' using 1:7 with linespoints title 'bare gRPC floor, 1 frame/msg', \
     '' using 1:8 with linespoints title 'undriven-server, 2 frames/msg', \
     '' using 1:9 with linespoints title 'bare gRPC floor, 2 frames/msg'
set output '{out}/batch_cost.png'
set title 'Policy step cost per frame vs batch (one core)'
set xlabel 'batch'; set ylabel 'us / frame'; set logscale xy
plot for [i=2:{len(names) + 1}] '{out}/batch.dat' using 1:i with linespoints title columnhead(i)
"""
subprocess.run(["gnuplot"], input=gp, text=True, check=True)
print("plots:", ", ".join(f"{out}/{p}" for p in ("load_p99.png", "load_cpu.png", "batch_cost.png")))
