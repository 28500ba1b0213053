"""A small, blocking client over the generated gRPC stubs.

Frames come as iterators of `Frame`: one per generated frame, in order, with
its sequence number, time code (seconds), token and raw feature values in
the header's order (`Client.info(model).feature_names`).
"""
import queue
import threading
from typing import Iterable, Iterator, List, NamedTuple, Optional, Sequence, Tuple

import grpc

from undriven.v1 import motion_pb2, motion_pb2_grpc

_MODES = {
    "default": motion_pb2.MODE_UNSPECIFIED,
    "random": motion_pb2.MODE_AUTO_RANDOM,
    "ar": motion_pb2.MODE_AUTO_AUTOREGRESSIVE,
    "tokens": motion_pb2.MODE_TOKENS,
}
_DRAWS = {
    "default": motion_pb2.TOKEN_DRAW_UNSPECIFIED,
    "uniform": motion_pb2.TOKEN_DRAW_UNIFORM,
    "data_frequency": motion_pb2.TOKEN_DRAW_DATA_FREQUENCY,
}


class Frame(NamedTuple):
    sequence: int
    time: float
    token: int
    values: List[float]
    model_version: int


def _frames(messages, limit: Optional[int]) -> Iterator[Frame]:
    """Frames of a FrameStreamMessage stream; stops after `limit` frames."""
    n = 0
    dim = 0
    for m in messages:
        kind = m.WhichOneof("kind")
        if kind == "header":
            dim = m.header.dim
        elif kind == "chunk":
            c = m.chunk
            for i in range(len(c.time_codes)):
                yield Frame(c.first_sequence + i, c.time_codes[i], c.tokens[i],
                            list(c.values[i * dim:(i + 1) * dim]), c.model_version)
                n += 1
                if limit is not None and n >= limit:
                    return
        elif kind == "status":
            return


class Client:
    """Connection to one server. `api_key`: sent as `authorization: Bearer`;
    `tls_ca` (PEM bytes or path): TLS, with `tls_cert` / `tls_key` for mTLS."""

    def __init__(self, target: str, api_key: Optional[str] = None, tls_ca=None, tls_cert=None,
                 tls_key=None, timeout: float = 10.0):
        def read(x):
            if x is None or isinstance(x, bytes):
                return x
            with open(x, "rb") as f:
                return f.read()

        if tls_ca is not None or tls_cert is not None:
            creds = grpc.ssl_channel_credentials(read(tls_ca), read(tls_key), read(tls_cert))
            self._channel = grpc.secure_channel(target, creds)
        else:
            self._channel = grpc.insecure_channel(target)
        self._stub = motion_pb2_grpc.MotionServiceStub(self._channel)
        self._metadata = (("authorization", f"Bearer {api_key}"),) if api_key else ()
        self._timeout = timeout

    def close(self):
        self._channel.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def info(self, model: str = "") -> motion_pb2.ModelInfo:
        return self._stub.GetModelInfo(motion_pb2.GetModelInfoRequest(model=model),
                                       timeout=self._timeout, metadata=self._metadata)

    def token_catalogue(self, model: str = "", top: int = 3) -> motion_pb2.TokenCatalogue:
        """Every token's decoded frame (`.tokens[t].frame`, feature order), its share of
        the training frames and its strongest blendshapes (faces) or root summary (bodies)."""
        return self._stub.GetTokenCatalogue(
            motion_pb2.GetTokenCatalogueRequest(model=model, top=top),
            timeout=self._timeout, metadata=self._metadata)

    def encode(self, frames: Sequence[Sequence[float]], model: str = "") -> List[int]:
        """The token of each frame (raw values in the model's feature order): what to push
        to make the character look like these frames."""
        flat = [float(v) for f in frames for v in f]
        r = self._stub.EncodeFrames(motion_pb2.EncodeFramesRequest(model=model, values=flat),
                                    timeout=self._timeout, metadata=self._metadata)
        return list(r.tokens)

    @staticmethod
    def _request(model="", mode="default", draw="default", seed=0, fps=0.0, unpaced=False,
                 clip_frames=0, top_k=0) -> motion_pb2.CreateSessionRequest:
        if mode not in _MODES:
            raise ValueError(f"mode must be one of {sorted(_MODES)}, got {mode!r}")
        if draw not in _DRAWS:
            raise ValueError(f"draw must be one of {sorted(_DRAWS)}, got {draw!r}")
        return motion_pb2.CreateSessionRequest(model=model, mode=_MODES[mode],
                                               token_draw=_DRAWS[draw], seed=seed, fps=fps,
                                               unpaced=unpaced, clip_frames=clip_frames,
                                               top_k=top_k)

    def create(self, **kw) -> motion_pb2.CreateSessionResponse:
        """A new session (model, mode, draw, seed, fps, unpaced, clip_frames, top_k)."""
        return self._stub.CreateSession(self._request(**kw), timeout=self._timeout,
                                        metadata=self._metadata)

    def subscribe(self, session_id: str, frames: Optional[int] = None) -> Iterator[Frame]:
        """The session's frames; `frames`: stop (and cancel the stream) after that many."""
        call = self._stub.Subscribe(motion_pb2.SubscribeRequest(session_id=session_id),
                                    metadata=self._metadata)
        try:
            yield from _frames(call, frames)
        finally:
            call.cancel()

    def push_tokens(self, session_id: str, segments: Sequence[Tuple[int, int]],
                    replace: bool = False) -> int:
        """Queues (token, frames) segments; returns the frames still queued."""
        req = motion_pb2.PushTokensRequest(
            session_id=session_id, replace=replace,
            segments=[motion_pb2.TokenSegment(token=t, frames=f) for t, f in segments])
        return self._stub.PushTokens(req, timeout=self._timeout,
                                     metadata=self._metadata).queued_frames

    def close_session(self, session_id: str) -> int:
        return self._stub.CloseSession(motion_pb2.CloseSessionRequest(session_id=session_id),
                                       timeout=self._timeout,
                                       metadata=self._metadata).frames_generated

    def stream(self, seconds: Optional[float] = None, frames: Optional[int] = None,
               **kw) -> Iterator[Frame]:
        """Creates a session, yields its frames (`seconds` of motion, `frames`, or until the
        caller stops iterating) and closes it."""
        s = self.create(**kw)
        limit = frames
        if seconds is not None:
            limit = int(round(seconds * s.header.fps))
        try:
            yield from self.subscribe(s.session_id, limit)
        finally:
            try:
                self.close_session(s.session_id)
            except grpc.RpcError:
                pass

    def drive(self, segments: Iterable[Tuple[int, int]], frames: Optional[int] = None,
              **kw) -> Iterator[Frame]:
        """One Drive stream: a token-mode session fed `segments` (any iterable, consumed as
        the stream runs) while its frames are yielded. When `segments` is exhausted the
        pushed frames play out, then our side closes and the server ends the session."""
        kw.setdefault("mode", "tokens")
        create = self._request(**kw)
        played = threading.Event()
        fed = threading.Event()  # every segment is queued (pushed[0] is final)
        pushed = [0]
        requests: "queue.Queue" = queue.Queue()

        def feed():
            requests.put(motion_pb2.DriveRequest(create=create))
            for t, f in segments:
                requests.put(motion_pb2.DriveRequest(push=motion_pb2.PushTokensRequest(
                    segments=[motion_pb2.TokenSegment(token=t, frames=f)])))
                pushed[0] += f
            fed.set()
            requests.put(None)

        def gen():
            while True:
                r = requests.get()
                if r is None:
                    played.wait()  # half-close only after the pushed frames played
                    return
                yield r

        threading.Thread(target=feed, daemon=True).start()
        call = self._stub.Drive(gen(), metadata=self._metadata)
        n = 0
        try:
            for f in _frames(call, None):
                n += 1
                if frames is not None and n > frames:
                    break
                yield f
                if fed.is_set() and n >= pushed[0]:
                    played.set()  # nothing pushed (an empty script) ends at once
        finally:
            played.set()
            call.cancel()
