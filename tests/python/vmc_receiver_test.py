#!/usr/bin/env python3
"""`undriven vmc` received by liblo (Debian's python3-liblo), not by our code.

Runs the CLI against a server on the shipped face model, listens with a
liblo OSC server on loopback and checks what a VMC receiver (VSeeFace,
VNyan, EVMC4U...) gets: one bundle per frame (or single messages with
--no_bundle), /VMC/Ext/Blend/Val (s, f) for every blendshape then
/VMC/Ext/Blend/Apply, /VMC/Ext/Bone/Pos (s + 7 f, a unit quaternion) for the
head and eyes, /VMC/Ext/OK (i 1) and /VMC/Ext/T (f), at the session's rate.

usage: vmc_receiver_test.py SERVER_BIN CLI_BIN MODELS_DIR
"""
import math
import os
import subprocess
import sys
import time

from shipped_server import ShippedServer

try:
    import liblo
except ImportError:
    print("SKIP: python3-liblo is not installed (deploy/install-deps.sh installs it)")
    sys.exit(77)


def receive(cli_args, seconds):
    server = liblo.Server()  # a free UDP port
    msgs, bundles = [], [0]
    server.add_method(None, None, lambda path, args, types, src: msgs.append(
        (path, types, args, time.monotonic())))
    server.add_bundle_handlers(lambda ts, ud: bundles.__setitem__(0, bundles[0] + 1),
                               lambda ud: None)
    cli = subprocess.Popen(cli_args + [f"--to=127.0.0.1:{server.port}", f"--seconds={seconds}"],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + seconds + 10
    while time.monotonic() < deadline:
        server.recv(50)
        if cli.poll() is not None:
            while server.recv(100):
                pass
            break
    out = cli.communicate(timeout=10)[0].decode()
    assert cli.returncode == 0, f"vmc exited {cli.returncode}:\n{out}"
    return msgs, bundles[0], out


def frames_of(msgs):
    """Splits the message list at each /VMC/Ext/T (the last message of a frame)."""
    frames, cur = [], []
    for m in msgs:
        cur.append(m)
        if m[0] == "/VMC/Ext/T":
            frames.append(cur)
            cur = []
    return frames


def check_frame(f, want_names):
    paths = [m[0] for m in f]
    vals = [m for m in f if m[0] == "/VMC/Ext/Blend/Val"]
    assert [m[1] for m in vals] == ["sf"] * len(vals)
    names = [m[2][0] for m in vals]
    assert set(want_names) <= set(names), set(want_names) - set(names)
    assert all(0.0 <= m[2][1] <= 1.0 for m in vals), [m[2] for m in vals if not 0 <= m[2][1] <= 1]
    apply_at = paths.index("/VMC/Ext/Blend/Apply")
    assert apply_at == len(vals), "Apply must follow every value"
    bones = [m for m in f if m[0] == "/VMC/Ext/Bone/Pos"]
    assert {m[2][0] for m in bones} >= {"Head"}, bones
    for m in bones:
        assert m[1] == "sfffffff", m[1]
        q = m[2][4:8]
        assert abs(math.sqrt(sum(x * x for x in q)) - 1) < 1e-4, q
    ok = [m for m in f if m[0] == "/VMC/Ext/OK"]
    assert len(ok) == 1 and ok[0][1] == "i" and ok[0][2][0] == 1, ok
    assert f[-1][1] == "f"
    return names, bones


def main():
    server_bin, cli_bin, models = sys.argv[1:4]
    if not os.path.isdir(os.path.join(models, "face")):
        print(f"SKIP: no shipped face model under {models}")
        return 77
    with ShippedServer(server_bin, models) as server:
        base = [cli_bin, "vmc", f"--server=127.0.0.1:{server.port}"]

        # ARKit names, one bundle per frame.
        msgs, bundles, out = receive(base, 2.0)
        frames = frames_of(msgs)
        assert len(frames) == 60, f"{len(frames)} frames, want 60\n{out}"
        assert bundles == 60, f"{bundles} bundles for 60 frames"
        for f in frames:
            names, bones = check_frame(f, ["EyeBlinkLeft", "JawOpen", "MouthSmileLeft", "TongueOut"])
            assert len(names) == 52, len(names)
        assert {m[2][0] for m in frames[0] if m[0] == "/VMC/Ext/Bone/Pos"} == \
            {"Head", "LeftEye", "RightEye"}
        times = [f[-1][2][0] for f in frames]
        assert all(b > a for a, b in zip(times, times[1:])), "time must increase"
        span = frames[-1][-1][3] - frames[0][-1][3]
        assert span > 1.2, f"60 frames arrived within {span:.2f} s: not paced"
        # A live face: its blendshapes change over the two seconds (not the
        # eyelids alone: between two blinks they can rest at 0 that long).
        values = {}
        for f in frames:
            for m in f:
                if m[0] == "/VMC/Ext/Blend/Val":
                    values.setdefault(m[2][0], []).append(m[2][1])
        moving = sum(1 for v in values.values() if max(v) > min(v))
        assert moving >= 40, f"only {moving} of {len(values)} blendshapes move"
        head = [next(m[2][4:8] for m in f if m[0] == "/VMC/Ext/Bone/Pos") for f in frames]
        assert head[0] != head[-1], "the head never moves"

        # VRM 0.x presets as single messages.
        msgs, bundles, out = receive(base + ["--no_bundle", "--blend_names=vrm0"], 1.0)
        frames = frames_of(msgs)
        assert len(frames) == 30 and bundles == 0, (len(frames), bundles, out)
        for f in frames:
            names, _ = check_frame(f, ["Blink", "Blink_L", "Blink_R", "A", "I", "U", "E", "O",
                                       "Joy", "Angry", "Sorrow", "Fun"])
            assert "EyeBlinkLeft" not in names
    if not os.path.isdir(os.path.join(models, "body")):
        print(f"SKIP: no shipped body model under {models}")
        return 77
    with ShippedServer(server_bin, models, models="body") as server:
        # Bodies: Root/Pos, every humanoid bone (Unity names), OK, T; one bundle per frame.
        base = [cli_bin, "vmc", f"--server=127.0.0.1:{server.port}", "--model=body", "--mode=random"]
        msgs, bundles, out = receive(base, 2.0)
        frames = frames_of(msgs)
        assert len(frames) == 60 and bundles == 60, (len(frames), bundles, out)
        humanoid = ["Hips", "Spine", "Chest", "Neck", "Head", "LeftShoulder", "LeftUpperArm",
                    "LeftLowerArm", "LeftHand", "RightShoulder", "RightUpperArm", "RightLowerArm",
                    "RightHand", "LeftUpperLeg", "LeftLowerLeg", "LeftFoot", "LeftToes",
                    "RightUpperLeg", "RightLowerLeg", "RightFoot", "RightToes"]
        for f in frames:
            assert f[0][0] == "/VMC/Ext/Root/Pos" and f[0][1] == "sfffffff" and f[0][2][0] == "root"
            bones = [m for m in f if m[0] == "/VMC/Ext/Bone/Pos"]
            assert [m[2][0] for m in bones] == humanoid, [m[2][0] for m in bones]
            for m in bones + [f[0]]:
                assert m[1] == "sfffffff", m
                q = m[2][4:8]
                assert abs(math.sqrt(sum(x * x for x in q)) - 1) < 1e-4, (m[2][0], q)
            hips = bones[0][2]
            assert 0.5 < hips[2] < 1.2, f"hips {hips[2]} m above the root"
            assert [m[0] for m in f[-2:]] == ["/VMC/Ext/OK", "/VMC/Ext/T"]
        arm = [next(m[2][4:8] for m in f if m[2][0] == "LeftUpperArm") for f in frames]
        assert arm[0] != arm[-1], "the arms never move"
        body_span = frames[-1][-1][3] - frames[0][-1][3]
        assert body_span > 1.2, f"60 frames arrived within {body_span:.2f} s: not paced"
    print("ok: 60 bundled frames (52 ARKit values, Apply, Head/eye bones, OK, T) over "
          f"{span:.2f} s; 30 unbundled VRM 0.x frames; 60 body frames (Root, 21 humanoid bones, "
          f"OK, T) over {body_span:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
