"""Pure ASGI middleware: request body limit (413) and request id + access log + metrics."""

from __future__ import annotations

import json
import logging
import re
import time
import uuid

from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.platform.errors import PROBLEM_JSON, problem_body

access_log = logging.getLogger("service.access")
_REQUEST_ID_RE = re.compile(r"^[A-Za-z0-9._:-]{1,128}$")


def _printable(text: str) -> str:
    """`text` with control characters escaped (no forged log lines)."""
    return text if text.isprintable() else text.encode("unicode_escape").decode("ascii")


class BodyTooLarge(HTTPException):
    """Raised from `receive` when the streamed body passes the limit (answered as 413)."""

    def __init__(self, limit: int) -> None:
        super().__init__(413, f"request body larger than {limit} bytes")


async def _send_problem(send: Send, status: int, detail: str) -> None:
    body = json.dumps(problem_body(status, None, detail)).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", PROBLEM_JSON.encode()),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


class BodyLimitMiddleware:
    """413 problem when Content-Length, or the bytes actually streamed, exceed `max_bytes`."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.max_bytes
        for name, value in scope["headers"]:
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    await _send_problem(send, 400, "invalid Content-Length")
                    return
                if declared > limit:
                    await _send_problem(send, 413, f"request body larger than {limit} bytes")
                    return
        received = 0
        started = False

        async def limited_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise BodyTooLarge(limit)
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except BodyTooLarge as exc:
            if started:
                raise
            await _send_problem(send, 413, str(exc.detail))


class RequestLogMiddleware:
    """Echo or create `X-Request-ID`; log one line per request; count it in the metrics."""

    def __init__(self, app: ASGIApp, metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        request_id = None
        for name, value in scope["headers"]:
            if name == b"x-request-id":
                candidate = value.decode("latin-1")
                if _REQUEST_ID_RE.fullmatch(candidate):
                    request_id = candidate
                break
        request_id = request_id or uuid.uuid4().hex
        scope.setdefault("state", {})["request_id"] = request_id
        status = 500 if scope["type"] == "http" else 101
        start = time.perf_counter()

        async def send_with_id(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
                headers = list(message.get("headers", []))
                headers.append((b"x-request-id", request_id.encode()))
                message = {**message, "headers": headers}
            await send(message)

        try:
            # A WebSocket's messages need no header added: its frames skip the wrapper.
            await self.app(scope, receive, send_with_id if scope["type"] == "http" else send)
        finally:
            elapsed = time.perf_counter() - start
            route = scope.get("route")
            template = getattr(route, "path", None) or "unmatched"
            method = scope.get("method", "WS")
            serial = (scope.get("path_params") or {}).get("serial")
            access_log.info(
                "request_id=%s method=%s path=%s status=%s duration_ms=%.1f%s",
                request_id,
                method,
                _printable(scope.get("path", "")),
                status,
                elapsed * 1000.0,
                f" serial={serial}" if serial else "",
            )
            if self.metrics is not None:
                self.metrics.requests.labels(method, template, str(status)).inc()
                self.metrics.request_seconds.labels(template).observe(elapsed)
