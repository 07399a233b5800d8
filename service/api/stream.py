"""`WS /v1/devices/{serial}/stream` on the API port: frame-by-frame compensation (docs/api.md
"Compensation"), for browsers, the dashboard and simple clients; fleets stream to the data
plane (service.dataplane), the same protocol on its own port.

Protocol: the client's text `start` message → `ready`; then data frames, each answered in
order: JSON `samples` → `compensated`, or binary (service.streaming.wire) → binary; `flush`
answers what is held back, `stop` flushes and closes 1000. When another version is
activated (and the start did not pin one) the stream switches at the next frame and first
sends `{"type": "model", "model_version": N}`. Faults: `{"type": "error", "status",
"detail"}`, then a close code (service.schemas.stream.CLOSE_MEANINGS). The messages, the
frame layout and the codes are published as an AsyncAPI document (service.api.asyncapi,
`/asyncapi.json`).

This module is the socket: what a message means is `service.streaming.session`.
"""

from __future__ import annotations

import contextlib

from fastapi import APIRouter, Request, WebSocket
from starlette.websockets import WebSocketDisconnect, WebSocketState

from service.api.asyncapi import asyncapi_document
from service.api.deps import StreamServicesDep
from service.dataplane import data_plane_port
from service.platform.strict_json import StrictJsonRoute
from service.streaming.session import (
    Close,
    StreamSession,
    closing,
    disconnected,
    first_message,
)

router = APIRouter(tags=["compensation"], route_class=StrictJsonRoute)


@router.websocket("/v1/devices/{serial}/stream")
async def stream(websocket: WebSocket, serial: str, services: StreamServicesDep) -> None:
    """Compensate a device's samples frame by frame (protocol: `/asyncapi.json`)."""
    await websocket.accept()
    session = None
    try:
        first = _payload(await first_message(websocket.receive))
        session = await StreamSession.open(
            services,
            serial,
            websocket.headers.get("authorization"),
            first,
        )
        await _send(websocket, session.ready)
        receive = websocket.receive
        while True:
            frame = _payload(await receive())
            if session.answers_now(frame):
                answer = session.handle(frame)
            else:
                answer = await session.answer(frame)
            for out in answer.frames:
                await _send(websocket, out)
            if answer.close is not None:
                await _close(websocket, answer.close)
                return
    except Close as close:
        error = closing(close, serial, session)
        if error is not None:
            await _send(websocket, error)
        await _close(websocket, close.code)
    except WebSocketDisconnect:
        disconnected(serial, session)
    finally:
        if session is not None:
            session.close()


def _payload(message: dict) -> str | bytes:
    """A received ASGI message's frame (WebSocketDisconnect when the client left)."""
    frame = message.get("bytes")
    if frame is not None:
        return frame
    if message["type"] == "websocket.disconnect":
        raise WebSocketDisconnect(message.get("code", 1000))
    return message.get("text") or ""


async def _send(websocket: WebSocket, frame: str | bytes) -> None:
    """Send one frame; a client that left is noticed by the next receive."""
    try:  # noqa: SIM105 - contextlib.suppress costs a microsecond a frame
        if isinstance(frame, bytes):
            await websocket.send_bytes(frame)
        elif websocket.application_state == WebSocketState.CONNECTED:
            await websocket.send_text(frame)
    except (WebSocketDisconnect, RuntimeError, OSError):
        pass


async def _close(websocket: WebSocket, code: int) -> None:
    if websocket.application_state == WebSocketState.CONNECTED:
        with contextlib.suppress(RuntimeError, OSError):
            await websocket.close(code)


@router.get("/asyncapi.json", include_in_schema=False)
def asyncapi(request: Request) -> dict:
    """The stream's AsyncAPI 3 document (open, like `/openapi.json`), with this host as its
    server (and the data plane's port beside it, when this process runs one)."""
    return asyncapi_document(
        request.headers.get("host"),
        secure=request.url.scheme == "https",
        stream_port=data_plane_port(request.app),
    )
