"""One stream without its socket: `StreamSession`, the only place with stream logic.

Its life, whatever the port that carries it (service.api.stream on the API port,
service.dataplane on the data plane): `StreamSession.open` takes the client's first message
(the start), authenticates it, loads the model and registers the stream with its process
(service.streaming.services), and `ready` is the answer; then every client frame, a binary
frame (service.streaming.wire) or a JSON text message (`samples`, `flush`, `stop`), goes
through `answer` (or `handle`, when `answers_now` says no switch and no thread is needed):
the frames to send back, in order, and after `stop` the close code. A newly activated
version is switched to between two frames (`switch_due`, `switch`). A fault raises `Close`,
whose error message (`Close.error_message`) the socket sends before its close code; `close`
releases what the stream held. A socket adds nothing to this but its I/O.

The declared columns: a start says whether its frames carry temperature (`temperature`
true, false, or null for as its model needs); a model the declaration cannot serve is
refused at the start (close 1008) and never switched to later (a `model` message with a
`detail` says why), so a frame is never read with another layout than the one declared.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import anyio
import numpy as np
import orjson

from models.fast_predictor import SMALL_CALL
from models.streaming import StreamCompensator
from models.units import from_mg, to_mg
from service.platform.auth import bearer_token
from service.platform.errors import is_outage
from service.platform.metrics import FrameTally
from service.platform.ratelimit import limit_key
from service.samples.bounds import OutOfBounds, SampleBounds
from service.schemas.stream import (
    SIGMA_PREFIX,
    TEMPERATURE_COLUMN,
    TIME_COLUMN,
    CloseCode,
    ModelMessage,
    ReadyMessage,
    StartMessage,
)
from service.serving.cache import LoadedModel
from service.serving.resolve import misfit
from service.streaming import wire
from service.streaming.errors import Close, check_size, invalid, parse_json
from service.streaming.services import StreamServices
from service.streaming.start import parse_start, resolve_start

__all__ = ["Answer", "Close", "StreamSession", "check_size", "invalid", "parse_json"]

log = logging.getLogger("service.streaming")

#: Frames up to this many samples (denoise off) are compensated on the event loop; bigger
#: ones in a worker thread (`StreamSession.inline_bytes`).
INLINE_SAMPLES = 4096
#: Denoised frames (causal, lag) up to this many samples too: their window is at most
#: 2 G + 1024 samples, well under a millisecond of work, and the hop to a thread (plus the
#: GIL handover) costs more than the denoising itself (bench/bench_load.py).
INLINE_DENOISED_SAMPLES = 1024
#: Seconds a client has to send its start message (the socket times it).
START_TIMEOUT_S = 30.0
#: Seconds before a switch that failed in a database outage is tried again.
RETRY_SWITCH_S = 2.0
#: A stream adds its frame counts to the process's metrics at most this often (and at close).
METRICS_EVERY_S = 1.0


@dataclass(slots=True)
class Answer:
    """What to send back for one client frame, in order, then whether to close."""

    frames: tuple[str | bytes, ...] = ()
    close: int | None = None


class StreamSession:
    """One stream after its start message: frames in, answers out, no I/O of its own.

    Built by `open` for a socket, or directly from a start and a loaded model (tests and
    benchmarks: no process services then, so no registration, switches or metrics)."""

    def __init__(
        self,
        start: StartMessage,
        loaded: LoadedModel,
        max_frame_bytes: int,
        *,
        serial: str | None = None,
        services: StreamServices | None = None,
    ) -> None:
        found = misfit(loaded, start.axes, start.temperature, start.uncertainty)
        if found is not None:  # a version without an error model: the device's state, 409
            status = 409 if found.kind == "error_model" else 422
            raise Close(CloseCode.POLICY, status, found.detail)
        try:
            self.sc = StreamCompensator(
                loaded.model,
                axes=start.axes,
                denoise=start.denoise,
                anchor_s=start.anchor_s,
                temperature=start.temperature,
                uncertainty=start.uncertainty,
            )
        except ValueError as exc:
            raise invalid(str(exc)) from exc
        self.start = start
        self.loaded = loaded
        self.serial = serial if serial is not None else loaded.serial
        self.services = services
        self.max_frame_bytes = max_frame_bytes
        self.binary = start.format == "binary"
        self.n_columns = self.sc.n_columns
        self.columns_in = [TIME_COLUMN, *start.axes]
        self.columns_out = self.columns_in.copy()
        if self.sc.temperature:
            self.columns_in.append(TEMPERATURE_COLUMN)
        #: the bounds of a frame's numbers (those of /compensate), columns named as the
        #: frames name them
        temperature_name = TEMPERATURE_COLUMN if self.binary else "temperature_c"
        self._bounds = SampleBounds(
            TIME_COLUMN, start.axes, temperature_name if self.sc.temperature else None
        )
        if start.uncertainty:
            self.columns_out += [SIGMA_PREFIX + a for a in start.axes]
        self._converts = start.unit != "mg"
        inline = INLINE_SAMPLES if start.denoise == "off" else INLINE_DENOISED_SAMPLES
        #: frames up to this many bytes are cheap enough for the event loop
        self.inline_bytes = wire.frame_bytes(inline, self.n_columns)
        #: binary frames up to this many bytes may take the compensator's plain-Python path
        #: (values in the stream's unit: mg, nothing to convert)
        self._small_bytes = 0 if self._converts else wire.frame_bytes(SMALL_CALL, self.n_columns)
        self.last_seq = 0
        self.frames = 0
        self.tally = FrameTally()
        # what the stream holds in its process (set by `open`, released by `close`)
        self._metrics = services.metrics if services is not None else None
        self._cache = services.cache if services is not None else None
        self.pinned = True  # no cache to follow: never switches
        self.key_id: int | None = None
        self._key_name: str | None = None
        self._watching = False
        self._rejected: set[int] = set()  # versions this stream cannot use (axes, columns)
        self._retry_switch_at = 0.0  # monotonic time of the next try after an outage
        self._tally_due = 0.0  # perf_counter time of the next add to the metrics

    # ------------------------------------------------------------ lifecycle

    @classmethod
    async def open(
        cls,
        services: StreamServices,
        serial: str,
        authorization: str | None,
        first: str | bytes,
    ) -> StreamSession:
        """The stream that a client's first message starts: parsed, authenticated (the
        Authorization header's bearer token, else `start.token`), its model loaded and the
        stream registered with the process. Close when refused."""
        max_frame = services.max_frame_bytes
        start = parse_start(first, max_frame)
        token = bearer_token(authorization) or start.token
        try:
            loaded, active, principal = await anyio.to_thread.run_sync(
                resolve_start, services, serial, token, start
            )
        except Exception as exc:
            if not is_outage(exc):
                raise
            log.warning("stream refused: serial=%s: database unavailable: %s", serial, exc)
            raise Close(
                CloseCode.OVERLOADED, 503, "the database is unreachable; try again later"
            ) from exc
        session = cls(start, loaded, max_frame, serial=serial, services=services)
        key_name = limit_key(principal)
        settings = services.settings
        if not services.registry.try_open(
            key_name, settings.max_streams, settings.max_streams_per_key
        ):
            raise Close(CloseCode.OVERLOADED, 503, "too many open streams; try again later")
        session._register(key_name, principal.key_id, active)
        log.info(
            "stream started: serial=%s model_version=%d axes=%s denoise=%s format=%s "
            "temperature=%s",
            serial,
            loaded.version,
            ",".join(start.axes),
            start.denoise,
            start.format,
            session.sc.temperature,
        )
        return session

    def _register(self, key_name: str, key_id: int | None, active: int | None) -> None:
        """Hold a stream slot of `key_name` (taken), watch the key for revocation and, unless
        the start pinned a version, the device's active version."""
        self._key_name = key_name
        cache = self._cache
        if key_id is not None:  # a stored key (not the admin token): watch for revocation
            self.key_id = key_id
            cache.watch_key(key_id)
        if self._metrics is not None:
            self._metrics.streams_open.inc()
        self.pinned = self.start.version is not None
        if not self.pinned:
            cache.watch(self.serial, active)
            self._watching = True

    @property
    def ready(self) -> str:
        """The answer to the start message."""
        return ReadyMessage(
            type="ready",
            model_version=self.loaded.version,
            axes=self.start.axes,
            unit=self.start.unit,
            lag_samples=int(self.sc.lag_samples),
            temperature=self.sc.temperature,
            columns_in=self.columns_in,
            columns_out=self.columns_out,
            binary_layout=wire.LAYOUT,
        ).model_dump_json()

    def close(self) -> None:
        """Release what the stream holds in its process (idempotent): its slot, its watches,
        its last frame counts (to the metrics)."""
        if self._metrics is not None:
            self._metrics.compensation.add(self.tally)
        cache = self._cache
        if self._key_name is not None:
            self.services.registry.close(self._key_name)
            self._key_name = None
            if self._metrics is not None:
                self._metrics.streams_open.dec()
        if self._watching:
            cache.unwatch(self.serial)
            self._watching = False
        if self.key_id is not None:
            cache.unwatch_key(self.key_id)
            self.key_id = None

    @property
    def version(self) -> int:
        return self.loaded.version

    # --------------------------------------------------------------- frames

    def answers_now(self, frame: str | bytes) -> bool:
        """Whether `handle(frame)` is the whole answer: no switch due and small enough for
        the event loop (otherwise `answer`)."""
        return len(frame) <= self.inline_bytes and not self.switch_due()

    async def answer(self, frame: str | bytes) -> Answer:
        """The answer to one client frame: a due switch first (its `model` message leads),
        then `handle`, in a worker thread when the frame is large."""
        notice = await self.switch() if self.switch_due() else None
        if len(frame) <= self.inline_bytes:
            answer = self.handle(frame)
        else:
            answer = await anyio.to_thread.run_sync(self.handle, frame)
        if notice is not None:
            answer.frames = (notice, *answer.frames)
        return answer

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
            log.info(
                "stream stopped: serial=%s model_version=%d frames=%d",
                self.serial,
                self.version,
                self.frames,
            )
            return Answer((self._encode(seq, out),) if len(out) else (), close=CloseCode.NORMAL)
        raise Close(CloseCode.UNSUPPORTED, 400, f"unexpected message type {kind!r} in a stream")

    # ------------------------------------------------------------- switches

    def switch_due(self) -> bool:
        """Whether `switch` has anything to do (no I/O), so that a frame need not await it:
        the key was revoked, or another version is active that was not refused."""
        cache = self._cache
        if self.key_id is not None and cache.is_revoked(self.key_id):
            return True
        if self.pinned:
            return False
        active = cache.active_version(self.serial)
        return active is not None and active != self.loaded.version and active not in self._rejected

    async def switch(self) -> str | None:
        """Switch to the newly activated version at this frame boundary; the `model` message
        to send before the next answer (None when nothing is to be said yet). Close 1008
        when the stream's key was revoked since it started."""
        cache = self._cache
        if self.key_id is not None and cache.is_revoked(self.key_id):
            raise Close(CloseCode.POLICY, 401, "the key of this stream was revoked")
        if time.monotonic() < self._retry_switch_at:
            return None
        active = cache.active_version(self.serial)
        old = self.loaded.version
        try:
            new = await cache.get(self.serial, active)
        except Exception as exc:
            if not is_outage(exc):
                raise
            # The database is down for now: keep the cached model and try again later,
            # rather than refusing the version for the rest of the stream.
            self._retry_switch_at = time.monotonic() + RETRY_SWITCH_S
            log.warning(
                "stream keeps model_version=%d: serial=%s, version %s not loadable now: %s",
                old,
                self.serial,
                active,
                exc,
            )
            return None
        try:
            if new is None:
                raise ValueError(f"model version {active} does not exist")
            self.use(new)
        except ValueError as exc:
            self._rejected.add(active)
            detail = f"stays on model version {old}: version {active} is active, but {exc}"
            log.warning("stream %s: serial=%s", detail, self.serial)
            return ModelMessage(type="model", model_version=old, detail=detail).model_dump_json(
                exclude_none=True
            )
        log.info("stream switched: serial=%s model_version=%d -> %d", self.serial, old, active)
        return ModelMessage(type="model", model_version=active).model_dump_json(exclude_none=True)

    def use(self, loaded: LoadedModel) -> None:
        """Compensate with `loaded` from the next frame on; ValueError (why) when the
        stream cannot: it lacks one of the stream's axes, uses a column the stream does
        not send, or has no error model for a stream that asks for the uncertainty."""
        found = misfit(loaded, self.start.axes, self.sc.temperature, self.start.uncertainty)
        if found is not None:
            raise ValueError(found.detail)
        self.sc.set_model(loaded.model)
        self.loaded = loaded

    # ------------------------------------------------------------------ frames

    def _binary(self, data: bytes) -> Answer:
        if not self.binary:
            raise Close(CloseCode.UNSUPPORTED, 400, "this stream's data frames are JSON text")
        if len(data) <= self._small_bytes:
            # a few rows: read, compensated and written as Python floats, the same bits (a
            # frame that is not whole rows is refused below)
            try:
                seq, values = wire.decode_values(data, self.n_columns)
            except wire.FrameError:
                values = None
            if values is not None:
                try:  # (inline: the hot path of small frames)
                    self._bounds.check_values(values)
                except OutOfBounds as exc:
                    raise invalid(str(exc)) from None
                started = time.perf_counter()
                out = self.sc.push_values(values)
                if out is not None:
                    self._count(len(values) // self.n_columns, started)
                    self.last_seq = seq
                    return Answer((wire.encode_values(seq, out, len(self.columns_out)),))
        try:
            seq, rows = wire.decode(data, self.n_columns)
        except wire.FrameError as exc:
            raise invalid(
                f"binary frame refused: {exc}; this stream's rows are "
                f"[{', '.join(self.columns_in)}] (ready.columns_in)"
            ) from exc
        self._bounded(self._bounds.check_rows, rows)  # in the stream's unit, as /compensate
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
                values[axis] = np.asarray(message[axis], dtype=np.float64)
            temperature = None
            if self.sc.temperature:
                if message.get("temperature_c") is None:
                    raise ValueError(
                        "this stream's frames carry temperature: every frame needs temperature_c"
                    )
                temperature = np.asarray(message["temperature_c"], dtype=np.float64)
        except (ValueError, TypeError) as exc:
            raise invalid(f"invalid samples frame: {exc}") from exc
        if t.ndim != 1:
            raise invalid("t_s must be a list of numbers")
        self._bounded(self._bounds.check_columns, [t, *values.values(), temperature])
        if self._converts:  # after the bounds, which are in the stream's unit
            values = {axis: self._to_mg(v) for axis, v in values.items()}
        started = time.perf_counter()
        try:
            out = self.sc.push(t, values, temperature_c=temperature)
        except ValueError as exc:
            raise invalid(str(exc)) from exc
        self._count(len(t), started)
        self.last_seq = seq
        return Answer((self._encode(seq, out.rows),))

    def _encode(self, seq: int, rows: np.ndarray) -> str | bytes:
        """An answer frame of compensated rows [t, axes (mg)…(, σ of each axis (mg))] in
        the stream's format and unit."""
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
        axes = self.start.axes
        for k, axis in enumerate(axes, 1):
            message[axis] = rows[:, k].tolist()
        if self.start.uncertainty:
            first = 1 + len(axes)
            message["uncertainty"] = {a: rows[:, first + k].tolist() for k, a in enumerate(axes)}
        # the same numbers as json.dumps (shortest round-trip repr), ~20× faster
        return orjson.dumps(message).decode()

    @staticmethod
    def _bounded(check: Callable[[Any], None], numbers: Any) -> None:
        """`check` the frame's numbers (SampleBounds); Close 1007 naming the column and row
        of the first out of bounds."""
        try:
            check(numbers)
        except OutOfBounds as exc:
            raise invalid(str(exc)) from None

    def _seq(self, message: dict, default: int | None = None) -> int:
        seq = message.get("seq", default)
        if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0 or seq > wire.MAX_SEQ:
            raise invalid("seq must be a non-negative integer")
        return seq

    def _to_mg(self, values: np.ndarray) -> np.ndarray:
        return to_mg(values, self.start.unit, self.start.lsb_per_g)

    def _count(self, n: int, started: float) -> None:
        now = time.perf_counter()
        self.tally.count(n, now - started)
        self.frames += 1
        if self._metrics is not None and now >= self._tally_due:
            self._metrics.compensation.add(self.tally)
            self._tally_due = now + METRICS_EVERY_S


def closing(close: Close, serial: str, session: StreamSession | None) -> str | None:
    """Log why a stream ends with `close`; the error message to send before its close code
    (None: none)."""
    if close.status is not None:
        log.info(
            "stream closed %d: serial=%s model_version=%s: %s",
            close.code,
            serial,
            session.version if session is not None else None,
            close.detail,
        )
    return close.error_message()


def disconnected(serial: str, session: StreamSession | None) -> None:
    """Log a client that left without `stop`."""
    log.info(
        "stream disconnected: serial=%s model_version=%s frames=%d",
        serial,
        session.version if session is not None else None,
        session.frames if session is not None else 0,
    )


async def first_message(receive: Any) -> Any:
    """`await receive()` within START_TIMEOUT_S, else Close 1008 (408)."""
    try:
        return await asyncio.wait_for(receive(), START_TIMEOUT_S)
    except TimeoutError as exc:
        raise Close(CloseCode.POLICY, 408, "no start message in time") from exc
