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
with open(os.path.join(out, "load.dat"), "w") as f:
    f.write("sessions undriven_p99 bare_p99 undriven_cpu bare_cpu\n")
    by_n = {}
    for r in rows:
        if r.get("mode") != "random":
            continue
        by_n.setdefault(int(r["sessions"]), {})[r["server"]] = r
    for n in sorted(by_n):
        u, b = by_n[n].get("undriven", {}), by_n[n].get("bare", {})
        f.write(f"{n} {u.get('p99', 'NaN')} {b.get('p99', 'NaN')} {u.get('server_cpu_us_per_frame', 'NaN')} "
                f"{b.get('server_cpu_us_per_frame', 'NaN')}\n")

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
set terminal pngcairo size 900,450
set grid
set key left top
set output '{out}/load_p99.png'
set title 'p99 frame lateness vs concurrent 30 fps sessions (2 cores, client and server together)'
set xlabel 'sessions'; set ylabel 'p99 lateness (ms)'; set logscale y
plot '{out}/load.dat' using 1:2 with linespoints title 'undriven-server', '' using 1:3 with linespoints title 'bare gRPC floor', 20 with lines dt 2 title '20 ms target'
set output '{out}/load_cpu.png'
set title 'Server CPU per delivered frame'
unset logscale y; set ylabel 'CPU us / frame'
plot '{out}/load.dat' using 1:4 with linespoints title 'undriven-server', '' using 1:5 with linespoints title 'bare gRPC floor'
set output '{out}/batch_cost.png'
set title 'Policy step cost per frame vs batch (one core)'
set xlabel 'batch'; set ylabel 'us / frame'; set logscale xy
plot for [i=2:{len(names) + 1}] '{out}/batch.dat' using 1:i with linespoints title columnhead(i)
"""
subprocess.run(["gnuplot"], input=gp, text=True, check=True)
print("plots:", ", ".join(f"{out}/{p}" for p in ("load_p99.png", "load_cpu.png", "batch_cost.png")))
