#!/usr/bin/env python3
"""Drives a face with a token script on one bidirectional stream and prints each frame's token.

usage: PYTHONPATH=client/python python3 client/python/examples/drive.py [host:port]
"""
import sys

import undriven

target = sys.argv[1] if len(sys.argv) > 1 else "127.0.0.1:50051"
script = [(3, 30), (12, 30), (40, 30)]  # (token, frames): one second each at 30 fps
with undriven.Client(target) as c:
    for f in c.drive(script, model="face"):
        print(f"#{f.sequence:<5} t={f.time:6.3f}s token {f.token:3d}")
