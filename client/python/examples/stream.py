#!/usr/bin/env python3
"""Two seconds of the default model's motion, printed: the three largest channels per frame.
The session resumes on another replica if its own goes away behind a proxy
(deploy/local-cluster.sh, deploy/nginx): the frames go on without a gap.

usage: PYTHONPATH=client/python python3 client/python/examples/stream.py [host:port] [model] [seconds]
"""
import sys

import undriven

target = sys.argv[1] if len(sys.argv) > 1 else "127.0.0.1:50051"
model = sys.argv[2] if len(sys.argv) > 2 else ""
seconds = float(sys.argv[3]) if len(sys.argv) > 3 else 2.0
with undriven.Client(target) as c:
    info = c.info(model)
    names = list(info.feature_names)
    print(f"{info.name} v{info.version}: {info.kind}, {info.dim} features, "
          f"default tokens {info.default_token_source}, AR token lengths "
          f"{info.default_ar_segments}")
    def resumed(e):
        print(f"-- session {e.old_session[:8]}... broke ({e.cause}); resumed as "
              f"{e.new_session[:8]}... at frame {e.next_sequence} after "
              f"{e.without_frames * 1000:.0f} ms without frames")
    for f in c.stream(model=model, seconds=seconds, resume=True, on_resume=resumed):
        top = sorted(range(len(names)), key=lambda i: -f.values[i])[:3]
        print(f"#{f.sequence:<5} t={f.time:6.3f}s token {f.token:3d} | " +
              " ".join(f"{names[i]}={f.values[i]:.3f}" for i in top))
