#!/usr/bin/env python3
"""benchmarks/results/crowd_sweep.txt (benchmarks/crowd_sweep.sh) as a
gnuplot PNG, crowd_sweep.png: characters in one crowd at 30 fps against p99
lateness and server CPU per character frame, with the single-session
baseline point and the engine's own floor of the same run.

usage: plot_crowds.py RESULTS_DIR [NAME]
  NAME: the sweep's file stem (default crowd_sweep: NAME.txt -> NAME.png)
"""
import os
import re
import subprocess
import sys

out = sys.argv[1]
name = sys.argv[2] if len(sys.argv) > 2 else "crowd_sweep"
crowd, eigen, single, floor = [], [], [], []
ranked = {}  # (window_rank, hidden_rank, weights) -> rows
machine = "this 2-core machine"
for line in open(os.path.join(out, name + ".txt")):
    m = re.match(r"# \S+Z (.*), (\d+) cores", line)
    if m:
        machine = m.group(1) + ", " + m.group(2) + " cores"
    if line.startswith("# BM_CrowdTick/face/10000/2/real_time_mean"):
        floor.append(float(re.search(r"us/frame=([\d.]+)", line).group(1)))
        continue
    kv = dict(re.findall(r"(\w+)=([^\s]+)", line))
    if kv.get("server") != "undriven":
        continue
    row = (int(kv["sessions"]), float(kv["p99"]), float(kv["server_cpu_us_per_frame"]),
           float(kv["frames"]) / float(kv["expected"]) * 100)
    if "single_sessions" in line:
        single.append(row)
    elif kv.get("crowds") == "1" and kv.get("quantize") == "0":
        # kernel=auto (or no kernel key: older runs) is the serving kernel;
        # window_rank / hidden_rank > 0 (LOW_RANKS) or weights other than
        # fp32 (WEIGHTS): one series per rank pair and precision.
        pair = (kv.get("window_rank", "0"), kv.get("hidden_rank", "0"), kv.get("weights", "fp32"))
        if pair != ("0", "0", "fp32"):
            ranked.setdefault(pair, []).append(row)
        else:
            (eigen if kv.get("kernel") == "eigen" else crowd).append(row)
crowd.sort()
eigen.sort()
for rows in ranked.values():
    rows.sort()
dat = os.path.join(out, name + ".dat")
with open(dat, "w") as f:
    # Every block gets a row (NaN where a series was not run): gnuplot's
    # `index` does not count an empty block, and would shift the rest.
    none = [(0, "NaN", "NaN", "NaN")]
    f.write("# characters p99_ms cpu_us delivered_pct (one crowd)\n")
    for r in crowd or none:
        f.write(" ".join(str(x) for x in r) + "\n")
    f.write("\n\n# single sessions\n")
    for r in single or none:
        f.write(" ".join(str(x) for x in r) + "\n")
    f.write("\n\n# one crowd, --kernel=eigen\n")
    for r in eigen or none:
        f.write(" ".join(str(x) for x in r) + "\n")
    for pair, rows in sorted(ranked.items()):
        f.write(f"\n\n# one crowd, --window_rank={pair[0]} --hidden_rank={pair[1]} "
                f"--weights={pair[2]}\n")
        for r in rows:
            f.write(" ".join(str(x) for x in r) + "\n")
floor_line = f"{floor[0]}" if floor else "NaN"
# The Eigen-kernel series only where the sweep ran it (KERNELS="auto eigen").
eigen_p99 = (f"     '{dat}' index 2 using 1:($2 < 0.1 ? 0.1 : $2) with linespoints pt 6 "
             "title 'one crowd, Eigen kernel', \\\n") if eigen else ""
eigen_cpu = (f"     '{dat}' index 2 using 1:3 with linespoints pt 6 "
             "title 'one crowd, Eigen kernel', \\\n") if eigen else ""


def series_title(p):
    rank = "" if p[:2] == ("0", "0") else f"low rank {p[0]}/{p[1]}"
    weights = "" if p[2] == "fp32" else p[2]
    return "one crowd, " + ", ".join(x for x in (weights, rank) if x)


ranked_p99 = "".join(
    f"     '{dat}' index {3 + i} using 1:($2 < 0.1 ? 0.1 : $2) with linespoints pt {9 + 2 * i} "
    f"title '{series_title(p)}', \\\n" for i, p in enumerate(sorted(ranked)))
ranked_cpu = "".join(
    f"     '{dat}' index {3 + i} using 1:3 with linespoints pt {9 + 2 * i} "
    f"title '{series_title(p)}', \\\n" for i, p in enumerate(sorted(ranked)))
script = f"""
set terminal pngcairo size 1000,420 font ',10'
set output '{os.path.join(out, name + '.png')}'
set multiplot layout 1,2 title 'Face characters at 30 fps, {machine} (load generator beside the server)'
set xlabel 'characters'
set ylabel 'p99 lateness, ms (log)'
set logscale y
set yrange [0.1:10000]
set key top left
set grid
plot '{dat}' index 0 using 1:($2 < 0.1 ? 0.1 : $2) with linespoints pt 7 title 'one crowd', \\
     '{dat}' index 1 using 1:($2 < 0.1 ? 0.1 : $2) with points pt 5 ps 1.5 title 'single sessions', \\
{eigen_p99}{ranked_p99}     20 with lines dt 2 title '20 ms target'
unset logscale y
set yrange [0:32]
set ylabel 'server CPU per character frame, us'
plot '{dat}' index 0 using 1:3 with linespoints pt 7 title 'one crowd', \\
     '{dat}' index 1 using 1:3 with points pt 5 ps 1.5 title 'single sessions', \\
{eigen_cpu}{ranked_cpu}     {floor_line} with lines dt 2 title 'engine alone (2 threads, wall)'
unset multiplot
"""
subprocess.run(["gnuplot"], input=script, text=True, check=True)
print(os.path.join(out, name + ".png"))
