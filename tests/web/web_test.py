#!/usr/bin/env python3
"""`undriven web` end to end: the shipped face and body in headless Chromium.

Starts the server on the shipped models and the web bridge, drives the page
with page_test.mjs (frames, push, bad commands, mode switch, screenshot),
then checks the screenshots with its own PNG decoder and that closing the
browser closed every session on the bridge.

usage: web_test.py SERVER_BIN UNDRIVEN_BIN MODELS_DIR WEB_ROOT OUT_DIR
"""
import json
import os
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
import unittest
import zlib

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "python"))
from shipped_server import ShippedServer  # noqa: E402

SERVER, UNDRIVEN, MODELS, WEB_ROOT, OUT = sys.argv[1:6]
del sys.argv[1:6]
HERE = os.path.dirname(os.path.abspath(__file__))
PLAYWRIGHT = os.path.join(HERE, "..", "..", "client", "web", "node_modules", "playwright-core")

for need, why in [("/usr/bin/chromium", "Debian's chromium"), (shutil.which("node") or "/nonexistent", "node"),
                  (PLAYWRIGHT, "playwright-core (client/web/build.sh installs it)"),
                  (os.path.join(WEB_ROOT, "index.html"), "the built page (client/web/build.sh)"),
                  (os.path.join(MODELS, "body"), "the shipped body model")]:
    if not os.path.exists(need):
        print(f"SKIP: {why} is missing ({need}); deploy/install-deps.sh and deploy/build.sh provide it")
        sys.exit(77)


def read_png(path):
    """(width, height, rows of RGB tuples) of an 8-bit RGB/RGBA PNG."""
    with open(path, "rb") as f:
        data = f.read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    pos, idat, w = 8, b"", None
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            w, h, depth, ctype, _, _, interlace = struct.unpack(">IIBBBBB", body)
            assert depth == 8 and ctype in (2, 6) and interlace == 0, (depth, ctype, interlace)
            bpp = 3 if ctype == 2 else 4
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    raw = zlib.decompress(idat)
    stride = w * bpp
    prev = bytearray(stride)
    rows = []
    for y in range(h):
        f = raw[y * (stride + 1)]
        line = bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for i in range(stride):
            a = line[i - bpp] if i >= bpp else 0
            b = prev[i]
            c = prev[i - bpp] if i >= bpp else 0
            if f == 1:
                line[i] = (line[i] + a) & 255
            elif f == 2:
                line[i] = (line[i] + b) & 255
            elif f == 3:
                line[i] = (line[i] + (a + b) // 2) & 255
            elif f == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[i] = (line[i] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        rows.append([tuple(line[x * bpp:x * bpp + 3]) for x in range(w)])
        prev = line
    return w, h, rows


class WebBridgeTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.server = ShippedServer(SERVER, MODELS, models="face,body")
        cls.log = tempfile.NamedTemporaryFile("w+")
        cls.web = subprocess.Popen(
            [UNDRIVEN, "web", f"--server=127.0.0.1:{cls.server.port}", "--port=0",
             f"--web_root={WEB_ROOT}"], stdout=cls.log, stderr=subprocess.STDOUT)
        cls.port = None
        for _ in range(100):
            m = re.search(r"web: http://127\.0\.0\.1:(\d+)/", cls.read_log())
            if m:
                cls.port = int(m.group(1))
                break
            time.sleep(0.1)
        if cls.port is None:
            raise RuntimeError("undriven web did not start:\n" + cls.read_log())
        os.makedirs(OUT, exist_ok=True)

    @classmethod
    def tearDownClass(cls):
        if cls.web.poll() is None:
            cls.web.kill()
        cls.server.stop()

    @classmethod
    def read_log(cls):
        with open(cls.log.name) as f:
            return f.read()

    def drive(self, kind):
        shot = os.path.join(OUT, f"web_{kind}.png")
        url = f"http://127.0.0.1:{self.port}/?model={kind}&mode=random&seed=3"
        p = subprocess.run(["node", os.path.join(HERE, "page_test.mjs"), url, shot],
                           capture_output=True, text=True, timeout=120)
        self.assertEqual(p.returncode, 0, p.stderr + p.stdout + "\nbridge log:\n" + self.read_log())
        seen = json.loads(p.stdout.strip().splitlines()[-1])
        print(f"{kind}: {seen}")
        self.assertEqual(seen["kind"], kind)
        self.assertGreater(seen["distinct_tokens"], 1)
        # The screenshot, decoded here: the page is not blank and the view
        # (the canvas under the header) shows more than its background.
        w, h, rows = read_png(shot)
        self.assertEqual((w, h), (1200, 680))
        colours = {px for row in rows[::4] for px in row[::4]}
        self.assertGreater(len(colours), 40, "screenshot has almost no colours")
        v = seen["view"]
        x0, y0 = int(v["x"]) + 2, int(v["y"]) + 2
        view = [px for row in rows[y0:min(h, y0 + int(v["height"]) - 4):2]
                for px in row[x0:x0 + int(v["width"]) - 4:2]]
        lit = sum(1 for (r, g, b) in view if abs(r - 27) + abs(g - 32) + abs(b - 41) > 30)
        self.assertGreater(lit / len(view), 0.005, f"view nearly empty ({lit} of {len(view)})")
        # The browser is gone: the bridge closed its sessions (first + after the mode switch).
        deadline = time.time() + 10
        while time.time() < deadline and self.read_log().count(seen["first_session"]) < 2:
            time.sleep(0.1)
        self.assertIn(f"session {seen['first_session']} closed (new mode)", self.read_log())
        while time.time() < deadline and "(page gone)" not in self.read_log().split(seen["first_session"])[-1]:
            time.sleep(0.1)
        self.assertIn("(page gone)", self.read_log().split(seen["first_session"])[-1], self.read_log())

    def start_bridge(self, *flags):
        """Another `undriven web` on a free port with `flags`: (process, log, port)."""
        log = tempfile.NamedTemporaryFile("w+")
        web = subprocess.Popen([UNDRIVEN, "web", f"--server=127.0.0.1:{self.server.port}", "--port=0",
                                *flags], stdout=log, stderr=subprocess.STDOUT)
        for _ in range(100):
            log.seek(0)
            m = re.search(r"web: http://127\.0\.0\.1:(\d+)/", log.read())
            if m:
                return web, log, int(m.group(1))
            time.sleep(0.1)
        web.kill()
        log.seek(0)
        self.fail("undriven web did not start:\n" + log.read())

    def handshake(self, query, origin=None, port=None):
        """A raw WebSocket handshake: the status line and the open socket."""
        s = socket.create_connection(("127.0.0.1", port or self.port), timeout=10)
        hdr = (f"GET /ws?{query} HTTP/1.1\r\nHost: 127.0.0.1:{port or self.port}\r\n"
               "Upgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Version: 13\r\n"
               "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n")
        if origin is not None:
            hdr += f"Origin: {origin}\r\n"
        s.sendall((hdr + "\r\n").encode())
        buf = b""
        try:
            while b"\r\n\r\n" not in buf:
                chunk = s.recv(4096)
                if not chunk:
                    break
                buf += chunk
        except OSError:
            pass
        return buf.split(b"\r\n")[0].decode(errors="replace"), s

    def http_get(self, path, port=None, timeout=10):
        with socket.create_connection(("127.0.0.1", port or self.port), timeout=timeout) as s:
            s.sendall(f"GET {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n".encode())
            out = b""
            while True:
                chunk = s.recv(65536)
                if not chunk:
                    break
                out += chunk
        return out

    def test_0_hostile_pages_and_clients(self):
        # Cross-site WebSocket hijacking: another site's page, or a sandboxed
        # one ("null"), gets no handshake; this page's origin and non-browser
        # clients (no Origin) do.
        for origin in ("http://evil.example", "null", f"http://127.0.0.1:{self.port + 1}"):
            status, s = self.handshake("model=face", origin=origin)
            s.close()
            self.assertNotIn(" 101 ", status, origin)
        for origin in (f"http://127.0.0.1:{self.port}", None):
            status, s = self.handshake("model=face", origin=origin)
            s.close()
            self.assertIn(" 101 ", status, origin)
        # A huge message closes its socket, is not echoed back, and the
        # bridge goes on serving.
        status, s = self.handshake("model=face")
        self.assertIn(" 101 ", status)
        payload = b"push 1 " + b"9" * (1 << 20)
        mask = b"\x01\x02\x03\x04"
        frame = bytes([0x81, 0xFF]) + struct.pack(">Q", len(payload)) + mask + bytes(
            b ^ mask[i % 4] for i, b in enumerate(payload))
        s.sendall(frame)
        got = b""
        s.settimeout(10)
        try:
            while True:
                chunk = s.recv(65536)
                if not chunk:
                    break
                got += chunk
        except OSError:
            pass
        s.close()
        self.assertIn(b"commands are at most 4096 bytes", got)
        self.assertLess(len(got), 64 * 1024, "the message was echoed back")
        # Idle sockets and held WebSockets cannot take every worker: the page
        # still loads.
        idle = [socket.create_connection(("127.0.0.1", self.port), timeout=5) for _ in range(40)]
        held = []
        for _ in range(36):
            status, s = self.handshake("model=face")
            held.append(s)
        t0 = time.monotonic()
        page = self.http_get("/index.html", timeout=20)
        self.assertIn(b"200 OK", page.split(b"\r\n")[0])
        self.assertLess(time.monotonic() - t0, 15)
        for s in idle + held:
            s.close()
        # The page's folder: only its files; no CGI, dot-files or symlinks.
        root = tempfile.mkdtemp()
        try:
            shutil.copytree(WEB_ROOT, os.path.join(root, "web"))
            web = os.path.join(root, "web")
            with open(os.path.join(web, "run.cgi"), "w") as f:
                f.write("#!/bin/sh\necho Content-Type: text/plain; echo; echo ran-$((6*7))\n")
            os.chmod(os.path.join(web, "run.cgi"), 0o755)
            with open(os.path.join(web, ".secret"), "w") as f:
                f.write("dot-file-contents\n")
            with open(os.path.join(root, "outside.txt"), "w") as f:
                f.write("outside-contents\n")
            os.symlink(os.path.join(root, "outside.txt"), os.path.join(web, "link.txt"))
            other, log, port = self.start_bridge(f"--web_root={web}", "--seconds=30")
            for path, secret in [("/run.cgi", b"ran-42"), ("/.secret", b"dot-file-contents"),
                                 ("/link.txt", b"outside-contents"),
                                 ("/../outside.txt", b"outside-contents"),
                                 ("/%2e%2e/outside.txt", b"outside-contents")]:
                out = self.http_get(path, port=port)
                self.assertNotIn(secret, out, path)
                self.assertNotIn(b"200 OK", out.split(b"\r\n")[0], path)
            self.assertIn(b"200 OK", self.http_get("/", port=port).split(b"\r\n")[0])
            self.assertIn(b"200 OK", self.http_get("/three/three.module.js", port=port)[:64])
            other.send_signal(signal.SIGTERM)
            other.wait(timeout=20)
        finally:
            shutil.rmtree(root)

    def test_1_face(self):
        self.drive("face")

    def test_2_body(self):
        self.drive("body")

    def ws_first_message(self, query):
        """The bridge's first message on a raw WebSocket (our own handshake)."""
        with socket.create_connection(("127.0.0.1", self.port), timeout=10) as s:
            s.sendall((f"GET /ws?{query} HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\n"
                       "Connection: Upgrade\r\nSec-WebSocket-Version: 13\r\n"
                       "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n").encode())
            buf = b""
            while b"\r\n\r\n" not in buf:
                buf += s.recv(4096)
            head, buf = buf.split(b"\r\n\r\n", 1)
            self.assertIn(b" 101 ", head.split(b"\r\n")[0])
            while len(buf) < 4:
                buf += s.recv(4096)
            self.assertEqual(buf[0], 0x81)  # FIN + text, unmasked from a server
            n, at = buf[1] & 0x7F, 2
            if n == 126:
                n, at = struct.unpack(">H", buf[2:4])[0], 4
            while len(buf) < at + n:
                buf += s.recv(65536)
            return json.loads(buf[at:at + n])

    def test_3_bad_requests_then_sigterm(self):
        # Bad page requests: an error naming the problem, no session.
        for query, word in [("model=face&mode=dance", "unknown mode 'dance'"),
                            ("model=face&seed=-4", "bad seed"),
                            ("model=nosuch", "nosuch")]:
            m = self.ws_first_message(query)
            self.assertEqual(m["type"], "error", m)
            self.assertIn(word, m["message"])
        # A bridge that cannot serve says why: no page built, the port taken.
        empty = tempfile.mkdtemp()
        for flags, word in [(["--web_root=/nonexistent"], "has no index.html"),
                            ([f"--port={self.port}"], "cannot listen on"),
                            (["--avatar=/nonexistent/a.vrm"], "is not a readable file"),
                            (["--avatar_dir=/nonexistent"], "cannot be read"),
                            ([f"--avatar_dir={empty}"], "has no .vrm file"),
                            (["--vmc_map=/nonexistent/map.txt"], "/nonexistent/map.txt")]:
            p = subprocess.run([UNDRIVEN, "web", f"--web_root={WEB_ROOT}", "--seconds=1"] + flags,
                               capture_output=True, text=True, timeout=30)
            self.assertNotEqual(p.returncode, 0)
            self.assertIn(word, p.stderr)
        # A good one still works after them. Two pages without a seed are two
        # characters (the server picks each seed); a page's seed repeats it.
        first, second = self.ws_first_message("model=face"), self.ws_first_message("model=face")
        self.assertEqual(first["type"], "header")
        self.assertNotIn(first["seed"], ("", "0"))
        self.assertNotEqual(first["seed"], second["seed"])
        self.assertEqual(self.ws_first_message("model=face&seed=12345")["seed"], "12345")
        self.web.send_signal(signal.SIGTERM)
        self.assertEqual(self.web.wait(timeout=20), 0, self.read_log())
        self.assertIn("web: stopping", self.read_log())


    def test_4_character(self):
        """The character: built-in and VRM avatars, driven by a body and a face."""
        vrms = tempfile.mkdtemp()
        subprocess.run(["node", os.path.join(HERE, "make_vrm.mjs"), vrms], check=True, timeout=60)
        web, log, port = self.start_bridge(f"--web_root={WEB_ROOT}", f"--avatar={vrms}/toeless.vrm",
                                           f"--avatar_dir={vrms}/more")
        try:
            # Only the listed avatars are served, by their file names.
            self.assertIn(b"200 OK", self.http_get("/avatars/sync.vrm", port=port).split(b"\r\n")[0])
            for path in ("/avatars/broken.vrm", "/avatars/../toeless.vrm", "/avatars/more/old.vrm"):
                self.assertNotIn(b"200 OK", self.http_get(path, port=port).split(b"\r\n")[0], path)
            mapping = os.path.join(HERE, "..", "..", "client", "vmc", "bandai_humanoid.txt")
            p = subprocess.run(["node", os.path.join(HERE, "character_test.mjs"), f"http://127.0.0.1:{port}",
                                vrms, mapping, OUT], capture_output=True, text=True, timeout=180)
            log.seek(0)
            self.assertEqual(p.returncode, 0, p.stderr + p.stdout + "\nbridge log:\n" + log.read())
            seen = json.loads(p.stdout.strip().splitlines()[-1])
            print(f"character: {seen}")
        finally:
            web.send_signal(signal.SIGTERM)
            web.wait(timeout=20)
        # A second apart, the character's pixels differ: it moves.
        v = seen["view"]
        x0, y0, x1, y1 = int(v["x"]) + 2, int(v["y"]) + 2, int(v["x"] + v["width"]) - 2, int(v["y"] + v["height"]) - 2
        _, _, a = read_png(os.path.join(OUT, "character_a.png"))
        _, _, b = read_png(os.path.join(OUT, "character_b.png"))
        moved = sum(1 for y in range(y0, y1, 2) for x in range(x0, x1, 2)
                    if sum(abs(p - q) for p, q in zip(a[y][x], b[y][x])) > 40)
        self.assertGreater(moved, 150, "the character did not move in a second")
        # JawOpen 0.9 opens the mouth: the dark inside shows between the lips.
        def inside(name):
            _, _, rows = read_png(os.path.join(OUT, name))
            return sum(1 for row in rows for (r, g, b) in row if r < 150 and g < 70 and r > g + 25)
        shut, opened = inside("mouth_shut.png"), inside("mouth_open.png")
        print(f"mouth: {shut} dark pixels shut, {opened} open; {moved} moved pixels in a second")
        self.assertGreater(opened, 150)
        self.assertGreater(opened, 3 * shut)


if __name__ == "__main__":
    unittest.main(verbosity=2)
