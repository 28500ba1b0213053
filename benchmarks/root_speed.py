#!/usr/bin/env python3
"""Mean and net (over 1-s windows) planar root speed of streamed body CSVs
(`undriven stream --model=body --format=csv`): python3 benchmarks/root_speed.py A.csv ..."""
import csv, math, sys
# mean and net (1-s windows) planar root speed of a streamed body CSV
for path in sys.argv[1:]:
    rows = list(csv.reader(open(path)))
    head = rows[0]
    def col(name):
        return head.index(name)
    names = [h for h in head]
    ix = [i for i, h in enumerate(head) if h.endswith("root_vel_x") or h == "root_vel_x"]
    iz = [i for i, h in enumerate(head) if h.endswith("root_vel_z") or h == "root_vel_z"]
    iy = [i for i, h in enumerate(head) if h.endswith("root_yaw_rate") or h == "root_yaw_rate"]
    if not ix:
        print(head[:8]); sys.exit(1)
    vx = [float(r[ix[0]]) for r in rows[1:]]; vz = [float(r[iz[0]]) for r in rows[1:]]; yr = [float(r[iy[0]]) for r in rows[1:]]
    fps = 30.0
    mean = sum(math.hypot(a, b) for a, b in zip(vx, vz)) / len(vx)
    nets = []
    for t0 in range(30, len(vx) - 30 + 1, 30):
        px = pz = yaw = 0.0
        for t in range(t0, t0 + 30):
            c, s = math.cos(yaw), math.sin(yaw)
            px += (c * vx[t] + s * vz[t]) / fps; pz += (-s * vx[t] + c * vz[t]) / fps; yaw += yr[t] / fps
        nets.append(math.hypot(px, pz))
    print(f"{path}: {len(vx)} frames, mean speed {mean:.1f} cm/s, net per 1-s window {sum(nets)/len(nets):.1f} cm/s ({', '.join(f'{n:.0f}' for n in nets)})")
