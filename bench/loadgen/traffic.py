"""What the generator sends: its specification, the sample values and times every
stream shares, and the frames as they go on the wire (service.streaming.wire)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from service.streaming import wire

FS_HZ = 100.0  # nominal sample rate of the generated streams (t_s = index / FS_HZ)
POOL = 1 << 16  # generated values are slices of one pool of this many mg values
CHUNK_SAMPLES = 2048  # a stream encodes its frames in chunks of about this many samples


@dataclass
class LoadSpec:
    """One load: N streams of frames of `frame` samples for `duration_s` seconds."""

    streams: int = 64
    frame: int = 256
    fmt: str = "binary"  # "binary" | "json"
    denoise: str = "off"  # "off" | "causal" | "lag"
    rate_hz: float | None = None  # samples/s per stream; None: as fast as answered
    in_flight: int = 4  # frames pipelined per stream (unpaced); a cap when paced
    duration_s: float = 10.0
    processes: int = 2
    verify_every: int = 16  # off: keep every k-th frame for the /compensate check
    verify_streams: int = 2  # lag/causal: streams kept whole for the replay check
    echo: bool = False  # the server is the echo: check bookkeeping only
    connect_concurrency: int = 32  # per process


def fleet_load(streams: int, frame: int, duration_s: float, **options) -> LoadSpec:
    """`streams` devices at 100 Hz (a fleet's pace) in binary frames of `frame` samples,
    up to 8 frames in flight each."""
    return LoadSpec(
        streams=streams, frame=frame, rate_hz=100.0, in_flight=8, duration_s=duration_s, **options
    )


@dataclass
class StreamResult:
    sid: int
    frames_sent: int = 0
    frames_answered: int = 0
    samples_sent: int = 0
    samples_answered: int = 0
    first_send: float = 0.0
    last_answer: float = 0.0
    errors: list[str] = field(default_factory=list)
    kept: list[tuple[int, list[float], list[float]]] = field(default_factory=list)
    whole: tuple[list, list] | None = None  # lag: (frames' sample counts, answered x)


def make_pool() -> np.ndarray:
    """The POOL mg values every stream's samples are taken from (the same in every run)."""
    return np.round(np.random.default_rng(12345).normal(-3.0, 1.5, POOL), 6)


def stream_values(index: np.ndarray, sid: int, pool: np.ndarray) -> np.ndarray:
    return pool[(index + 7919 * sid) % POOL]


def frames_per_chunk(frame: int) -> int:
    """Frames a stream encodes per numpy pass: up to 64, about CHUNK_SAMPLES samples."""
    return max(1, min(64, CHUNK_SAMPLES // frame))


class SampleTimes:
    """The sample times idx / FS_HZ (idx = 0, 1, 2, …) that every stream sends, shared by
    the streams of a process: as one buffer of little-endian float64 bytes and as one list
    of Python floats, each built on first use and grown by doubling.

    An answer's times are checked against a slice of these (bytes for a binary answer,
    floats for a JSON one) instead of numpy work per frame. Computed as `frame_samples`
    computes them (int64 arange / FS_HZ, correctly rounded), so equal means bit-equal."""

    def __init__(self, initial: int = 1 << 12) -> None:
        self.initial = initial
        self._raw = b""
        self._floats: list[float] = []

    def _size(self, have: int, end: int) -> int:
        n = max(have, self.initial)
        while n < end:
            n *= 2
        return n

    def raw(self, start: int, end: int) -> bytes:
        """Times start … end-1 as little-endian float64 bytes."""
        if 8 * end > len(self._raw):
            n = self._size(len(self._raw) // 8, end)
            self._raw = (np.arange(n) / FS_HZ).astype("<f8", copy=False).tobytes()
        return self._raw[8 * start : 8 * end]

    def floats(self, start: int, end: int) -> list[float]:
        """Times start … end-1 as Python floats."""
        if end > len(self._floats):
            self._floats = (np.arange(self._size(len(self._floats), end)) / FS_HZ).tolist()
        return self._floats[start:end]


SAMPLE_TIMES = SampleTimes()  # per process (the client processes are spawned)

#: A column of an answer: the raw little-endian float64 bytes of a binary answer (bytes, or
#: a memoryview of 8-byte items) or the floats of a JSON answer.
Column = bytes | memoryview | list[float]


def column_array(column: Column) -> np.ndarray:
    """A column as float64 numpy (only for the answers whose values are kept)."""
    if isinstance(column, list):
        return np.asarray(column, dtype=np.float64)
    return np.frombuffer(bytes(column), dtype="<f8")


class FrameCodec:
    """One stream's frames: encoded as sent, answers decoded."""

    def __init__(self, spec: LoadSpec, sid: int, pool: np.ndarray) -> None:
        self.spec, self.sid, self.pool = spec, sid, pool
        # the encoded chunk of frames (see encode): its number and its frames
        self._per_chunk = frames_per_chunk(spec.frame)
        self._chunk = -1
        self._frames: list[bytes] = []  # binary
        self._t_lists: list[list[float]] = []  # JSON
        self._x_lists: list[list[float]] = []

    def frame_samples(self, seq: int) -> tuple[np.ndarray, np.ndarray]:
        """(t, x) of frame `seq`: the reference for what is sent and kept."""
        idx = np.arange(seq * self.spec.frame, (seq + 1) * self.spec.frame)
        return idx / FS_HZ, stream_values(idx, self.sid, self.pool)

    def _encode_chunk(self, chunk: int) -> None:
        """Frames chunk·k … chunk·k + k-1 in one numpy pass: per frame, only a slice (binary)
        or a json.dumps of ready lists (JSON) is left. Same numbers as `frame_samples`:
        the elementwise formulas do not depend on how many samples one call covers."""
        frame, k = self.spec.frame, self._per_chunk
        first = chunk * k
        idx = np.arange(first * frame, (first + k) * frame)
        t = (idx / FS_HZ).reshape(k, frame)
        x = stream_values(idx, self.sid, self.pool).reshape(k, frame)
        if self.spec.fmt == "binary":
            self._frames = wire.encode_many(first, np.stack([t, x], axis=-1))
        else:
            self._t_lists, self._x_lists = t.tolist(), x.tolist()
        self._chunk = chunk

    def encode(self, seq: int) -> bytes | str:
        """Frame `seq` as sent: binary (service.streaming.wire: rows [t, x]) or
        a JSON `samples` message. Any seq; the chunk is re-encoded when seq leaves it."""
        chunk, i = divmod(seq, self._per_chunk)
        if chunk != self._chunk:
            self._encode_chunk(chunk)
        if self.spec.fmt == "binary":
            return self._frames[i]
        return json.dumps(
            {"type": "samples", "seq": seq, "t_s": self._t_lists[i], "x": self._x_lists[i]},
            separators=(",", ":"),
        )

    def decode(self, reply: bytes | str) -> tuple[int, Column, Column] | None:
        """(seq, t, x) of a data answer; None for a control message (model switch).

        Binary: t is the bytes of the t column and x a memoryview of the x column (8-byte
        items), both raw little-endian float64, so that no numpy call is made per frame.
        JSON: the parsed lists of floats."""
        if isinstance(reply, bytes):
            try:
                seq, (t, x) = wire.column_views(reply, 2)
            except wire.FrameError as exc:
                raise RuntimeError(f"binary answer: {exc}") from exc
            return seq, t.tobytes(), x
        message = json.loads(reply)
        kind = message.get("type")
        if kind == "model":
            return None
        if kind == "error":
            raise RuntimeError(f"server error {message.get('status')}: {message.get('detail')}")
        if kind not in ("compensated", "samples"):
            raise RuntimeError(f"unexpected message {kind!r}")
        seq, t, x = int(message["seq"]), message["t_s"], message["x"]
        if not isinstance(t, list) or not isinstance(x, list) or len(t) != len(x):
            raise RuntimeError(f"answer {seq}: t_s and x are not two lists of the same length")
        return seq, t, x
