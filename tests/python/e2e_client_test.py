#!/usr/bin/env python3
"""End-to-end test with a client the project did not write in C++.

Starts undriven-server on a free port with a small test model, talks to it
with Python gRPC stubs generated from proto/undriven/v1/motion.proto
(Debian's python3-grpcio), and stops it with SIGTERM.

usage: e2e_client_test.py SERVER_BIN MAKE_MODEL_BIN PY_STUBS_DIR
"""
import os
import signal
import subprocess
import sys
import tempfile
import unittest

SERVER, MAKE_MODEL, STUBS = sys.argv[1:4]
del sys.argv[1:4]
sys.path.insert(0, STUBS)

try:
    import grpc
    from undriven.v1 import motion_pb2, motion_pb2_grpc
except ImportError as e:  # pragma: no cover
    print(f"SKIP: python gRPC not available ({e}); install python3-grpcio python3-protobuf")
    sys.exit(77)


def start_server(*flags):
    """undriven-server on a free port with `flags`; returns (process, port)."""
    proc = subprocess.Popen([SERVER, "--port=0", "--metrics_port=0", "--admin_port=0", "--drain_seconds=0", *flags],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    line = proc.stdout.readline()
    if not line.startswith("listening on port "):
        raise RuntimeError(f"server did not start: {line!r}")
    return proc, int(line.split()[-1])


def stop_server(proc):
    proc.send_signal(signal.SIGTERM)
    code = proc.wait(timeout=20)
    assert code == 0, f"server exited with {code} after SIGTERM"


class PythonClientTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory()
        subprocess.run([MAKE_MODEL, cls.tmp.name, "face"], check=True)
        cls.proc, cls.port = start_server(f"--model_root={cls.tmp.name}", "--models=face", "--host=127.0.0.1",
                                          "--poll_seconds=60")
        cls.channel = grpc.insecure_channel(f"127.0.0.1:{cls.port}")
        grpc.channel_ready_future(cls.channel).result(timeout=10)
        cls.stub = motion_pb2_grpc.MotionServiceStub(cls.channel)

    @classmethod
    def tearDownClass(cls):
        cls.channel.close()
        stop_server(cls.proc)
        cls.tmp.cleanup()

    def test_model_info(self):
        info = self.stub.GetModelInfo(motion_pb2.GetModelInfoRequest(), timeout=5)
        self.assertEqual(info.name, "face")
        self.assertEqual(info.dim, 4)
        self.assertEqual(len(info.feature_names), 4)

    def test_subscribe_in_token_mode(self):
        created = self.stub.CreateSession(
            motion_pb2.CreateSessionRequest(mode=motion_pb2.MODE_TOKENS, unpaced=True, seed=5), timeout=5)
        self.assertEqual(created.header.dim, 4)
        pushed = self.stub.PushTokens(motion_pb2.PushTokensRequest(
            session_id=created.session_id, segments=[motion_pb2.TokenSegment(token=3, frames=50)]), timeout=5)
        self.assertGreater(pushed.queued_frames, 0)
        seqs, tokens, saw_header = [], [], False
        stream = self.stub.Subscribe(motion_pb2.SubscribeRequest(session_id=created.session_id))
        for msg in stream:
            kind = msg.WhichOneof("kind")
            if kind == "header":
                saw_header = True
                self.assertEqual(list(msg.header.feature_names), list(created.header.feature_names))
            elif kind == "chunk":
                n = len(msg.chunk.time_codes)
                self.assertEqual(len(msg.chunk.values), n * 4)
                seqs.extend(msg.chunk.first_sequence + i for i in range(n))
                tokens.extend(msg.chunk.tokens)
                if len(seqs) >= 80:
                    stream.cancel()
                    break
        self.assertTrue(saw_header)
        self.assertEqual(seqs, list(range(seqs[0], seqs[0] + len(seqs))), "sequence numbers have a gap")
        self.assertIn(3, tokens)
        self.stub.CloseSession(motion_pb2.CloseSessionRequest(session_id=created.session_id), timeout=5)

    def test_bad_token_is_invalid_argument(self):
        created = self.stub.CreateSession(motion_pb2.CreateSessionRequest(mode=motion_pb2.MODE_TOKENS), timeout=5)
        with self.assertRaises(grpc.RpcError) as err:
            self.stub.PushTokens(motion_pb2.PushTokensRequest(
                session_id=created.session_id, segments=[motion_pb2.TokenSegment(token=1000, frames=5)]), timeout=5)
        self.assertEqual(err.exception.code(), grpc.StatusCode.INVALID_ARGUMENT)
        self.assertIn("token 1000", err.exception.details())
        with self.assertRaises(grpc.RpcError) as err:
            self.stub.CloseSession(motion_pb2.CloseSessionRequest(session_id="nope"), timeout=5)
        self.assertEqual(err.exception.code(), grpc.StatusCode.NOT_FOUND)


def make_certs(d):
    """A CA and a server certificate for 127.0.0.1 signed by it (openssl)."""
    with open(os.path.join(d, "san.ext"), "w") as f:
        f.write("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    run = lambda *a: subprocess.run(a, cwd=d, check=True, capture_output=True)
    run("openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj", "/CN=test-ca",
        "-keyout", "ca.key", "-out", "ca.pem")
    run("openssl", "req", "-newkey", "rsa:2048", "-nodes", "-subj", "/CN=server", "-keyout", "server.key",
        "-out", "server.csr")
    run("openssl", "x509", "-req", "-in", "server.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
        "-days", "2", "-extfile", "san.ext", "-out", "server.pem")


@unittest.skipIf(subprocess.run(["sh", "-c", "command -v openssl"], capture_output=True).returncode != 0,
                 "openssl is not installed")
class PythonTlsAndKeysTest(unittest.TestCase):
    """The Python client as one talks to a server on a network: TLS and an API key."""
    SECRET = "python-client-secret-123"

    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory()
        d = cls.tmp.name
        subprocess.run([MAKE_MODEL, d, "face"], check=True)
        make_certs(d)
        with open(os.path.join(d, "keys"), "w") as f:
            f.write(f"py:{cls.SECRET}\n")
        cls.proc, cls.port = start_server(f"--model_root={d}", "--models=face", f"--tls_cert={d}/server.pem",
                                          f"--tls_key={d}/server.key", f"--api_keys_file={d}/keys")
        with open(os.path.join(d, "ca.pem"), "rb") as f:
            creds = grpc.ssl_channel_credentials(root_certificates=f.read())
        cls.channel = grpc.secure_channel(f"127.0.0.1:{cls.port}", creds)
        cls.stub = motion_pb2_grpc.MotionServiceStub(cls.channel)
        cls.key = [("authorization", f"Bearer {cls.SECRET}")]

    @classmethod
    def tearDownClass(cls):
        cls.channel.close()
        stop_server(cls.proc)
        cls.tmp.cleanup()

    def test_key_over_tls(self):
        info = self.stub.GetModelInfo(motion_pb2.GetModelInfoRequest(), timeout=5, metadata=self.key)
        self.assertEqual(info.name, "face")
        created = self.stub.CreateSession(motion_pb2.CreateSessionRequest(unpaced=True), timeout=5,
                                          metadata=self.key)
        self.assertEqual(len(created.session_id), 32)
        stream = self.stub.Subscribe(motion_pb2.SubscribeRequest(session_id=created.session_id), metadata=self.key)
        kinds = []
        for msg in stream:
            kinds.append(msg.WhichOneof("kind"))
            if len(kinds) >= 3:
                stream.cancel()
                break
        self.assertEqual(kinds[0], "header")

    def test_no_key_is_unauthenticated(self):
        with self.assertRaises(grpc.RpcError) as err:
            self.stub.GetModelInfo(motion_pb2.GetModelInfoRequest(), timeout=5)
        self.assertEqual(err.exception.code(), grpc.StatusCode.UNAUTHENTICATED)

    def test_plaintext_is_refused(self):
        plain = grpc.insecure_channel(f"127.0.0.1:{self.port}")
        with self.assertRaises(grpc.RpcError) as err:
            motion_pb2_grpc.MotionServiceStub(plain).GetModelInfo(
                motion_pb2.GetModelInfoRequest(), timeout=3, metadata=self.key)
        self.assertEqual(err.exception.code(), grpc.StatusCode.UNAVAILABLE)
        plain.close()


if __name__ == "__main__":
    unittest.main(verbosity=2)
