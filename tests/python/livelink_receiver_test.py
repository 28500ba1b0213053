#!/usr/bin/env python3
"""`undriven livelink` decoded by a receiver written from the protocol alone.

Receives on a loopback UDP port what the CLI sends for a shipped face
session and parses every datagram as Live Link Face packet version 6 (all
big-endian): u8 version, i32 length + device id, i32 length + subject,
i32 frame, f32 subframe, i32 fps numerator, i32 fps denominator, u8 count,
count x f32. Checks the bytes, the names, consecutive frame numbers, values
valid for ARKit (blendshapes in [0, 1]) and that frames come at the
session's rate, one datagram each.

usage: livelink_receiver_test.py SERVER_BIN CLI_BIN MODELS_DIR
"""
import os
import re
import socket
import struct
import subprocess
import sys
import time

from shipped_server import ShippedServer

SECONDS = 2.0


def decode(d):
    """One datagram -> dict; raises ValueError naming what is wrong."""
    o = 0

    def take(n):
        nonlocal o
        if o + n > len(d):
            raise ValueError(f"datagram ends at {len(d)} bytes, wanted {o + n}")
        b = d[o:o + n]
        o += n
        return b

    (version,) = struct.unpack("!B", take(1))
    (n,) = struct.unpack("!i", take(4))
    device = take(n).decode("utf-8")
    (n,) = struct.unpack("!i", take(4))
    subject = take(n).decode("utf-8")
    frame, subframe, num, den = struct.unpack("!ifii", take(16))
    (count,) = struct.unpack("!B", take(1))
    values = struct.unpack(f"!{count}f", take(4 * count))
    if o != len(d):
        raise ValueError(f"{len(d) - o} bytes after the values")
    return dict(version=version, device=device, subject=subject, frame=frame, subframe=subframe,
                num=num, den=den, values=values)


def main():
    server_bin, cli_bin, models = sys.argv[1:4]
    if not os.path.isdir(os.path.join(models, "face")):
        print(f"SKIP: no shipped face model under {models}")
        return 77
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.2)
    rx_port = rx.getsockname()[1]
    with ShippedServer(server_bin, models) as server:
        port = server.port
        cli = subprocess.Popen(
            [cli_bin, "livelink", f"--server=127.0.0.1:{port}", f"--to=127.0.0.1:{rx_port}",
             "--subject=TestSubject", "--device_id=rx-test", f"--seconds={SECONDS}"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        packets, arrivals = [], []
        deadline = time.monotonic() + SECONDS + 10
        while time.monotonic() < deadline:
            try:
                d, _ = rx.recvfrom(65536)
            except socket.timeout:
                if cli.poll() is not None:
                    break
                continue
            packets.append(d)
            arrivals.append(time.monotonic())
        out = cli.communicate(timeout=10)[0].decode()
        assert cli.returncode == 0, f"livelink exited {cli.returncode}:\n{out}"

    want = int(SECONDS * 30)
    assert len(packets) == want, f"{len(packets)} datagrams, want {want} (one per frame)\n{out}"
    frames = [decode(d) for d in packets]
    for p, d in zip(frames, packets):
        assert p["version"] == 6, p["version"]
        assert p["device"] == "rx-test" and p["subject"] == "TestSubject", (p["device"], p["subject"])
        assert (p["num"], p["den"]) == (30, 1), (p["num"], p["den"])
        assert p["subframe"] == 0.0
        assert len(p["values"]) == 61, len(p["values"])
        assert len(d) == 1 + 4 + 7 + 4 + 11 + 16 + 1 + 61 * 4, len(d)
        v = p["values"]
        assert all(x == x and abs(x) < 10 for x in v), "non-finite or absurd value"
        assert all(0.0 <= x <= 1.0 for x in v[:52]), [x for x in v[:52] if not 0 <= x <= 1]
    nums = [p["frame"] for p in frames]
    assert nums == list(range(nums[0], nums[0] + want)), nums[:10]
    # EyeBlinkLeft is index 0 and JawOpen 17 in the app's order: they must move.
    assert max(p["values"][0] for p in frames) > min(p["values"][0] for p in frames)
    assert max(p["values"][17] for p in frames) > min(p["values"][17] for p in frames)
    span = arrivals[-1] - arrivals[0]
    assert span > 0.6 * SECONDS, f"{want} frames arrived within {span:.2f} s: not paced"
    print(f"ok: {len(packets)} datagrams of {len(packets[0])} bytes over {span:.2f} s, "
          f"frames {nums[0]}..{nums[-1]}")

    # Without --device_id: a 36-character UUID, as the app sends. Decoded the
    # way PyLiveLinkFace does, at fixed offsets (the device id at bytes 5..40,
    # the subject's length at 41..44), which only works for that shape.
    with ShippedServer(server_bin, models) as server:
        out = subprocess.run(
            [cli_bin, "livelink", f"--server=127.0.0.1:{server.port}",
             f"--to=127.0.0.1:{rx_port}", "--subject=Undriven", "--seconds=0.5"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=30).stdout.decode()
        fixed = []
        while True:
            try:
                fixed.append(rx.recvfrom(65536)[0])
            except socket.timeout:
                break
    assert len(fixed) == 15, f"{len(fixed)} datagrams, want 15\n{out}"
    uuid_re = re.compile(r"^[0-9A-F]{8}-[0-9A-F]{4}-[0-9A-F]{4}-[0-9A-F]{4}-[0-9A-F]{12}$")
    for d in fixed:
        device = d[5:41].decode("utf-8")
        assert uuid_re.match(device), device
        name_length = struct.unpack("!i", d[41:45])[0]
        assert name_length == len("Undriven"), name_length
        assert d[45:45 + name_length] == b"Undriven"
        assert decode(d)["device"] == device
    assert len({d[5:41] for d in fixed}) == 1, "the device id changed between packets"
    print(f"ok: default device id {fixed[0][5:41].decode()} decodes at PyLiveLinkFace's offsets")
    return 0


if __name__ == "__main__":
    sys.exit(main())
