#!/usr/bin/env python3
"""Latency of a driven channel (issue 37): a paced face session, a "now" sample of JawOpen
within one catch-up step of its current value pushed 8 times; how many frames after the newest
frame received at the push the value first streams, and the milliseconds until it arrives.
usage: /usr/bin/python3 benchmarks/drive_latency.py HOST:PORT (a server on the shipped face)"""
import os, sys, time, threading
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "client", "python"))
import undriven
c = undriven.Client(sys.argv[1])
s = c.create(model="face", seed=3)
names = list(s.header.feature_names); jaw = names.index("JawOpen")
frames = []
def read():
    for f in c.subscribe(s.session_id, frames=150):
        frames.append((time.monotonic(), f.sequence, f.values[jaw]))
t = threading.Thread(target=read); t.start()
lat = []
time.sleep(1.0)
for k in range(8):
    # a value within one catch-up step of the current jaw: exact at once
    cur = frames[-1][2]; seq_at = frames[-1][1]; v = cur + 0.004 * (1 if k % 2 else -1)
    t_push = time.monotonic()
    c.drive_channels(s.session_id, ["JawOpen"], [[v]], hold_seconds=0.05)
    while True:
        hit = [f for f in frames if f[1] > seq_at and abs(f[2] - v) < 1e-6]
        if hit or time.monotonic() - t_push > 1: break
        time.sleep(0.002)
    if hit:
        lat.append((hit[0][1] - seq_at, (hit[0][0] - t_push) * 1000))
    time.sleep(0.4)
t.join()
print("latency (frames after the newest frame received at the push, ms from the push to receiving it):", lat)
print("median frames %.1f, median ms %.1f" % (sorted(x[0] for x in lat)[len(lat)//2], sorted(x[1] for x in lat)[len(lat)//2]))
