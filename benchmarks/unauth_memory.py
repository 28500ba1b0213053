#!/usr/bin/env python3
"""Server memory under large requests sent without a key (RESULTS §4.5).

Starts undriven-server (plaintext, with an API keys file) on the shipped face,
sends CALLS concurrent PushTokens of SEGMENTS segments (~6 bytes each) with no
key, and reads the server's peak and resident memory (VmHWM, VmRSS) before and
after. Run it on two server binaries in one go to compare them:

  /usr/bin/python3 benchmarks/unauth_memory.py build/server/undriven-server [OTHER_SERVER ...]

Env: CALLS (200), SEGMENTS (650000), MODELS (models), FLAGS (more server flags,
e.g. "--memory_quota_mb=64").
"""
import concurrent.futures
import os
import socket
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "client", "python"))
import grpc  # noqa: E402
from undriven.v1 import motion_pb2, motion_pb2_grpc  # noqa: E402

CALLS = int(os.environ.get("CALLS", "200"))
SEGMENTS = int(os.environ.get("SEGMENTS", "650000"))
MODELS = os.environ.get("MODELS", os.path.join(HERE, "..", "models"))


def mem_kb(pid):
    out = {}
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(("VmHWM:", "VmRSS:")):
                k, v = line.split(":")
                out[k] = int(v.split()[0])
    return out


def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def run(server):
    tmp = tempfile.mkdtemp()
    keys = os.path.join(tmp, "keys")
    with open(keys, "w") as f:
        f.write("alice:" + "s" * 32 + "\n")
    port = free_port()
    proc = subprocess.Popen([server, f"--model_root={MODELS}", "--models=face", "--host=127.0.0.1",
                             f"--port={port}", f"--api_keys_file={keys}"]
                            + os.environ.get("FLAGS", "").split(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        ch = grpc.insecure_channel(f"127.0.0.1:{port}",
                                   options=[("grpc.max_send_message_length", 64 << 20)])
        grpc.channel_ready_future(ch).result(timeout=30)
        time.sleep(1)
        before = mem_kb(proc.pid)
        stub = motion_pb2_grpc.MotionServiceStub(ch)
        req = motion_pb2.PushTokensRequest(
            session_id="a" * 32,
            segments=[motion_pb2.TokenSegment(token=1, frames=1)] * SEGMENTS)
        size = req.ByteSize()
        codes = {}

        def one(_):
            try:
                stub.PushTokens(req, timeout=60)
                return "OK"
            except grpc.RpcError as e:
                return e.code().name

        t0 = time.time()
        with concurrent.futures.ThreadPoolExecutor(CALLS) as ex:
            for c in ex.map(one, range(CALLS)):
                codes[c] = codes.get(c, 0) + 1
        secs = time.time() - t0
        time.sleep(2)
        after = mem_kb(proc.pid)
        print(f"{server}: {CALLS} x PushTokens of {size / 1e6:.2f} MB without a key in {secs:.1f} s "
              f"-> {codes}; server RSS {before['VmRSS'] / 1024:.0f} MB before, peak "
              f"{after['VmHWM'] / 1024:.0f} MB, {after['VmRSS'] / 1024:.0f} MB after")
    finally:
        proc.terminate()
        proc.wait(timeout=30)


if __name__ == "__main__":
    for s in sys.argv[1:]:
        run(s)
