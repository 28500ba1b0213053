#!/usr/bin/env python3
"""Two seconds of the default model's motion, printed: the three largest channels per frame.

usage: PYTHONPATH=client/python python3 client/python/examples/stream.py [host:port] [model]
"""
import sys

import undriven

target = sys.argv[1] if len(sys.argv) > 1 else "127.0.0.1:50051"
model = sys.argv[2] if len(sys.argv) > 2 else ""
with undriven.Client(target) as c:
    info = c.info(model)
    names = list(info.feature_names)
    print(f"{info.name} v{info.version}: {info.kind}, {info.dim} features, "
          f"default tokens {info.default_token_source}")
    for f in c.stream(model=model, seconds=2):
        top = sorted(range(len(names)), key=lambda i: -f.values[i])[:3]
        print(f"#{f.sequence:<5} t={f.time:6.3f}s token {f.token:3d} | " +
              " ".join(f"{names[i]}={f.values[i]:.3f}" for i in top))
