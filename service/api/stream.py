"""`WS /v1/devices/{serial}/stream`: frame-by-frame compensation (API.md "Compensation").

Protocol: the client's text `start` message → `ready`; then data frames, each answered in
order: JSON `samples` → `compensated`, or binary (uint64 seq, float64 rows
[t_s, axes…, (temp_c)], little-endian) → binary (uint64 seq, float64 rows
[t_s, compensated axes…]); `flush` answers what is held back, `stop` flushes and closes 1000.
When another version is activated (and the start did not pin one) the stream switches at the
next frame and first sends `{"type": "model", "model_version": N}`.

Faults: `{"type": "error", "status", "detail"}`, then a close code
(service.schemas.stream.CLOSE_MEANINGS). The messages, the frame layout and the codes are
published as an AsyncAPI document (service.asyncapi, `/asyncapi.json`).

No database session is held for the life of a connection: the key, device and model are
resolved at start in one short session (in a thread); models then come from the process's
ModelCache, and activations from its poller.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import json
import logging
import math
import struct
import threading
import time
from collections import Counter
from typing import Any

import anyio
import numpy as np
from fastapi import APIRouter, Request, WebSocket
from pydantic import ValidationError
from starlette.websockets import WebSocketDisconnect, WebSocketState

from models.streaming import SMALL_FRAME, StreamCompensator, StreamOutput
from models.units import from_mg, to_mg
from service.api.compensate import resolve_model
from service.asyncapi import asyncapi_document
from service.auth import SERIAL_RE, authenticate, bearer_token
from service.cache import LoadedModel
from service.db import session_scope
from service.errors import ProblemError, is_outage
from service.metrics import FrameTally
from service.schemas.stream import (
    CloseCode,
    ErrorMessage,
    ModelMessage,
    ReadyMessage,
    StartMessage,
)

try:  # a fast JSON codec for the data frames; the standard library otherwise
    import orjson
except ImportError:  # pragma: no cover
    orjson = None

log = logging.getLogger(__name__)
router = APIRouter(tags=["compensation"])

#: Seconds a client has to send its start message.
START_TIMEOUT_S = 30.0
#: Frames up to this many samples (denoise off) are compensated on the event loop; bigger
#: ones in a worker thread.
INLINE_SAMPLES = 4096
RETRY_SWITCH_S = 2.0  # after a failed switch caused by a database outage
#: A stream adds its frame counts to the process's metrics at most this often (and at close).
METRICS_EVERY_S = 1.0
#: Denoised frames (causal, lag) up to this many samples too: their window is at most
#: 2 G + 1024 samples, well under a millisecond of work, and the hop to a thread (plus the
#: GIL handover) cost more than the denoising itself (bench/bench_load.py).
INLINE_DENOISED_SAMPLES = 1024


class StreamRegistry:
    """Open streams of this process, in total and per API key (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.total = 0
        self.per_key: Counter[str] = Counter()

    def try_open(self, key: str, max_total: int, max_per_key: int) -> bool:
        with self._lock:
            if self.total >= max_total or self.per_key[key] >= max_per_key:
                return False
            self.total += 1
            self.per_key[key] += 1
            return True

    def close(self, key: str) -> None:
        with self._lock:
            self.total -= 1
            self.per_key[key] -= 1
            if self.per_key[key] <= 0:
                del self.per_key[key]


class _Close(Exception):
    """End the stream: send an error message (when `status`), then close with `code`."""

    def __init__(self, code: int, status: int | None = None, detail: str = "") -> None:
        super().__init__(detail)
        self.code, self.status, self.detail = code, status, detail


def _invalid(detail: str) -> _Close:
    return _Close(CloseCode.INVALID, 422, detail)


class _Stream:
    """One connection's state machine."""

    def __init__(self, websocket: WebSocket, serial: str) -> None:
        self.ws = websocket
        self.serial = serial
        self.app = websocket.app
        self.settings = self.app.state.settings
        self.cache = self.app.state.model_cache
        self.registry: StreamRegistry = self.app.state.streams
        self.metrics = getattr(self.app.state, "metrics", None)
        self.max_frame = int(self.settings.max_ws_frame_bytes)
        self.key_name: str | None = None
        self.key_id: int | None = None
        self.watching = False
        self.loaded: LoadedModel | None = None
        self.sc: StreamCompensator | None = None
        self.start: StartMessage | None = None
        self.pinned = False
        self.rejected: set[int] = set()  # versions this stream cannot use (axes, temperature)
        self.retry_switch_at = 0.0  # monotonic time of the next try after an outage
        self.last_seq = 0
        self.frames = 0
        self.tally = FrameTally()
        self.rows_path = False  # binary frames in mode "off", unit mg: the fast paths
        self.small_bytes = -1  # binary frames up to this size take the inline path
        self.tally_due = 0.0  # monotonic time of the next add to the metrics

    # ------------------------------------------------------------ lifecycle

    async def run(self) -> None:
        await self.ws.accept()
        try:
            await self._open()
            receive = self.ws.receive
            while True:
                message = await receive()
                data = message.get("bytes")
                if (
                    data is not None
                    and 8 <= len(data) <= self.small_bytes
                    and (len(data) - 8) % self.row_bytes == 0
                ):
                    # The hot path of a fleet: small binary frames, handled inline, in the
                    # general path's order (shape, model switch, data).
                    if self._switch_due():
                        await self._maybe_switch()
                    answer = self._small_binary(data)
                    try:  # noqa: SIM105 - contextlib.suppress costs a microsecond
                        await self.ws.send_bytes(answer)
                    except (WebSocketDisconnect, RuntimeError, OSError):
                        pass  # the client left: the next receive ends the stream
                    continue
                kind, data = self._unpack(message)
                if kind == "bytes":
                    await self._on_binary(data)
                    continue
                message = self._parse_json(data)
                kind = message.get("type")
                if kind == "samples":
                    await self._on_samples(message)
                elif kind == "flush":
                    await self._on_flush(message)
                elif kind == "stop":
                    await self._on_stop(message)
                    await self._close(CloseCode.NORMAL)
                    return
                else:
                    raise _Close(
                        CloseCode.UNSUPPORTED, 400, f"unexpected message type {kind!r} in a stream"
                    )
        except _Close as close:
            if close.status is not None:
                log.info(
                    "stream closed %d: serial=%s model_version=%s: %s",
                    close.code,
                    self.serial,
                    self._version(),
                    close.detail,
                )
                await self._send_json(
                    ErrorMessage(
                        type="error", status=close.status, detail=close.detail
                    ).model_dump()
                )
            await self._close(close.code)
        except WebSocketDisconnect:
            log.info(
                "stream disconnected: serial=%s model_version=%s frames=%d",
                self.serial,
                self._version(),
                self.frames,
            )
        finally:
            self._cleanup()

    def _version(self) -> int | None:
        return self.loaded.version if self.loaded else None

    async def _open(self) -> None:
        kind, data = await self._receive(timeout=START_TIMEOUT_S)
        if kind != "text":
            raise _Close(
                CloseCode.UNSUPPORTED, 400, "the first message must be a text start message"
            )
        raw = self._parse_json(data)
        if raw.get("type") != "start":
            raise _Close(CloseCode.UNSUPPORTED, 400, "the first message must be {'type': 'start'}")
        try:
            start = StartMessage.model_validate(raw)
        except ValidationError as exc:
            first = exc.errors()[0]
            loc = ".".join(str(p) for p in first["loc"])
            raise _invalid(f"invalid start message: {loc}: {first['msg']}") from exc
        token = bearer_token(self.ws.headers.get("authorization")) or start.token
        try:
            loaded, active, key_name = await anyio.to_thread.run_sync(self._resolve, token, start)
        except Exception as exc:
            if not is_outage(exc):
                raise
            log.warning("stream refused: serial=%s: database unavailable: %s", self.serial, exc)
            raise _Close(
                CloseCode.OVERLOADED, 503, "the database is unreachable; try again later"
            ) from exc
        if not self.registry.try_open(
            key_name, self.settings.max_streams, self.settings.max_streams_per_key
        ):
            raise _Close(CloseCode.OVERLOADED, 503, "too many open streams; try again later")
        self.key_name = key_name
        if key_name.startswith("id:"):  # a stored key (not the admin token): watch for revocation
            self.key_id = int(key_name[3:])
            self.cache.watch_key(self.key_id)
        if self.metrics is not None:
            self.metrics.streams_open.inc()
        self.pinned = start.version is not None
        if not self.pinned:
            self.cache.watch(self.serial, active)
            self.watching = True
        self._configure(start, loaded)
        ready = ReadyMessage(
            type="ready",
            model_version=loaded.version,
            axes=start.axes,
            unit=start.unit,
            lag_samples=int(self.sc.lag_samples),
            temperature=bool(loaded.uses_temperature),
        )
        await self._send_json(ready.model_dump())
        log.info(
            "stream started: serial=%s model_version=%d axes=%s denoise=%s format=%s",
            self.serial,
            loaded.version,
            ",".join(start.axes),
            start.denoise,
            start.format,
        )

    def _configure(self, start: StartMessage, loaded: LoadedModel) -> None:
        """The stream's compensator and frame layout, from its start message and model."""
        try:
            self.sc = StreamCompensator(
                loaded.model, axes=start.axes, denoise=start.denoise, anchor_s=start.anchor_s
            )
        except ValueError as exc:
            raise _invalid(str(exc)) from exc
        self.start, self.loaded = start, loaded
        self.n_cols_in = 1 + len(start.axes) + (1 if loaded.uses_temperature else 0)
        self.row_bytes = 8 * self.n_cols_in
        # Binary frames in mode "off" with no unit conversion take the fast paths: small
        # ones in plain Python, the others as one array of rows (push_rows).
        self.rows_path = (
            start.format == "binary"
            and start.denoise == "off"
            and start.unit == "mg"
            and not loaded.uses_temperature
        )
        if self.rows_path:
            # (never above the frame size limit, which the general path enforces)
            self.small_bytes = min(8 + self.row_bytes * SMALL_FRAME, self.max_frame)

    def _resolve(self, token: str | None, start: StartMessage) -> tuple[LoadedModel, Any, str]:
        """Key, device and model in one short session (runs in a thread)."""
        if not token:
            raise _Close(
                CloseCode.POLICY, 401, "missing token (Authorization header or start.token)"
            )
        if not SERIAL_RE.fullmatch(self.serial):
            raise _Close(CloseCode.POLICY, 404, "invalid serial number")
        admin = self.settings.admin_token
        with session_scope(self.app.state.session_factory) as session:
            principal = authenticate(
                session, token, admin.get_secret_value() if admin is not None else None
            )
            if principal is None:
                raise _Close(CloseCode.POLICY, 401, "unknown or revoked token")
            if not principal.has_scope("stream"):
                raise _Close(CloseCode.POLICY, 403, "this key lacks the scope 'stream'")
            if not principal.allows_serial(self.serial):
                raise _Close(CloseCode.POLICY, 403, "this key may not access this device")
            try:
                loaded, active = resolve_model(session, self.cache, self.serial, start.version)
            except ProblemError as exc:
                raise _Close(CloseCode.POLICY, exc.status, exc.detail or exc.title) from exc
        missing = [a for a in start.axes if a not in loaded.axes]
        if missing:
            raise _Close(
                CloseCode.POLICY,
                422,
                f"model version {loaded.version} has no axis {missing[0]!r}; it has {loaded.axes}",
            )
        key_name = f"id:{principal.key_id}" if principal.key_id is not None else principal.name
        return loaded, active, key_name

    def _cleanup(self) -> None:
        if self.metrics is not None:
            self.metrics.compensation.add(self.tally)
        if self.key_name is not None:
            self.registry.close(self.key_name)
            self.key_name = None
            if self.metrics is not None:
                self.metrics.streams_open.dec()
        if self.watching:
            self.cache.unwatch(self.serial)
            self.watching = False
        if self.key_id is not None:
            self.cache.unwatch_key(self.key_id)
            self.key_id = None

    # ----------------------------------------------------------------- I/O

    async def _receive(self, timeout: float) -> tuple[str, Any]:
        try:
            message = await asyncio.wait_for(self.ws.receive(), timeout)
        except TimeoutError as exc:
            raise _Close(CloseCode.POLICY, 408, "no start message in time") from exc
        return self._unpack(message)

    def _unpack(self, message: dict) -> tuple[str, Any]:
        """("text" | "bytes", data) of a received ASGI message; the frame size checked."""
        if message["type"] == "websocket.disconnect":
            raise WebSocketDisconnect(message.get("code", 1000))
        text = message.get("text")
        if text is not None:
            if len(text) > self.max_frame or (
                4 * len(text) > self.max_frame and len(text.encode()) > self.max_frame
            ):
                raise _Close(CloseCode.TOO_BIG, 413, f"frame larger than {self.max_frame} bytes")
            return "text", text
        data = message.get("bytes") or b""
        if len(data) > self.max_frame:
            raise _Close(CloseCode.TOO_BIG, 413, f"frame larger than {self.max_frame} bytes")
        return "bytes", data

    def _parse_json(self, text: str) -> dict:
        try:
            message = _loads(text)
        except ValueError as exc:
            raise _invalid(f"invalid JSON: {exc}") from exc
        if not isinstance(message, dict):
            raise _invalid("a text message must be a JSON object")
        return message

    async def _send_json(self, message: dict) -> None:
        if self.ws.application_state != WebSocketState.CONNECTED:
            return
        with contextlib.suppress(WebSocketDisconnect, RuntimeError, OSError):
            await self.ws.send_text(json.dumps(message, separators=(",", ":")))

    async def _close(self, code: int) -> None:
        if self.ws.application_state == WebSocketState.CONNECTED:
            with contextlib.suppress(RuntimeError, OSError):
                await self.ws.close(code)

    # ---------------------------------------------------------------- data

    def _seq(self, message: dict, *, default: int | None = None) -> int:
        seq = message.get("seq", default)
        if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0 or seq >= 2**64:
            raise _invalid("seq must be a non-negative integer")
        return seq

    async def _maybe_switch(self) -> None:
        """Switch to a newly activated version at this frame boundary (and end the stream
        when its key was revoked since it started)."""
        if not self._switch_due():
            return
        if self.key_id is not None and self.cache.is_revoked(self.key_id):
            raise _Close(CloseCode.POLICY, 401, "the key of this stream was revoked")
        if time.monotonic() < self.retry_switch_at:
            return
        active = self.cache.active_version(self.serial)
        try:
            new = await self.cache.get(self.serial, active)
            if new is None:
                raise ValueError(f"version {active} does not exist")
            if new.uses_temperature != self.loaded.uses_temperature:
                raise ValueError("the new version differs in its use of temperature")
            self.sc.set_model(new.model)
        except Exception as exc:
            if is_outage(exc):
                # The database is down for now: keep the cached model and try again later,
                # rather than refusing the version for the rest of the stream.
                self.retry_switch_at = time.monotonic() + RETRY_SWITCH_S
                log.warning(
                    "stream keeps model_version=%d: serial=%s, version %s not loadable now: %s",
                    self.loaded.version,
                    self.serial,
                    active,
                    exc,
                )
                return
            self.rejected.add(active)
            log.warning(
                "stream keeps model_version=%d: serial=%s cannot switch to %s: %s",
                self.loaded.version,
                self.serial,
                active,
                exc,
            )
            return
        log.info(
            "stream switched: serial=%s model_version=%d -> %d",
            self.serial,
            self.loaded.version,
            active,
        )
        self.loaded = new
        await self._send_json(ModelMessage(type="model", model_version=active).model_dump())

    async def _compensate(self, t, values_mg, temperature) -> StreamOutput:
        n = len(t)
        started = time.perf_counter()
        try:
            limit = INLINE_SAMPLES if self.start.denoise == "off" else INLINE_DENOISED_SAMPLES
            if n <= limit:
                out = self.sc.push(t, values_mg, temperature_c=temperature)
            else:
                out = await anyio.to_thread.run_sync(
                    lambda: self.sc.push(t, values_mg, temperature_c=temperature)
                )
        except (ValueError, TypeError) as exc:
            raise _invalid(str(exc)) from exc
        self._count(n, started)
        return out

    def _count(self, n: int, started: float) -> None:
        """One frame of n samples compensated since `started` (perf_counter)."""
        done = time.perf_counter()
        self.tally.count(n, done - started)
        if self.metrics is not None and done >= self.tally_due:
            self.metrics.compensation.add(self.tally)
            self.tally_due = done + METRICS_EVERY_S
        self.frames += 1

    def _to_mg(self, values) -> np.ndarray:
        return to_mg(values, self.start.unit, self.start.lsb_per_g)

    def _from_mg(self, values) -> np.ndarray:
        return from_mg(values, self.start.unit, self.start.lsb_per_g)

    async def _on_samples(self, message: dict) -> None:
        if self.start.format != "json":
            raise _Close(CloseCode.UNSUPPORTED, 400, "this stream's data frames are binary")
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
            raise _invalid(f"invalid samples frame: {exc}") from exc
        if t.ndim != 1:
            raise _invalid("t_s must be a list of numbers")
        await self._maybe_switch()
        out = await self._compensate(t, values, temperature)
        self.last_seq = seq
        await self._send_out_json(seq, out)

    async def _on_binary(self, data: bytes) -> None:
        if self.start.format != "binary":
            raise _Close(CloseCode.UNSUPPORTED, 400, "this stream's data frames are JSON text")
        if len(data) < 8 or (len(data) - 8) % self.row_bytes:
            raise _invalid(
                f"a binary frame is a uint64 seq then rows of {self.n_cols_in} float64 "
                f"[t_s, {', '.join(self.start.axes)}"
                f"{', temp_c' if self.loaded.uses_temperature else ''}]"
            )
        seq = int.from_bytes(data[:8], "little")
        rows = np.frombuffer(data, dtype="<f8", offset=8).reshape(-1, self.n_cols_in)
        if self._switch_due():  # for both paths below: shape, model switch, then data
            await self._maybe_switch()
        if self.rows_path and len(rows) <= INLINE_SAMPLES:
            started = time.perf_counter()
            out = self.sc.push_rows(rows)
            if out is not None:  # otherwise the general path below raises or computes
                self._count(len(rows), started)
                self.last_seq = seq
                await self._send_bytes(data[:8] + out.tobytes())
                return
        t = rows[:, 0]
        values = {a: self._to_mg(rows[:, i + 1]) for i, a in enumerate(self.start.axes)}
        temperature = rows[:, -1] if self.loaded.uses_temperature else None
        out = await self._compensate(t, values, temperature)
        self.last_seq = seq
        await self._send_out_binary(seq, out)

    def _switch_due(self) -> bool:
        """Whether _maybe_switch has anything to do (no I/O), so that the hot path need
        not await it."""
        if self.key_id is not None and self.cache.is_revoked(self.key_id):
            return True
        if self.pinned:
            return False
        active = self.cache.active_version(self.serial)
        return active is not None and active != self.loaded.version and active not in self.rejected

    def _small_binary(self, data: bytes) -> bytes:
        """The answer to a binary frame of at most SMALL_FRAME whole rows (the caller
        checked its length against small_bytes and row_bytes) in mode "off", unpacked,
        compensated (StreamCompensator.push_list) and packed in plain Python, where
        numpy's per-call cost would dominate: the same numbers as the array path, bit for
        bit."""
        n_rows = (len(data) - 8) // self.row_bytes
        cols = self.n_cols_in
        seq, *flat = _rows_struct(n_rows * cols).unpack(data)
        started = time.perf_counter()
        try:
            t, out = self.sc.push_list(
                flat[0::cols], {a: flat[i::cols] for i, a in enumerate(self.start.axes, 1)}
            )
        except (ValueError, TypeError) as exc:
            raise _invalid(str(exc)) from exc
        self._count(n_rows, started)
        self.last_seq = seq
        width = 1 + len(self.start.axes)
        rows = [0.0] * (n_rows * width)
        rows[0::width] = t
        for i, axis in enumerate(self.start.axes, 1):
            rows[i::width] = out[axis]
        return _rows_struct(n_rows * width).pack(seq, *rows)

    async def _on_flush(self, message: dict) -> None:
        seq = self._seq(message, default=self.last_seq)
        await self._maybe_switch()
        await self._send_out(seq, self.sc.flush())

    async def _on_stop(self, message: dict) -> None:
        seq = self._seq(message, default=self.last_seq)
        out = self.sc.flush()
        if out.n_samples:
            await self._send_out(seq, out)
        log.info(
            "stream stopped: serial=%s model_version=%d frames=%d",
            self.serial,
            self.loaded.version,
            self.frames,
        )

    async def _send_out(self, seq: int, out: StreamOutput) -> None:
        if self.start.format == "binary":
            await self._send_out_binary(seq, out)
        else:
            await self._send_out_json(seq, out)

    async def _send_out_json(self, seq: int, out: StreamOutput) -> None:
        message = {
            "type": "compensated",
            "seq": seq,
            "model_version": self.loaded.version,
            "t_s": np.asarray(out.t_s, dtype=np.float64).tolist(),
        }
        finite = True
        for axis in self.start.axes:
            values = out.axes.get(axis)
            if values is None:
                message[axis] = []
                continue
            values = self._from_mg(values)
            finite = finite and math.isfinite(np.add.reduce(values, axis=None))
            message[axis] = values.tolist()
        if not finite:  # inputs near the float64 limit: JSON has no number for the result
            raise _invalid("the compensated values overflow: inputs out of range")
        if orjson is None:
            await self._send_json(message)
            return
        if self.ws.application_state != WebSocketState.CONNECTED:
            return
        with contextlib.suppress(WebSocketDisconnect, RuntimeError, OSError):
            # the same numbers as json.dumps (shortest round-trip repr), ~20× faster
            await self.ws.send_text(orjson.dumps(message).decode())

    async def _send_out_binary(self, seq: int, out: StreamOutput) -> None:
        n = len(out.t_s)
        axes = self.start.axes
        block = np.empty((n, 1 + len(axes)), dtype="<f8")
        block[:, 0] = out.t_s
        for i, axis in enumerate(axes, 1):
            block[:, i] = self._from_mg(out.axes[axis])
        await self._send_bytes(seq.to_bytes(8, "little") + block.tobytes())

    async def _send_bytes(self, data: bytes) -> None:
        """Send a binary answer; a client that left is noticed by the next receive."""
        try:  # noqa: SIM105 - contextlib.suppress costs a microsecond a frame
            await self.ws.send_bytes(data)
        except (WebSocketDisconnect, RuntimeError, OSError):
            pass


@functools.cache
def _rows_struct(n_values: int) -> struct.Struct:
    """A binary frame of n_values float64 after its uint64 seq, little-endian (shared by
    every stream: fewer objects for the cyclic GC to visit)."""
    return struct.Struct(f"<Q{n_values}d")


def _loads(text: str) -> Any:
    """json.loads, through orjson when it accepts the text (the same values; anything it
    refuses, e.g. NaN literals or huge integers, goes to json.loads, errors included)."""
    if orjson is not None:
        try:
            return orjson.loads(text)
        except orjson.JSONDecodeError:
            pass
    return json.loads(text)


@router.websocket("/v1/devices/{serial}/stream")
async def stream(websocket: WebSocket, serial: str) -> None:
    """Compensate a device's samples frame by frame (protocol: `/asyncapi.json`)."""
    await _Stream(websocket, serial).run()


@router.get("/asyncapi.json", include_in_schema=False)
def asyncapi(request: Request) -> dict:
    """The stream's AsyncAPI 3 document (open, like `/openapi.json`), with this host as its
    server."""
    return asyncapi_document(request.headers.get("host"), secure=request.url.scheme == "https")
