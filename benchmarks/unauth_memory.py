#!/usr/bin/env python3
"""Server memory under large requests sent without a key (RESULTS §4.5).

Starts undriven-server (plaintext, with an API keys file) on the shipped face,
sends CALLS concurrent PushTokens of SEGMENTS segments (~6 bytes each) with no
key, and reads the server's peak and resident memory (VmHWM, VmRSS) before and
after. Run it on two server binaries in one go to compare them:

  /usr/bin/python3 benchmarks/unauth_memory.py build/server/undriven-server [OTHER_SERVER ...]

Then times ENCODES (10) EncodeFrames of 3.6 MB with the key (what the receive
window costs a caller who has one).

Env: CALLS (200), SEGMENTS (650000), CONNS (connections, 1), METHOD (PushTokens), KEYED (1: with the key), MODELS (models), FLAGS (more server flags,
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
from undriven.v1 import motion_pb2  # noqa: E402

CALLS = int(os.environ.get("CALLS", "200"))
SEGMENTS = int(os.environ.get("SEGMENTS", "650000"))
CONNS = int(os.environ.get("CONNS", "1"))
ENCODES = int(os.environ.get("ENCODES", "10"))
# The method the bytes are sent to (a PushTokensRequest parses as any of
# them: its other fields are unknown ones).
METHOD = os.environ.get("METHOD", "PushTokens")
# KEYED=1: the calls carry the key (what --memory_quota_mb bounds).
KEYED = os.environ.get("KEYED", "") == "1"
MODELS = os.environ.get("MODELS", os.path.join(HERE, "..", "models"))


def mem_kb(pid):
    out = {}
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(("VmHWM:", "VmRSS:")):
                k, v = line.split(":")
                out[k] = int(v.split()[0])
    return out


def received_bytes(port):
    """TCP payload bytes the server's open connections on `port` have received (ss)."""
    out = subprocess.run(["ss", "-tinH", "state", "established", f"( sport = :{port} )"],
                         capture_output=True, text=True).stdout
    return sum(int(w.split(":")[1]) for w in out.split() if w.startswith("bytes_received:"))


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
        # CONNS connections (a channel each; "grpc.use_local_subchannel_pool"
        # keeps them from sharing one), the calls spread over them.
        chans = [grpc.insecure_channel(f"127.0.0.1:{port}",
                                       options=[("grpc.max_send_message_length", 64 << 20),
                                                ("grpc.use_local_subchannel_pool", 1)])
                 for _ in range(CONNS)]
        for ch in chans:
            grpc.channel_ready_future(ch).result(timeout=30)
        time.sleep(1)
        before = mem_kb(proc.pid)
        read_before = received_bytes(port)
        # Serialised once: the calls go out as fast as the transport takes them.
        req = motion_pb2.PushTokensRequest(
            session_id="a" * 32,
            segments=[motion_pb2.TokenSegment(token=1, frames=1)] * SEGMENTS).SerializeToString()
        size = len(req)
        pushes = [ch.unary_unary(f"/undriven.v1.MotionService/{METHOD}",
                                 request_serializer=lambda b: b, response_deserializer=lambda b: b)
                  for ch in chans]
        codes = {}

        def one(i):
            try:
                pushes[i % CONNS](req, timeout=60,
                                  metadata=[("authorization", "Bearer " + "s" * 32)] if KEYED else None)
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
        read = received_bytes(port) - read_before
        # What the window costs a caller with a key: large requests it sends.
        info = chans[0].unary_unary("/undriven.v1.MotionService/GetModelInfo",
                                    request_serializer=motion_pb2.GetModelInfoRequest.SerializeToString,
                                    response_deserializer=motion_pb2.ModelInfo.FromString)
        key = [("authorization", "Bearer " + "s" * 32)]
        dim = info(motion_pb2.GetModelInfoRequest(), metadata=key, timeout=30).dim
        frames = (3_600_000 // 4) // dim
        enc_req = motion_pb2.EncodeFramesRequest(values=[0.1] * (frames * dim)).SerializeToString()
        encode = chans[0].unary_unary("/undriven.v1.MotionService/EncodeFrames",
                                      request_serializer=lambda b: b,
                                      response_deserializer=lambda b: b)
        encode(enc_req, metadata=key, timeout=60)  # warm
        t1 = time.time()
        for _ in range(ENCODES):
            encode(enc_req, metadata=key, timeout=60)
        enc_ms = (time.time() - t1) / ENCODES * 1e3
        print(f"{server}: {CALLS} x {METHOD} of {size / 1e6:.2f} MB {'with' if KEYED else 'without'} a key over {CONNS} "
              f"connection(s) in {secs:.1f} s "
              f"-> {codes}; server RSS {before['VmRSS'] / 1024:.0f} MB before, peak "
              f"{after['VmHWM'] / 1024:.0f} MB, {after['VmRSS'] / 1024:.0f} MB after; its connections "
              f"received {read / 1e6:.0f} MB of the {CALLS * size / 1e6:.0f} MB asked to send; with the key "
              f"an EncodeFrames of {len(enc_req) / 1e6:.2f} MB ({frames} frames) took {enc_ms:.1f} ms")
    finally:
        proc.terminate()
        proc.wait(timeout=30)


if __name__ == "__main__":
    for s in sys.argv[1:]:
        run(s)
