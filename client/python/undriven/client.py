"""A small, blocking client over the generated gRPC stubs.

Frames come as iterators of `Frame`: one per generated frame, in order, with
its sequence number, time code (seconds), token and raw feature values in
the header's order (`Client.info(model).feature_names`).
"""
import array
import collections
import queue
import secrets
import sys
import threading
import time
from typing import Dict, Iterable, Iterator, List, NamedTuple, Optional, Sequence, Tuple

import grpc

from undriven.v1 import motion_pb2, motion_pb2_grpc

_MODES = {
    "default": motion_pb2.MODE_UNSPECIFIED,
    "random": motion_pb2.MODE_AUTO_RANDOM,
    "ar": motion_pb2.MODE_AUTO_AUTOREGRESSIVE,
    "clips": motion_pb2.MODE_AUTO_CLIPS,
    "tokens": motion_pb2.MODE_TOKENS,
}
_DRAWS = {
    "default": motion_pb2.TOKEN_DRAW_UNSPECIFIED,
    "uniform": motion_pb2.TOKEN_DRAW_UNIFORM,
    "data_frequency": motion_pb2.TOKEN_DRAW_DATA_FREQUENCY,
}


# Stream ends worth resuming (the replica or the path to it went away); see
# client/resume.h, which this follows.
_BREAKS = {grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.INTERNAL, grpc.StatusCode.CANCELLED,
           grpc.StatusCode.DEADLINE_EXCEEDED}


class ResumeEvent(NamedTuple):
    old_session: str
    new_session: str
    cause: str
    next_sequence: int
    without_frames: float  # seconds from the last frame before the break to the first after
    attempts: int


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


class CrowdTick(NamedTuple):
    """One tick of a crowd: every streamed character's frame, in character order."""
    tick: int
    sequences: List[int]       # per character: first_sequences[i] + tick
    tokens: List[int]
    model_versions: List[int]
    values: List[List[float]]  # per character, raw values in feature order
    characters: List[int]      # which character each entry is


def decode_crowd_frames(header, frames) -> List[List[float]]:
    """The values of one CrowdFrames message, per character (16-bit decoded)."""
    dim = header.stream.dim
    n = frames.characters
    if frames.first_character + n > header.count:
        raise ValueError(f"CrowdFrames: characters past the crowd of {header.count}")
    idx = frames.character_indices
    if idx and (len(idx) != n or any(b <= a for a, b in zip(idx, idx[1:]))
                or idx[-1] >= header.count):
        raise ValueError(f"CrowdFrames.character_indices: {list(idx)[:8]}... is not {n} "
                         f"ascending characters of the crowd of {header.count}")
    if header.encoding == motion_pb2.CROWD_ENCODING_UINT16:
        raw = frames.quantized
        if len(raw) != 2 * n * dim:
            raise ValueError(f"CrowdFrames.quantized: {len(raw)} bytes, not {2 * n * dim}")
        off, scale = header.quant_offset, header.quant_scale
        q = array.array("H", raw)  # uint16 little-endian on the wire
        if sys.byteorder == "big":
            q.byteswap()
        return [[off[c] + scale[c] * q[i * dim + c] for c in range(dim)] for i in range(n)]
    if len(frames.values) != n * dim:
        raise ValueError(f"CrowdFrames.values: {len(frames.values)} values, not {n * dim}")
    v = frames.values
    return [list(v[i * dim:(i + 1) * dim]) for i in range(n)]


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
                 clip_frames=0, top_k=0, temperature=0.0,
                 tokens=(), action="", style="") -> motion_pb2.CreateSessionRequest:
        if mode not in _MODES:
            raise ValueError(f"mode must be one of {sorted(_MODES)}, got {mode!r}")
        if draw not in _DRAWS:
            raise ValueError(f"draw must be one of {sorted(_DRAWS)}, got {draw!r}")
        return motion_pb2.CreateSessionRequest(model=model, mode=_MODES[mode],
                                               token_draw=_DRAWS[draw], seed=seed, fps=fps,
                                               unpaced=unpaced, clip_frames=clip_frames,
                                               top_k=top_k, temperature=temperature,
                                               action=action, style=style,
                                               initial_tokens=[motion_pb2.TokenSegment(
                                                   token=t, frames=n) for t, n in tokens])

    def create(self, **kw) -> motion_pb2.CreateSessionResponse:
        """A new session (model, mode, draw, seed, fps, unpaced, clip_frames, top_k,
        temperature; tokens: [(token, frames), ...] played from the first frame, mode "tokens";
        action / style: play takes of that label, e.g. action="walk", style="tired" -- a face's
        emotion is its style -- listed by labels()).
        seed 0 (the default): the server picks one, returned as the header's seed."""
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

    def labels(self, model: str = "") -> Dict[str, Dict[str, float]]:
        """The actions and styles the model plays: {"actions": {name: share}, "styles": ...}."""
        info = self.info(model)
        return {"actions": {l.name: l.share for l in info.actions},
                "styles": {l.name: l.share for l in info.styles}}

    def push_action(self, session_id: str, action: str = "", style: str = "",
                    seconds: float = 0.0) -> int:
        """Plays an action (and/or style) now for `seconds` (0: once through one take), then
        the session's idle again; returns the frames it plays. An unknown name raises
        grpc.RpcError INVALID_ARGUMENT listing the model's labels."""
        req = motion_pb2.PushActionRequest(session_id=session_id, action=action, style=style,
                                           seconds=seconds)
        return self._stub.PushAction(req, timeout=self._timeout, metadata=self._metadata).frames

    def drive_channels(self, session_id: str, names: Sequence[str],
                       frames: Sequence[Sequence[float]],
                       time_codes: Optional[Sequence[float]] = None,
                       hold_seconds: float = 0.0) -> int:
        """Drives the channels `names` (the header's feature_names) of a session with `frames`
        (one row of len(names) raw values per sample) at `time_codes` (seconds on the stream's
        clock, as Frame.time; None: one row for the next frame made). The frames streamed
        carry these values (after a catch-up of a few frames with no jump) and the rest is
        generated around them; a channel with no newer sample is held `hold_seconds` (0: 0.5),
        then generated again. Returns the samples waiting. An unknown channel, a wrong count,
        a value that is not finite or time codes going backwards raise grpc.RpcError
        INVALID_ARGUMENT naming it; the session goes on."""
        values = [float(v) for row in frames for v in row]
        req = motion_pb2.PushChannelsRequest(
            session_id=session_id, channels=list(names), values=values,
            time_codes=list(time_codes or []), hold_seconds=hold_seconds)
        return self._stub.PushChannels(req, timeout=self._timeout,
                                       metadata=self._metadata).pending_samples

    def release_channels(self, session_id: str) -> None:
        """Stops driving: generation takes every driven channel back from where it is."""
        self._stub.PushChannels(motion_pb2.PushChannelsRequest(session_id=session_id,
                                                               release=True),
                                timeout=self._timeout, metadata=self._metadata)

    def close_session(self, session_id: str) -> int:
        return self._stub.CloseSession(motion_pb2.CloseSessionRequest(session_id=session_id),
                                       timeout=self._timeout,
                                       metadata=self._metadata).frames_generated

    def create_crowd(self, count: int, quantize: bool = False, characters=(),
                     **kw) -> motion_pb2.CreateCrowdResponse:
        """A crowd of `count` characters over one stream; `kw` as create() (every character's
        settings); `characters`: CrowdCharacter overrides (index, seed, mode, resume)."""
        req = motion_pb2.CreateCrowdRequest(
            defaults=self._request(**kw), count=count, characters=list(characters),
            encoding=(motion_pb2.CROWD_ENCODING_UINT16 if quantize
                      else motion_pb2.CROWD_ENCODING_FLOAT))
        return self._stub.CreateCrowd(req, timeout=self._timeout, metadata=self._metadata)

    def subscribe_crowd(self, crowd_id: str, ticks: Optional[int] = None,
                        first_character: int = 0, characters: int = 0,
                        character_indices: Optional[Sequence[int]] = None
                        ) -> Iterator[CrowdTick]:
        """The crowd's ticks, whole (every streamed character once, in order); stops after
        `ticks`. Streams characters [first_character, first_character + characters)
        (characters 0: to the last), or exactly `character_indices` (strictly ascending;
        the range then left at 0, 0); a CrowdTick then holds just those."""
        named = list(character_indices or [])
        call = self._stub.SubscribeCrowd(
            motion_pb2.SubscribeCrowdRequest(crowd_id=crowd_id, first_character=first_character,
                                             characters=characters, character_indices=named),
            metadata=self._metadata)
        header = None
        expect = None  # the characters of a whole tick, in order
        n = 0
        parts = None
        try:
            for m in call:
                kind = m.WhichOneof("kind")
                if kind == "header":
                    header = m.header
                    end = first_character + characters if characters else header.count
                    expect = named or list(range(first_character, end))
                elif kind == "frames":
                    f = m.frames
                    got = (list(f.character_indices) if f.character_indices
                           else list(range(f.first_character, f.first_character + f.characters)))
                    if parts is None:
                        parts = CrowdTick(f.tick, [], [], [], [], [])
                    at = len(parts.characters)
                    if f.tick != parts.tick or got != expect[at:at + len(got)]:
                        raise ValueError(f"crowd stream: tick {f.tick} from character "
                                         f"{f.first_character} does not continue the last")
                    parts.values.extend(decode_crowd_frames(header, f))
                    parts.tokens.extend(f.tokens)
                    parts.model_versions.extend(f.model_versions)
                    parts.characters.extend(got)
                    if len(parts.characters) == len(expect):
                        parts.sequences.extend(header.first_sequences[c] + f.tick
                                               for c in expect)
                        yield parts
                        parts = None
                        n += 1
                        if ticks is not None and n >= ticks:
                            return
                elif kind == "status":
                    return
        finally:
            call.cancel()

    def push_crowd_tokens(self, crowd_id: str, pushes) -> List[int]:
        """`pushes`: (character, [(token, frames), ...], replace) triples; returns each
        character's queued frames after its push."""
        req = motion_pb2.PushCrowdTokensRequest(crowd_id=crowd_id, pushes=[
            motion_pb2.CharacterTokens(
                character=c, replace=r,
                segments=[motion_pb2.TokenSegment(token=t, frames=f) for t, f in segs])
            for c, segs, r in pushes])
        return list(self._stub.PushCrowdTokens(req, timeout=self._timeout,
                                               metadata=self._metadata).queued_frames)

    def close_crowd(self, crowd_id: str) -> int:
        return self._stub.CloseCrowd(motion_pb2.CloseCrowdRequest(crowd_id=crowd_id),
                                     timeout=self._timeout,
                                     metadata=self._metadata).frames_generated

    def stream(self, seconds: Optional[float] = None, frames: Optional[int] = None,
               resume: bool = False, on_resume=None, give_up: float = 60.0,
               **kw) -> Iterator[Frame]:
        """Creates a session, yields its frames (`seconds` of motion, `frames`, or until the
        caller stops iterating) and closes it.

        `resume=True`: the session outlives its replica behind a proxy (deploy/nginx): calls
        carry an `x-undriven-session-key`, and when the stream breaks the session is created
        again from the frames already received (initial_frames, first_sequence, the token it
        was on), so sequence numbers and time codes go on without a gap; `on_resume` gets a
        ResumeEvent each time."""
        if resume:
            yield from self._resumable(seconds, frames, on_resume, give_up, **kw)
            return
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

    def _resumable(self, seconds, frames, on_resume, give_up, **kw) -> Iterator[Frame]:
        key = secrets.token_hex(16)
        req = self._request(**kw)

        def md(attempt):
            return self._metadata + (("x-undriven-session-key",
                                      key if attempt == 0 else f"{key}.{attempt}"),)
        attempt = 0
        s = self._stub.CreateSession(req, timeout=self._timeout, metadata=md(0))
        session, h = s.session_id, s.header
        if req.seed == 0:
            req.seed = h.seed  # the server's pick: resumes derive theirs from it
        fps = h.fps or 30.0
        window = self.info(h.model_name).window
        limit = frames if seconds is None else int(round(seconds * fps))
        last = collections.deque(maxlen=window)
        next_seq, last_time, offset, n = 0, None, 0.0, 0
        last_token, run = -1, 0
        pending = None  # (old session, cause, when the last frame came, attempts)
        last_at = time.monotonic()
        try:
            while True:
                call = self._stub.Subscribe(motion_pb2.SubscribeRequest(session_id=session),
                                            metadata=md(attempt))
                cause = None
                try:
                    for m in call:
                        kind = m.WhichOneof("kind")
                        if kind == "status":
                            if m.status.code == grpc.StatusCode.UNAVAILABLE.value[0]:
                                cause = f"UNAVAILABLE: {m.status.message}"
                            break
                        if kind != "chunk":
                            continue
                        c = m.chunk
                        for i in range(len(c.time_codes)):
                            seq = c.first_sequence + i
                            if seq < next_seq:
                                continue
                            if pending is not None:
                                if on_resume is not None:
                                    on_resume(ResumeEvent(pending[0], session, pending[1], seq,
                                                          time.monotonic() - pending[2],
                                                          pending[3]))
                                if last_time is not None:
                                    offset = last_time + 1.0 / fps - c.time_codes[i]
                                pending = None
                            values = list(c.values[i * h.dim:(i + 1) * h.dim])
                            f = Frame(seq, c.time_codes[i] + offset, c.tokens[i], values,
                                      c.model_version)
                            last.append(values)
                            run = run + 1 if f.token == last_token else 1
                            last_token, next_seq, last_time = f.token, seq + 1, f.time
                            last_at = time.monotonic()
                            yield f
                            n += 1
                            if limit is not None and n >= limit:
                                return
                except grpc.RpcError as e:
                    if e.code() not in _BREAKS:
                        raise
                    cause = f"{e.code().name}: {e.details()}"
                finally:
                    call.cancel()
                if cause is None:
                    return  # the session ended (closed, or an error that is the answer)
                # Create it again, through the proxy, from what we have.
                r = motion_pb2.CreateSessionRequest()
                r.CopyFrom(req)
                r.first_sequence = next_seq
                r.seed = (req.seed ^ (next_seq * 0x9E3779B97F4A7C15)) & (2 ** 64 - 1)
                r.initial_frames.extend(v for f in last for v in f)
                if last_token >= 0 and req.mode != motion_pb2.MODE_TOKENS:
                    r.mode, r.fallback_mode = motion_pb2.MODE_TOKENS, req.mode
                deadline, backoff, tries = time.monotonic() + give_up, 0.05, 0
                while True:
                    attempt += 1
                    tries += 1
                    try:
                        s2 = self._stub.CreateSession(r, timeout=1.0, metadata=md(attempt))
                        break
                    except grpc.RpcError as e:
                        if e.code() not in _BREAKS or time.monotonic() > deadline:
                            raise
                        time.sleep(backoff)
                        backoff = min(1.0, backoff * 2)
                if last_token >= 0:  # finish the token it was on, then its own mode
                    clip = req.clip_frames or 20
                    self._stub.PushTokens(motion_pb2.PushTokensRequest(
                        session_id=s2.session_id, replace=True,
                        segments=[motion_pb2.TokenSegment(token=last_token,
                                                          frames=max(1, clip - run))]),
                        timeout=self._timeout, metadata=md(attempt))
                pending = (session, cause, last_at, tries)
                session = s2.session_id
        finally:
            try:
                self._stub.CloseSession(motion_pb2.CloseSessionRequest(session_id=session),
                                        timeout=self._timeout, metadata=md(attempt))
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
