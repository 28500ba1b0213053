#!/usr/bin/env python3
"""The Python package (client/python) against the server on the shipped face.

usage: package_test.py SERVER_BIN MODELS_DIR BUILD_STUBS_DIR
"""
import filecmp
import os
import sys
import time
import unittest

from shipped_server import ShippedServer

SERVER, MODELS, BUILD_STUBS = sys.argv[1:4]
del sys.argv[1:4]
HERE = os.path.dirname(os.path.abspath(__file__))
PACKAGE = os.path.join(HERE, "..", "..", "client", "python")
sys.path.insert(0, PACKAGE)

try:
    import grpc
    import undriven
except ImportError as e:
    print(f"SKIP: python gRPC not available ({e}); install python3-grpcio python3-protobuf")
    sys.exit(77)
if not os.path.isdir(os.path.join(MODELS, "face")):
    print(f"SKIP: no shipped face model under {MODELS}")
    sys.exit(77)


class PackageTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.server = ShippedServer(SERVER, MODELS)
        cls.client = undriven.Client(f"127.0.0.1:{cls.server.port}")

    @classmethod
    def tearDownClass(cls):
        cls.client.close()
        cls.server.stop()

    def test_committed_stubs_match_the_build(self):
        for name in ("motion_pb2.py", "motion_pb2_grpc.py"):
            self.assertTrue(filecmp.cmp(os.path.join(PACKAGE, "undriven", "v1", name),
                                        os.path.join(BUILD_STUBS, "undriven", "v1", name),
                                        shallow=False),
                            f"{name} is stale: run client/python/generate_stubs.sh")

    def test_info_names_the_default_source(self):
        info = self.client.info("face")
        self.assertEqual(info.kind, "face")
        self.assertEqual(info.dim, 61)
        self.assertIn(info.default_token_source, list(info.token_sources))

    def test_stream_yields_consecutive_frames_and_closes(self):
        frames = list(self.client.stream(model="face", unpaced=True, frames=45, seed=2))
        self.assertEqual(len(frames), 45)
        self.assertEqual([f.sequence for f in frames], list(range(45)))
        self.assertTrue(all(len(f.values) == 61 for f in frames))
        self.assertTrue(all(b.time > a.time for a, b in zip(frames, frames[1:])))
        paced = list(self.client.stream(model="face", seconds=0.5))
        self.assertEqual(len(paced), 15)

    def test_pushed_tokens_are_played(self):
        s = self.client.create(model="face", mode="tokens", unpaced=True, seed=3)
        self.assertGreaterEqual(self.client.push_tokens(s.session_id, [(3, 40), (17, 40)]), 80)
        # An unpaced session makes frames ahead (up to its outbox) from its
        # fallback before the push lands; then the two segments play in order.
        tokens = [f.token for f in self.client.subscribe(s.session_id, frames=200)]
        want = [3] * 40 + [17] * 40
        starts = [i for i in range(len(tokens) - 79) if tokens[i:i + 80] == want]
        self.assertTrue(starts and starts[0] <= 100, tokens)
        self.assertGreater(self.client.close_session(s.session_id), 0)

    def test_a_face_plays_an_emotion_by_name(self):
        labels = self.client.labels("face")
        self.assertEqual(labels["actions"], {})
        self.assertIn("sad", labels["styles"])
        self.assertGreater(labels["styles"]["sad"], 0)
        s = self.client.create(model="face", style="sad", unpaced=True, seed=4)
        self.assertEqual(s.header.mode, undriven.v1.motion_pb2.MODE_AUTO_CLIPS)
        self.assertEqual(len(list(self.client.subscribe(s.session_id, frames=30))), 30)
        # Pushed by name: its frames, then the session's idle.
        self.assertEqual(self.client.push_action(s.session_id, style="happy", seconds=2), 60)
        with self.assertRaises(grpc.RpcError) as e:
            self.client.push_action(s.session_id, style="bored")
        self.assertEqual(e.exception.code(), grpc.StatusCode.INVALID_ARGUMENT)
        self.assertIn("angry, fearful, happy, sad", e.exception.details())
        self.client.close_session(s.session_id)
        with self.assertRaises(grpc.RpcError) as e:
            self.client.create(model="face", action="bow")
        self.assertEqual(e.exception.code(), grpc.StatusCode.INVALID_ARGUMENT)
        self.assertIn("no action labels", e.exception.details())

    def test_driven_channels_are_streamed_and_bad_ones_refused(self):
        s = self.client.create(model="face", seed=4)  # paced: the samples arrive in time
        names = list(s.header.feature_names)
        jaw = names.index("JawOpen")
        times = [f / 30 for f in range(9, 40)]
        pending = self.client.drive_channels(s.session_id, ["JawOpen", "MouthClose"],
                                             [[0.5, 0.05]] * len(times), time_codes=times)
        self.assertEqual(pending, len(times))
        frames = list(self.client.subscribe(s.session_id, frames=45))
        self.assertEqual(len(frames), 45)
        # Exact once caught up (at most 1.5 std of the data's change a frame before).
        driven = [f.values[jaw] for f in frames if 1.0 <= f.time < 1.5]
        self.assertTrue(driven and all(abs(v - 0.5) < 1e-6 for v in driven), driven)
        for bad, words in (((["Jaw0pen"], [[0.5]]), "unknown channel 'Jaw0pen'"),
                           ((["JawOpen"], [[float("nan")]]), "not finite"),
                           ((["JawOpen"], [[0.5, 0.2]]), "values holds 2 numbers")):
            with self.assertRaises(grpc.RpcError) as e:
                self.client.drive_channels(s.session_id, *bad)
            self.assertEqual(e.exception.code(), grpc.StatusCode.INVALID_ARGUMENT)
            self.assertIn(words, e.exception.details())
        self.client.release_channels(s.session_id)
        self.assertEqual(len(list(self.client.subscribe(s.session_id, frames=5))), 5)
        self.client.close_session(s.session_id)

    def test_unseeded_sessions_differ_and_tokens_play_from_the_first_frame(self):
        a = self.client.create(model="face", unpaced=True)
        b = self.client.create(model="face", unpaced=True)
        self.assertNotEqual(a.header.seed, 0)
        self.assertNotEqual(a.header.seed, b.header.seed)
        fa = [f.values for f in self.client.subscribe(a.session_id, frames=30)]
        fb = [f.values for f in self.client.subscribe(b.session_id, frames=30)]
        self.assertNotEqual(fa, fb)
        again = self.client.create(model="face", unpaced=True, seed=a.header.seed)
        self.assertEqual(again.header.seed, a.header.seed)
        # The same motion: the same frames up to float rounding (sessions stepped in
        # batches of other sizes round differently in the last bits).
        fc = [f.values for f in self.client.subscribe(again.session_id, frames=30)]
        self.assertLess(max(abs(x - y) for u, v in zip(fa, fc) for x, y in zip(u, v)), 1e-3)
        self.assertGreater(max(abs(x - y) for u, v in zip(fa, fb) for x, y in zip(u, v)), 0.05)
        s = self.client.create(model="face", mode="tokens", unpaced=True, tokens=[(3, 40), (17, 40)])
        tokens = [f.token for f in self.client.subscribe(s.session_id, frames=80)]
        self.assertEqual(tokens, [3] * 40 + [17] * 40)
        for x in (a, b, again, s):
            self.client.close_session(x.session_id)

    def test_drive_plays_the_script_then_ends(self):
        start = time.monotonic()
        frames = list(self.client.drive([(5, 20), (9, 20)], model="face", seed=4))
        self.assertLess(time.monotonic() - start, 15, "drive must end after the script")
        tokens = [f.token for f in frames]
        self.assertGreaterEqual(tokens.count(5), 15, tokens)
        self.assertGreaterEqual(tokens.count(9), 15, tokens)

    def test_drive_with_an_empty_script_ends(self):
        # Nothing to push: our side half-closes at once and the stream ends
        # (it used to wait forever for pushed frames that never came).
        start = time.monotonic()
        frames = list(self.client.drive([], model="face", seed=4))
        self.assertLess(time.monotonic() - start, 10, "drive([]) must end")
        self.assertLess(len(frames), 150)

    def test_catalogue_frames_encode_to_their_tokens(self):
        cat = self.client.token_catalogue("face")
        info = self.client.info("face")
        self.assertEqual(len(cat.tokens), info.codebook_size)
        frames = [list(t.frame) for t in cat.tokens[:8]]
        self.assertTrue(all(len(f) == info.dim for f in frames))
        # A token's own decoded frame is nearest to its own code.
        self.assertEqual(self.client.encode(frames, model="face"), list(range(8)))

    def test_crowd_ticks_carry_every_character_and_tokens_by_index(self):
        crowd = self.client.create_crowd(40, model="face", mode="tokens", seed=3, fps=60)
        self.assertEqual(crowd.header.count, 40)
        queued = self.client.push_crowd_tokens(crowd.crowd_id, [(7, [(5, 300)], False)])
        self.assertEqual(queued, [300])
        ticks = list(self.client.subscribe_crowd(crowd.crowd_id, ticks=12))
        self.assertEqual([t.tick for t in ticks], list(range(ticks[0].tick, ticks[0].tick + 12)))
        dim = crowd.header.stream.dim
        for t in ticks:
            self.assertEqual(len(t.values), 40)
            self.assertTrue(all(len(v) == dim for v in t.values))
            self.assertEqual(t.sequences, [t.tick] * 40)
        self.assertEqual(ticks[-1].tokens[7], 5)
        # Only characters 5..9: each tick holds those five, character 7 third.
        part = list(self.client.subscribe_crowd(crowd.crowd_id, ticks=4, first_character=5,
                                                characters=5))
        self.assertEqual(len(part), 4)
        self.assertGreater(part[0].tick, ticks[-1].tick)
        for t in part:
            self.assertEqual(len(t.values), 5)
            self.assertEqual(t.sequences, [t.tick] * 5)
            self.assertEqual(t.tokens[2], 5)
        with self.assertRaises(grpc.RpcError) as e:
            list(self.client.subscribe_crowd(crowd.crowd_id, ticks=1, first_character=38,
                                             characters=5))
        self.assertEqual(e.exception.code(), grpc.StatusCode.INVALID_ARGUMENT)
        self.assertIn("past the crowd's 40 characters", e.exception.details())
        # Characters wherever they are (the ones in view): 2, 7 and 39 only.
        seen = list(self.client.subscribe_crowd(crowd.crowd_id, ticks=3,
                                                character_indices=[2, 7, 39]))
        self.assertEqual(len(seen), 3)
        self.assertGreater(seen[0].tick, part[-1].tick)
        for t in seen:
            self.assertEqual(t.characters, [2, 7, 39])
            self.assertEqual(t.sequences, [t.tick] * 3)
            self.assertEqual(len(t.values), 3)
            self.assertEqual(t.tokens[1], 5)
        with self.assertRaises(grpc.RpcError) as e:
            list(self.client.subscribe_crowd(crowd.crowd_id, ticks=1,
                                             character_indices=[7, 2]))
        self.assertEqual(e.exception.code(), grpc.StatusCode.INVALID_ARGUMENT)
        self.assertIn("strictly ascending", e.exception.details())
        self.assertGreater(self.client.close_crowd(crowd.crowd_id), 40 * 12 - 1)
        with self.assertRaises(grpc.RpcError) as e:
            self.client.push_crowd_tokens(crowd.crowd_id, [(0, [(1, 1)], False)])
        self.assertEqual(e.exception.code(), grpc.StatusCode.NOT_FOUND)

    def test_quantized_crowd_decodes_within_half_a_step(self):
        exact = self.client.create_crowd(8, model="face", seed=9, fps=60)
        packed = self.client.create_crowd(8, model="face", seed=9, fps=60, quantize=True)
        a = list(self.client.subscribe_crowd(exact.crowd_id, ticks=4))
        b = list(self.client.subscribe_crowd(packed.crowd_id, ticks=4))
        scale = packed.header.quant_scale
        for ta, tb in zip(a, b):
            self.assertEqual(ta.tick, tb.tick)
            for va, vb in zip(ta.values, tb.values):
                for c, (x, y) in enumerate(zip(va, vb)):
                    self.assertLessEqual(abs(x - y), scale[c] / 2 + 1e-6)
        self.client.close_crowd(exact.crowd_id)
        self.client.close_crowd(packed.crowd_id)

    def test_errors_are_the_servers(self):
        with self.assertRaises(grpc.RpcError) as e:
            self.client.push_tokens("nosuchsession", [(1, 10)])
        self.assertEqual(e.exception.code(), grpc.StatusCode.NOT_FOUND)
        s = self.client.create(model="face", mode="tokens", unpaced=True)
        with self.assertRaises(grpc.RpcError) as e:
            self.client.push_tokens(s.session_id, [(9999, 10)])
        self.assertEqual(e.exception.code(), grpc.StatusCode.INVALID_ARGUMENT)
        with self.assertRaises(ValueError):
            self.client.create(mode="dance")


if __name__ == "__main__":
    unittest.main(verbosity=2)
