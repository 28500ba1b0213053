#!/usr/bin/env python3
"""The Python client's resume: a stream through nginx (deploy/local-cluster.sh,
2 replicas) whose replica is SIGKILLed goes on with consecutive sequence
numbers and continuous time codes, and reports the resume.

usage: failover_test.py REPO_ROOT SERVER_BIN MODELS_DIR
"""
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request

ROOT, SERVER, MODELS = sys.argv[1:4]
sys.path.insert(0, os.path.join(ROOT, "client", "python"))
try:
    import undriven
except ImportError as e:
    print(f"SKIP: {e} (install python3-grpcio python3-protobuf)")
    sys.exit(77)
if shutil.which("nginx") is None and not os.path.exists("/usr/sbin/nginx"):
    print("SKIP: nginx is not installed (deploy/install-deps.sh installs nginx-core)")
    sys.exit(77)


def free_base():
    for base in range(31000 + os.getpid() % 500 * 20, 60000, 137):
        ok = True
        for p in (base, base + 1, base + 2, base + 101, base + 102):
            s = socket.socket()
            try:
                s.bind(("127.0.0.1", p))
            except OSError:
                ok = False
            s.close()
        if ok:
            return base
    raise RuntimeError("no free ports")


def sessions_on(port):
    text = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=2).read().decode()
    return sum(int(float(l.rsplit(" ", 1)[1])) for l in text.splitlines()
               if l.startswith("undriven_sessions_active{"))


def main():
    base = free_base()
    d = tempfile.mkdtemp(prefix="undriven-pyfailover-")
    env = dict(os.environ, UNDRIVEN_CLUSTER_DIR=d, UNDRIVEN_CLUSTER_PORT=str(base),
               UNDRIVEN_SERVER=SERVER, UNDRIVEN_MODELS=MODELS, UNDRIVEN_MODEL_NAMES="face")
    cluster = os.path.join(ROOT, "deploy", "local-cluster.sh")
    up = subprocess.run([cluster, "up", "2"], env=env, capture_output=True, text=True)
    assert up.returncode == 0, up.stdout + up.stderr
    try:
        events = []
        client = undriven.Client(f"127.0.0.1:{base}")
        frames = []
        killed = None
        for f in client.stream(frames=150, model="face", mode="random", seed=3, resume=True,
                               on_resume=events.append):
            frames.append(f)
            if len(frames) == 60:
                on = {i: sessions_on(base + 100 + i) for i in (1, 2)}
                killed = max(on, key=on.get)
                assert on[killed] == 1, on
                with open(os.path.join(d, f"replica-{killed}.pid")) as p:
                    os.kill(int(p.read()), signal.SIGKILL)
        client.close()
        seqs = [f.sequence for f in frames]
        assert seqs == list(range(150)), seqs[:5]
        times = [f.time for f in frames]
        steps = [b - a for a, b in zip(times, times[1:])]
        assert all(abs(s - 1 / 30) < 1e-6 for s in steps), [s for s in steps if abs(s - 1 / 30) > 1e-6]
        assert len(events) == 1, events
        e = events[0]
        assert e.next_sequence >= 60 and e.new_session != e.old_session, e
        assert e.without_frames < 5, e
        print(f"ok: replica {killed} killed after 60 frames; resumed as {e.new_session[:8]}… at "
              f"frame {e.next_sequence} after {e.without_frames * 1000:.0f} ms without frames "
              f"({e.attempts} attempt(s); {e.cause}); 150 consecutive frames, time codes 1/30 s apart")
    finally:
        subprocess.run([cluster, "down"], env=env, capture_output=True)
        shutil.rmtree(d, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
