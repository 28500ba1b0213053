#!/usr/bin/env python3
"""`undriven vmc --listen`: a tracker's VMC frames steer the avatar, which idles
on its own when the tracker stops.

The tracker is liblo (python3-liblo) sending what VSeeFace or iFacialMocap
send: per frame a bundle of /VMC/Ext/Blend/Val (s, f) and /VMC/Ext/Blend/Apply.
It sends the decoded frame of one token (the catalogue's widest-open jaw) for
2.5 s, between an idle stretch before and after; the avatar's VMC output,
received by a second liblo server, must be near that frame while the tracker
sends and move away from it before and after. A garbage datagram on the
listen port is logged and changes nothing. With --follow_channels only those
channels are the tracker's (driven exactly), the rest stays generated.

usage: vmc_assistant_test.py SERVER_BIN CLI_BIN MODELS_DIR
"""
import os
import re
import socket
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "..", "client", "python"))
from shipped_server import ShippedServer  # noqa: E402

try:
    import liblo
    import undriven
except ImportError as e:
    print(f"SKIP: {e} (deploy/install-deps.sh installs python3-liblo and python3-grpcio)")
    sys.exit(77)

SERVER, CLI, MODELS = sys.argv[1:4]
IDLE1, TRACK, IDLE2 = 2.0, 2.5, 2.5


def free_udp_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def main():
    with ShippedServer(SERVER, MODELS) as server:
        client = undriven.Client(f"127.0.0.1:{server.port}")
        cat = client.token_catalogue("face")
        names = list(cat.feature_names)
        jaw = names.index("JawOpen")
        target = max(cat.tokens, key=lambda t: t.frame[jaw])
        shapes = {n: v for n, v in zip(names, target.frame)
                  if not n.startswith(("Head", "LeftEye", "RightEye"))}
        print(f"target token {target.token}: JawOpen {target.frame[jaw]:.3f}")

        out = liblo.Server()
        blends, frame_times, cur = [], [], {}

        def on_msg(path, args, types, src):
            if path == "/VMC/Ext/Blend/Val":
                cur[args[0]] = args[1]
            elif path == "/VMC/Ext/Blend/Apply":
                blends.append(dict(cur))
                frame_times.append(time.monotonic())
        out.add_method(None, None, on_msg)
        total = IDLE1 + TRACK + IDLE2

        def send_target():
            msgs = [liblo.Message("/VMC/Ext/Blend/Val", ("s", n), ("f", v)) for n, v in shapes.items()]
            msgs.append(liblo.Message("/VMC/Ext/Blend/Apply"))
            return msgs

        def run(extra, messages, garbage_at=None):
            """The CLI as a VMC Assistant for `total` s, a tracker sending `messages()` 30 times a
            second in [IDLE1, IDLE1 + TRACK) (and a garbage datagram at `garbage_at` s); returns
            its log and when it started."""
            blends.clear()
            frame_times.clear()
            listen = free_udp_port()
            cli = subprocess.Popen(
                [CLI, "vmc", f"--server=127.0.0.1:{server.port}", "--model=face", "--mode=random",
                 "--seed=5", f"--listen=127.0.0.1:{listen}", f"--to=127.0.0.1:{out.port}",
                 f"--seconds={total}"] + extra, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
            tracker = liblo.Address("127.0.0.1", listen, liblo.UDP)
            t0 = time.monotonic()
            next_send = t0 + IDLE1
            while cli.poll() is None and time.monotonic() - t0 < total + 15:
                out.recv(5)
                now = time.monotonic()
                if garbage_at is not None and now - t0 > garbage_at:
                    socket.socket(socket.AF_INET, socket.SOCK_DGRAM).sendto(
                        b"\x01garbage", ("127.0.0.1", listen))
                    garbage_at = None
                if t0 + IDLE1 <= now < t0 + IDLE1 + TRACK and now >= next_send:
                    liblo.send(tracker, liblo.Bundle(*messages()))
                    next_send += 1 / 30
            while out.recv(50):
                pass
            log = cli.communicate(timeout=10)[0].decode()
            assert cli.returncode == 0, f"vmc exited {cli.returncode}:\n{log}"
            return log, t0

        log, t0 = run([], send_target, garbage_at=1.0)

        def dist(b):
            return sum(abs(b.get(n, 0) - v) for n, v in shapes.items()) / len(shapes)

        def window(a, b):
            d = [dist(f) for f, t in zip(blends, frame_times) if t0 + a <= t < t0 + b]
            assert len(d) > 10, (a, b, len(d), log)
            return sum(d) / len(d), len(d)
        before, nb = window(0.3, IDLE1)
        during, nd = window(IDLE1 + 0.7, IDLE1 + TRACK)
        after, na = window(IDLE1 + TRACK + 1.0, total)
        print(f"mean |output - token {target.token}'s frame| per blendshape: idle before {before:.4f} "
              f"({nb} frames), following {during:.4f} ({nd}), idle after {after:.4f} ({na})")
        assert during < 0.6 * before, "the avatar did not follow the tracker"
        assert after > 1.5 * during, "the avatar did not go back to idling when the tracker stopped"
        assert f"following the tracker (token {target.token})" in log, log
        assert "tracker quiet; idling" in log, log
        # One token held still: pushed when it changes or half played out,
        # not once per tracker frame (EncodeFrames is the one RPC per frame).
        m = re.search(r"idling \((\d+) frames followed, (\d+) pushes\)", log)
        assert m, log
        followed, pushes = int(m.group(1)), int(m.group(2))
        assert followed > 20 and pushes < followed / 3, (followed, pushes, log)
        print(f"tracker frames followed {followed}, token pushes {pushes}")
        assert "ignored a datagram" in log and "OSC packet" in log, log

        # --follow_channels: only the jaw is the tracker's; it streams the
        # tracker's value exactly, the rest (eyes shut by the tracker here)
        # stays generated.
        def send_jaw():
            return [liblo.Message("/VMC/Ext/Blend/Val", ("s", "JawOpen"), ("f", 0.55)),
                    liblo.Message("/VMC/Ext/Blend/Val", ("s", "EyeBlinkLeft"), ("f", 1.0)),
                    liblo.Message("/VMC/Ext/Blend/Apply")]
        log, t0 = run(["--follow_channels=JawOpen", "--hold_seconds=0.5"], send_jaw)
        assert "following the tracker's 1 channels" in log, log
        during = [b.get("JawOpen", -1) for b, t in zip(blends, frame_times)
                  if t0 + IDLE1 + 1.5 <= t < t0 + IDLE1 + TRACK]
        assert len(during) > 10 and all(abs(v - 0.55) < 1e-3 for v in during), (during, log)
        eyes = [b.get("EyeBlinkLeft", 0) for b, t in zip(blends, frame_times)
                if t0 + IDLE1 + 1.5 <= t < t0 + IDLE1 + TRACK]
        assert sum(v > 0.95 for v in eyes) < len(eyes) / 2, ("the eyes followed the tracker", eyes)
        after = [b.get("JawOpen", -1) for b, t in zip(blends, frame_times)
                 if t0 + IDLE1 + TRACK + 1.5 <= t < t0 + total]
        assert after and max(abs(v - 0.55) for v in after) > 1e-3, ("the jaw stayed driven", after)
        print(f"--follow_channels=JawOpen: {len(during)} frames at the tracker's 0.55, the eyes "
              f"generated ({sum(v > 0.95 for v in eyes)} of {len(eyes)} shut), released after")
        client.close()
    print("ok")


if __name__ == "__main__":
    main()
