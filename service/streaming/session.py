"""One stream's data phase without I/O: `StreamSession.handle(frame) -> Answer`.

After the start message (handled by the WebSocket, which authenticates and loads the model),
every client frame goes through `handle`: a binary frame (service.streaming.wire) or a JSON text
message (`samples`, `flush`, `stop`). The answer holds the frames to send back and,
after `stop`, the close code; a fault raises `Close`, whose status and detail the socket
sends as an error message before closing. The WebSocket handler, the handler benchmark
and the tests all drive a stream through this one unit.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import orjson

from models.streaming import StreamCompensator
from models.units import from_mg, to_mg
from service.platform.metrics import FrameTally
from service.schemas.stream import CloseCode, ModelMessage, StartMessage
from service.serving.cache import LoadedModel
from service.streaming import wire

#: Frames up to this many samples (denoise off) are compensated on the event loop; bigger
#: ones in a worker thread (`StreamSession.inline_bytes`).
INLINE_SAMPLES = 4096
#: Denoised frames (causal, lag) up to this many samples too: their window is at most
#: 2 G + 1024 samples, well under a millisecond of work, and the hop to a thread (plus the
#: GIL handover) costs more than the denoising itself (bench/bench_load.py).
INLINE_DENOISED_SAMPLES = 1024


class Close(Exception):
    """End the stream: send an error message (when `status`), then close with `code`;
    `retry_after_s`, when given, tells the client how long to wait before starting again."""

    def __init__(
        self,
        code: int,
        status: int | None = None,
        detail: str = "",
        retry_after_s: int | None = None,
    ) -> None:
        super().__init__(detail)
        self.code, self.status, self.detail = code, status, detail
        self.retry_after_s = retry_after_s


def invalid(detail: str) -> Close:
    return Close(CloseCode.INVALID, 422, detail)


@dataclass(slots=True)
class Answer:
    """What to send back for one client frame, in order, then whether to close."""

    frames: tuple[str | bytes, ...] = ()
    close: int | None = None


def check_size(frame: str | bytes, max_bytes: int) -> None:
    """Close with 413 when a frame is larger than `max_bytes` (text: as UTF-8)."""
    n = len(frame)
    if n > max_bytes or (
        isinstance(frame, str) and 4 * n > max_bytes and len(frame.encode()) > max_bytes
    ):
        raise Close(CloseCode.TOO_BIG, 413, f"frame larger than {max_bytes} bytes")


def parse_json(text: str) -> dict:
    """A text message as a JSON object, or Close 1007."""
    try:
        message = orjson.loads(text)
    except orjson.JSONDecodeError:
        try:  # what orjson refuses and the standard accepts (NaN literals, huge integers)
            message = json.loads(text)
        except ValueError as exc:
            raise invalid(f"invalid JSON: {exc}") from exc
    if not isinstance(message, dict):
        raise invalid("a text message must be a JSON object")
    return message


class StreamSession:
    """One stream after its start message: frames in, answers out, no I/O."""

    def __init__(self, start: StartMessage, loaded: LoadedModel, max_frame_bytes: int) -> None:
        try:
            self.sc = StreamCompensator(
                loaded.model, axes=start.axes, denoise=start.denoise, anchor_s=start.anchor_s
            )
        except ValueError as exc:
            raise invalid(str(exc)) from exc
        self.start = start
        self.loaded = loaded
        self.max_frame_bytes = max_frame_bytes
        self.binary = start.format == "binary"
        self.n_columns = self.sc.n_columns
        self._converts = start.unit != "mg"
        inline = INLINE_SAMPLES if start.denoise == "off" else INLINE_DENOISED_SAMPLES
        #: frames up to this many bytes are cheap enough for the event loop
        self.inline_bytes = wire.frame_bytes(inline, self.n_columns)
        self.last_seq = 0
        self.frames = 0
        self.tally = FrameTally()

    @property
    def version(self) -> int:
        return self.loaded.version

    def handle(self, frame: str | bytes) -> Answer:
        """The answer to one client frame (Close on a fault)."""
        check_size(frame, self.max_frame_bytes)
        if isinstance(frame, bytes):
            return self._binary(frame)
        message = parse_json(frame)
        kind = message.get("type")
        if kind == "samples":
            return self._samples(message)
        if kind == "flush":
            return Answer((self._encode(self._seq(message, self.last_seq), self.sc.flush().rows),))
        if kind == "stop":
            out = self.sc.flush().rows
            seq = self._seq(message, self.last_seq)
            return Answer((self._encode(seq, out),) if len(out) else (), close=CloseCode.NORMAL)
        raise Close(CloseCode.UNSUPPORTED, 400, f"unexpected message type {kind!r} in a stream")

    def switch(self, loaded: LoadedModel) -> str:
        """Use `loaded` from the next frame on (ValueError if the stream cannot); returns
        the `model` message to send first."""
        self.sc.set_model(loaded.model)
        self.loaded = loaded
        return ModelMessage(type="model", model_version=loaded.version).model_dump_json()

    # ------------------------------------------------------------------ frames

    def _binary(self, data: bytes) -> Answer:
        if not self.binary:
            raise Close(CloseCode.UNSUPPORTED, 400, "this stream's data frames are JSON text")
        try:
            seq, rows = wire.decode(data, self.n_columns)
        except wire.FrameError as exc:
            temp = ", temp_c" if self.loaded.uses_temperature else ""
            raise invalid(
                f"a binary frame is a uint64 seq then rows of {self.n_columns} float64 "
                f"[t_s, {', '.join(self.start.axes)}{temp}]"
            ) from exc
        if self._converts:
            axes = slice(1, 1 + len(self.start.axes))
            rows = rows.copy()
            rows[:, axes] = self._to_mg(rows[:, axes])
        started = time.perf_counter()
        try:
            out = self.sc.push_rows(rows)
        except ValueError as exc:
            raise invalid(str(exc)) from exc
        self._count(rows.shape[0], started)
        self.last_seq = seq
        return Answer((self._encode(seq, out),))

    def _samples(self, message: dict) -> Answer:
        if self.binary:
            raise Close(CloseCode.UNSUPPORTED, 400, "this stream's data frames are binary")
        seq = self._seq(message)
        try:
            t = np.asarray(message.get("t_s"), dtype=np.float64)
            values = {}
            for axis in self.start.axes:
                if axis not in message:
                    raise ValueError(f"the frame has no values for axis {axis!r}")
                values[axis] = self._to_mg(np.asarray(message[axis], dtype=np.float64))
            temperature = None
            if self.loaded.uses_temperature:
                if message.get("temperature_c") is None:
                    raise ValueError("this model uses temperature: every frame needs temperature_c")
                temperature = np.asarray(message["temperature_c"], dtype=np.float64)
        except (ValueError, TypeError) as exc:
            raise invalid(f"invalid samples frame: {exc}") from exc
        if t.ndim != 1:
            raise invalid("t_s must be a list of numbers")
        started = time.perf_counter()
        try:
            out = self.sc.push(t, values, temperature_c=temperature)
        except ValueError as exc:
            raise invalid(str(exc)) from exc
        self._count(len(t), started)
        self.last_seq = seq
        return Answer((self._encode(seq, out.rows),))

    def _encode(self, seq: int, rows: np.ndarray) -> str | bytes:
        """An answer frame of compensated rows [t, axes (mg)…] in the stream's format
        and unit."""
        if self._converts:
            rows = rows.copy()
            rows[:, 1:] = from_mg(rows[:, 1:], self.start.unit, self.start.lsb_per_g)
        if self.binary:
            return wire.encode(seq, rows)
        values = rows[:, 1:]
        if not math.isfinite(np.add.reduce(values, axis=None)) and not np.isfinite(values).all():
            # inputs near the float64 limit: JSON has no number for the result
            raise invalid("the compensated values overflow: inputs out of range")
        message: dict[str, Any] = {
            "type": "compensated",
            "seq": seq,
            "model_version": self.loaded.version,
            "t_s": rows[:, 0].tolist(),
        }
        for k, axis in enumerate(self.start.axes, 1):
            message[axis] = rows[:, k].tolist()
        # the same numbers as json.dumps (shortest round-trip repr), ~20× faster
        return orjson.dumps(message).decode()

    def _seq(self, message: dict, default: int | None = None) -> int:
        seq = message.get("seq", default)
        if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0 or seq > wire.MAX_SEQ:
            raise invalid("seq must be a non-negative integer")
        return seq

    def _to_mg(self, values: np.ndarray) -> np.ndarray:
        return to_mg(values, self.start.unit, self.start.lsb_per_g)

    def _count(self, n: int, started: float) -> None:
        self.tally.count(n, time.perf_counter() - started)
        self.frames += 1
