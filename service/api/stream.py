"""`WS /v1/devices/{serial}/stream`: frame-by-frame compensation (docs/api.md "Compensation").

Protocol: the client's text `start` message → `ready`; then data frames, each answered in
order: JSON `samples` → `compensated`, or binary (service.streaming.wire) → binary; `flush` answers
what is held back, `stop` flushes and closes 1000. When another version is activated (and
the start did not pin one) the stream switches at the next frame and first sends
`{"type": "model", "model_version": N}`.

Faults: `{"type": "error", "status", "detail"}`, then a close code
(service.schemas.stream.CLOSE_MEANINGS). The messages, the frame layout and the codes are
published as an AsyncAPI document (service.api.asyncapi, `/asyncapi.json`).

This module is the socket: it authenticates the start, loads the model, switches versions
and sends; what a frame means is `service.streaming.session`. No database session is held
for the life of a connection: the key, device and model are resolved at start in one short
session (in a thread); models then come from the process's ModelCache, and activations
from its poller.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from typing import Any

import anyio
from fastapi import APIRouter, Request, WebSocket
from pydantic import ValidationError
from starlette.websockets import WebSocketDisconnect, WebSocketState

from service.api.asyncapi import asyncapi_document
from service.api.deps import (
    metrics_of,
    model_cache_of,
    rate_limiter_of,
    session_factory_of,
    settings_of,
    streams_of,
)
from service.platform.auth import SERIAL_RE, Principal, bearer_token
from service.platform.db import session_scope
from service.platform.errors import ProblemError, is_outage
from service.platform.ratelimit import limit_key
from service.queries.keys import authenticate
from service.schemas.stream import CloseCode, ErrorMessage, ReadyMessage, StartMessage
from service.serving.cache import LoadedModel
from service.serving.resolve import resolve_model
from service.streaming.registry import StreamRegistry
from service.streaming.session import Close, StreamSession, check_size, invalid, parse_json

log = logging.getLogger(__name__)
router = APIRouter(tags=["compensation"])

#: Seconds a client has to send its start message.
START_TIMEOUT_S = 30.0
RETRY_SWITCH_S = 2.0  # after a failed switch caused by a database outage
#: A stream adds its frame counts to the process's metrics at most this often (and at close).
METRICS_EVERY_S = 1.0


class _Connection:
    """One WebSocket: its start, its frames through a StreamSession, its model switches."""

    def __init__(self, websocket: WebSocket, serial: str) -> None:
        self.ws = websocket
        self.serial = serial
        self.settings = settings_of(websocket)
        self.cache = model_cache_of(websocket)
        self.registry: StreamRegistry = streams_of(websocket)
        self.limiter = rate_limiter_of(websocket)
        self.session_factory = session_factory_of(websocket)
        self.metrics = metrics_of(websocket)
        self.max_frame = int(self.settings.max_ws_frame_bytes)
        self.key_name: str | None = None
        self.key_id: int | None = None
        self.watching = False
        self.session: StreamSession | None = None
        self.pinned = False
        self.rejected: set[int] = set()  # versions this stream cannot use (axes, temperature)
        self.retry_switch_at = 0.0  # monotonic time of the next try after an outage
        self.tally_due = 0.0  # perf_counter time of the next add to the metrics

    # ------------------------------------------------------------ lifecycle

    async def run(self) -> None:
        await self.ws.accept()
        try:
            await self._open()
            receive = self.ws.receive
            while await self.on_message(await receive()):
                pass
        except Close as close:
            if close.status is not None:
                log.info(
                    "stream closed %d: serial=%s model_version=%s: %s",
                    close.code,
                    self.serial,
                    self._version(),
                    close.detail,
                )
                error = ErrorMessage(
                    type="error",
                    status=close.status,
                    detail=close.detail,
                    retry_after_s=close.retry_after_s,
                )
                await self._send(error.model_dump_json(exclude_none=True))
            await self._close(close.code)
        except WebSocketDisconnect:
            log.info(
                "stream disconnected: serial=%s model_version=%s frames=%d",
                self.serial,
                self._version(),
                self.session.frames if self.session else 0,
            )
        finally:
            self._cleanup()

    async def on_message(self, message: dict) -> bool:
        """Answer one received ASGI message; False once the stream has closed."""
        frame = message.get("bytes")
        if frame is None:
            if message["type"] == "websocket.disconnect":
                raise WebSocketDisconnect(message.get("code", 1000))
            frame = message.get("text") or b""
        if self._switch_due():
            await self._switch()
        session = self.session
        if len(frame) <= session.inline_bytes:
            answer = session.handle(frame)
        else:
            answer = await anyio.to_thread.run_sync(session.handle, frame)
        if self.metrics is not None:
            now = time.perf_counter()
            if now >= self.tally_due:
                self.metrics.compensation.add(session.tally)
                self.tally_due = now + METRICS_EVERY_S
        for out in answer.frames:
            await self._send(out)
        if answer.close is None:
            return True
        log.info(
            "stream stopped: serial=%s model_version=%d frames=%d",
            self.serial,
            session.version,
            session.frames,
        )
        await self._close(answer.close)
        return False

    def _version(self) -> int | None:
        return self.session.version if self.session else None

    async def _open(self) -> None:
        try:
            message = await asyncio.wait_for(self.ws.receive(), START_TIMEOUT_S)
        except TimeoutError as exc:
            raise Close(CloseCode.POLICY, 408, "no start message in time") from exc
        if message["type"] == "websocket.disconnect":
            raise WebSocketDisconnect(message.get("code", 1000))
        text = message.get("text")
        if text is None:
            check_size(message.get("bytes") or b"", self.max_frame)
            raise Close(
                CloseCode.UNSUPPORTED, 400, "the first message must be a text start message"
            )
        check_size(text, self.max_frame)
        raw = parse_json(text)
        if raw.get("type") != "start":
            raise Close(CloseCode.UNSUPPORTED, 400, "the first message must be {'type': 'start'}")
        try:
            start = StartMessage.model_validate(raw)
        except ValidationError as exc:
            first = exc.errors()[0]
            loc = ".".join(str(p) for p in first["loc"])
            raise invalid(f"invalid start message: {loc}: {first['msg']}") from exc
        token = bearer_token(self.ws.headers.get("authorization")) or start.token
        try:
            loaded, active, key_name = await anyio.to_thread.run_sync(self._resolve, token, start)
        except Exception as exc:
            if not is_outage(exc):
                raise
            log.warning("stream refused: serial=%s: database unavailable: %s", self.serial, exc)
            raise Close(
                CloseCode.OVERLOADED, 503, "the database is unreachable; try again later"
            ) from exc
        if not self.registry.try_open(
            key_name, self.settings.max_streams, self.settings.max_streams_per_key
        ):
            raise Close(CloseCode.OVERLOADED, 503, "too many open streams; try again later")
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
        self.session = StreamSession(start, loaded, self.max_frame)
        ready = ReadyMessage(
            type="ready",
            model_version=loaded.version,
            axes=start.axes,
            unit=start.unit,
            lag_samples=int(self.session.sc.lag_samples),
            temperature=bool(loaded.uses_temperature),
        )
        await self._send(ready.model_dump_json())
        log.info(
            "stream started: serial=%s model_version=%d axes=%s denoise=%s format=%s",
            self.serial,
            loaded.version,
            ",".join(start.axes),
            start.denoise,
            start.format,
        )

    def _resolve(self, token: str | None, start: StartMessage) -> tuple[LoadedModel, Any, str]:
        """Key, device and model in one short session (runs in a thread)."""
        if not token:
            raise Close(
                CloseCode.POLICY, 401, "missing token (Authorization header or start.token)"
            )
        if not SERIAL_RE.fullmatch(self.serial):
            raise Close(CloseCode.POLICY, 404, "invalid serial number")
        admin = self.settings.admin_token
        with session_scope(self.session_factory) as session:
            principal = authenticate(
                session, token, admin.get_secret_value() if admin is not None else None
            )
            if principal is None:
                raise Close(CloseCode.POLICY, 401, "unknown or revoked token")
            self._check_rate(principal)
            if not principal.has_scope("stream"):
                raise Close(CloseCode.POLICY, 403, "this key lacks the scope 'stream'")
            if not principal.allows_serial(self.serial):
                raise Close(CloseCode.POLICY, 403, "this key may not access this device")
            try:
                loaded, active = resolve_model(session, self.cache, self.serial, start.version)
            except ProblemError as exc:
                raise Close(CloseCode.POLICY, exc.status, exc.detail or exc.title) from exc
        missing = [a for a in start.axes if a not in loaded.axes]
        if missing:
            raise Close(
                CloseCode.POLICY,
                422,
                f"model version {loaded.version} has no axis {missing[0]!r}; it has {loaded.axes}",
            )
        return loaded, active, limit_key(principal)

    def _check_rate(self, principal: Principal) -> None:
        """Close 1013 with 429 when the key used up its rate limit: a start takes a token
        from the key's bucket, the one its HTTP requests take from (service.platform.ratelimit)."""
        retry_after_s = self.limiter.refuse(principal)
        if retry_after_s is not None:
            raise Close(
                CloseCode.OVERLOADED,
                429,
                f"{self.limiter.detail()} (a stream start is one); retry after {retry_after_s} s",
                retry_after_s=retry_after_s,
            )

    def _cleanup(self) -> None:
        if self.metrics is not None and self.session is not None:
            self.metrics.compensation.add(self.session.tally)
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

    async def _send(self, frame: str | bytes) -> None:
        """Send one frame; a client that left is noticed by the next receive."""
        try:  # noqa: SIM105 - contextlib.suppress costs a microsecond a frame
            if isinstance(frame, bytes):
                await self.ws.send_bytes(frame)
            elif self.ws.application_state == WebSocketState.CONNECTED:
                await self.ws.send_text(frame)
        except (WebSocketDisconnect, RuntimeError, OSError):
            pass

    async def _close(self, code: int) -> None:
        if self.ws.application_state == WebSocketState.CONNECTED:
            with contextlib.suppress(RuntimeError, OSError):
                await self.ws.close(code)

    # -------------------------------------------------------------- switches

    def _switch_due(self) -> bool:
        """Whether _switch has anything to do (no I/O), so that a frame need not await it."""
        if self.key_id is not None and self.cache.is_revoked(self.key_id):
            return True
        if self.pinned:
            return False
        active = self.cache.active_version(self.serial)
        return active is not None and active != self.session.version and active not in self.rejected

    async def _switch(self) -> None:
        """Switch to a newly activated version at this frame boundary (and end the stream
        when its key was revoked since it started)."""
        if self.key_id is not None and self.cache.is_revoked(self.key_id):
            raise Close(CloseCode.POLICY, 401, "the key of this stream was revoked")
        if time.monotonic() < self.retry_switch_at:
            return
        active = self.cache.active_version(self.serial)
        old = self.session.version
        try:
            new = await self.cache.get(self.serial, active)
            if new is None:
                raise ValueError(f"version {active} does not exist")
            announce = self.session.switch(new)
        except Exception as exc:
            if is_outage(exc):
                # The database is down for now: keep the cached model and try again later,
                # rather than refusing the version for the rest of the stream.
                self.retry_switch_at = time.monotonic() + RETRY_SWITCH_S
                log.warning(
                    "stream keeps model_version=%d: serial=%s, version %s not loadable now: %s",
                    old,
                    self.serial,
                    active,
                    exc,
                )
                return
            self.rejected.add(active)
            log.warning(
                "stream keeps model_version=%d: serial=%s cannot switch to %s: %s",
                old,
                self.serial,
                active,
                exc,
            )
            return
        log.info("stream switched: serial=%s model_version=%d -> %d", self.serial, old, active)
        await self._send(announce)


@router.websocket("/v1/devices/{serial}/stream")
async def stream(websocket: WebSocket, serial: str) -> None:
    """Compensate a device's samples frame by frame (protocol: `/asyncapi.json`)."""
    await _Connection(websocket, serial).run()


@router.get("/asyncapi.json", include_in_schema=False)
def asyncapi(request: Request) -> dict:
    """The stream's AsyncAPI 3 document (open, like `/openapi.json`), with this host as its
    server."""
    return asyncapi_document(request.headers.get("host"), secure=request.url.scheme == "https")
