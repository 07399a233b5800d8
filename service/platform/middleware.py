"""Pure ASGI middleware: request bodies decoded and bounded (gzip, size 413, time 408) and
request id + access log + metrics."""

from __future__ import annotations

import json
import logging
import re
import time
import uuid
import zlib
from dataclasses import dataclass

import anyio
from starlette.exceptions import HTTPException
from starlette.requests import ClientDisconnect
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.platform.errors import CLIENT_CLOSED_REQUEST, PROBLEM_JSON, problem_body
from service.platform.settings import Settings

access_log = logging.getLogger("service.access")
log = logging.getLogger("service.platform.middleware")
_REQUEST_ID_RE = re.compile(r"^[A-Za-z0-9._:-]{1,128}$")


def _printable(text: str) -> str:
    """`text` with control characters escaped (no forged log lines)."""
    return text if text.isprintable() else text.encode("unicode_escape").decode("ascii")


class BodyError(HTTPException):
    """A request body refused while it is read (raised from `receive`, answered as a problem
    by the app's handlers; a Starlette HTTPException, so FastAPI's own body reading passes it
    on instead of answering 400)."""


class BodyTooLarge(BodyError):
    """The body, as sent or inflated, passes the limit (413)."""

    def __init__(self, limit: int) -> None:
        super().__init__(413, f"request body larger than {limit} bytes")


class BodyTimeout(BodyError):
    """The body does not arrive in time (408; the connection is closed, its rest unread)."""

    def __init__(self, detail: str) -> None:
        super().__init__(408, detail, headers={"Connection": "close"})


class UnsupportedEncoding(BodyError):
    """A Content-Encoding other than gzip or identity (415, with what is accepted)."""

    def __init__(self, value: str) -> None:
        super().__init__(
            415,
            f"Content-Encoding {value!r} is not accepted: a body may be gzip or identity "
            "(one coding) or have none",
            headers={"Accept-Encoding": ", ".join(ACCEPTED_ENCODINGS)},
        )


class BadEncoding(BodyError):
    """A body labelled gzip that is not gzip (400: its framing is broken, before any
    content could be judged, which is 422's)."""

    def __init__(self, detail: str) -> None:
        super().__init__(400, f"the body is not valid gzip: {detail}")


class ClientLeft(ClientDisconnect, BodyError):
    """The client went away before its body ended: a `ClientDisconnect` to the handlers
    (logged at INFO, counted 499), and an HTTPException so that FastAPI's body reading
    passes it on rather than answering 400."""

    def __init__(self) -> None:
        BodyError.__init__(self, CLIENT_CLOSED_REQUEST, "client disconnected")


#: Content codings a request body may have: gzip is inflated as it arrives; identity (or no
#: Content-Encoding) is the body as sent. "x-gzip" is gzip (RFC 9110 §8.4.1.3).
ACCEPTED_ENCODINGS = ("gzip", "identity")
#: Most bytes inflated per `receive`: bounded work per event-loop turn and bounded memory,
#: so a gzip bomb costs about the limit's worth of inflation before its 413, never more.
INFLATE_BYTES = 256 * 1024


def body_coding(headers: list[tuple[bytes, bytes]]) -> str | None:
    """ "gzip" or None (identity) for a request's Content-Encoding headers; 415 for any other
    coding or for several (a body gzipped twice is no upload's)."""
    values = [v.decode("latin-1") for n, v in headers if n == b"content-encoding"]
    codings = [c.strip().lower() for v in values for c in v.split(",") if c.strip()]
    if not codings:
        return None
    if len(codings) == 1 and codings[0] in ("gzip", "x-gzip"):
        return "gzip"
    if len(codings) == 1 and codings[0] == "identity":
        return None
    raise UnsupportedEncoding(", ".join(v.strip() for v in values))


@dataclass(frozen=True)
class BodyBounds:
    """What a request body may be: `max_bytes` as sent and decoded, and how long it may take
    (settings.body_idle_timeout_s, body_timeout_s, body_min_rate_bytes_s)."""

    max_bytes: int
    idle_s: float
    grace_s: float
    min_rate: float

    @classmethod
    def of(cls, settings: Settings) -> BodyBounds:
        return cls(
            settings.max_body_bytes,
            settings.body_idle_timeout_s,
            settings.body_timeout_s,
            settings.body_min_rate_bytes_s,
        )


class DecodedBody:
    """One request's `receive`, decoded and bounded: the body's chunks inflated when it is
    gzipped, at most `max_bytes` of them (as sent and as inflated: 413), each arriving within
    the time bounds (408); a client gone mid-body is `ClientLeft`. Once the body has ended,
    messages pass untouched (a response listening for the disconnect waits unbounded)."""

    def __init__(
        self, receive: Receive, bounds: BodyBounds, coding: str | None, where: str
    ) -> None:
        self._receive = receive
        self.bounds = bounds
        self.where = where  # "POST /path", for the log
        self.inflater = zlib.decompressobj(wbits=31) if coding == "gzip" else None
        self.pending = b""  # received gzip not yet inflated
        self.wire_done = False  # the last wire message of the body came
        self.done = False  # the body's last message was handed on
        self.sent = 0  # bytes received from the client
        self.size = 0  # bytes handed on (inflated)
        self.started: float | None = None  # when the app first asked for the body

    async def __call__(self) -> Message:
        if self.done:
            return await self._receive()
        if self.inflater is None:  # as sent: `_wire` bounds it
            message = await self._wire()
            self.done = not message.get("more_body", False)
            return message
        while True:
            while self.pending:
                out = self._inflate()
                if out:
                    self._count(len(out))
                    return {"type": "http.request", "body": out, "more_body": True}
            if self.wire_done:
                if self.sent and not self.inflater.eof:
                    raise BadEncoding("it ends inside its gzip stream")
                self.done = True
                return {"type": "http.request", "body": b"", "more_body": False}
            message = await self._wire()
            self.pending = message.get("body", b"")
            self.wire_done = not message.get("more_body", False)

    def _count(self, n: int) -> None:
        self.size += n
        if self.size > self.bounds.max_bytes:
            raise BodyTooLarge(self.bounds.max_bytes)

    def _inflate(self) -> bytes:
        """Up to INFLATE_BYTES of the pending gzip, inflated (several members in a row are
        one body, as RFC 1952 allows)."""
        inflater = self.inflater
        try:
            if inflater.eof:
                inflater = self.inflater = zlib.decompressobj(wbits=31)
            out = inflater.decompress(self.pending, INFLATE_BYTES)
        except zlib.error as exc:
            raise BadEncoding(str(exc).removeprefix("Error -3 while decompressing data: ")) from exc
        self.pending = inflater.unused_data if inflater.eof else inflater.unconsumed_tail
        return out

    async def _wire(self) -> Message:
        """The next `http.request` message of the body from the client, in time."""
        bounds = self.bounds
        now = time.monotonic()
        if self.started is None:
            self.started = now
        deadline = self.started + bounds.grace_s + self.sent / bounds.min_rate
        wait = min(bounds.idle_s, deadline - now)
        message = None
        if wait > 0:
            with anyio.move_on_after(wait):
                message = await self._receive()
        if message is None:
            log.info("request body timed out: %s after %d bytes", self.where, self.sent)
            raise BodyTimeout(
                f"the request body did not arrive in time (no bytes for {bounds.idle_s:g} s, "
                f"or slower than {bounds.min_rate:g} bytes/s after {bounds.grace_s:g} s)"
            )
        if message["type"] == "http.disconnect":
            raise ClientLeft()
        self.sent += len(message.get("body", b""))
        if self.sent > bounds.max_bytes:
            raise BodyTooLarge(bounds.max_bytes)
        return message


async def _send_problem(
    send: Send, status: int, detail: str, headers: dict[str, str] | None = None
) -> None:
    body = json.dumps(problem_body(status, None, detail)).encode()
    extra = [(k.lower().encode("latin-1"), v.encode("latin-1")) for k, v in (headers or {}).items()]
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", PROBLEM_JSON.encode()),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
                *[h for h in extra if h[0] != b"connection"],
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


class BodyLimitMiddleware:
    """Every request body through `DecodedBody`: Content-Encoding gzip inflated (any other
    coding: 415), the size limit on the bytes sent and on the bytes inflated (413; a declared
    Content-Length over it at once), the time bounds (408). One place for every body: the
    uploads read it chunk by chunk, FastAPI reads the others whole, both through here."""

    def __init__(self, app: ASGIApp, settings: Settings) -> None:
        self.app = app
        self.bounds = BodyBounds.of(settings)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.bounds.max_bytes
        headers = scope["headers"]
        for name, value in headers:
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    await _send_problem(send, 400, "invalid Content-Length")
                    return
                if declared > limit:
                    await _send_problem(send, 413, f"request body larger than {limit} bytes")
                    return
        body_receive = self._body_receive(scope, receive)
        started = False

        async def tracking_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, body_receive, tracking_send)
        except BodyError as exc:  # raised where the app's handlers do not answer it
            if started:
                raise
            await _send_problem(send, exc.status_code, str(exc.detail), exc.headers)

    def _body_receive(self, scope: Scope, receive: Receive) -> Receive:
        """The request's `receive` as the app sees it."""
        headers = scope["headers"]
        if any(name == b"content-encoding" for name, _ in headers):
            # the app sees the body decoded: no coding, nor the coded body's length
            drop = (b"content-encoding", b"content-length")
            scope["headers"] = [(n, v) for n, v in headers if n not in drop]
        try:
            coding = body_coding(headers)
        except UnsupportedEncoding as exc:
            refused = exc

            async def refuse() -> Message:
                raise refused  # when the body is read: a request that reads none is served

            return refuse
        where = f"{scope.get('method', '')} {_printable(scope.get('path', ''))}"
        return DecodedBody(receive, self.bounds, coding, where)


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
