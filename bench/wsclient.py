"""A minimal asyncio WebSocket client (RFC 6455) for the load generator.

The `websockets` asyncio client spent about 90 µs of CPU per frame round trip in the load
generator (two tasks woken per frame, a queue, its own framing in Python); with the
generator on the same two cores as the server, that CPU is taken from the server under
test and its scheduling delays end up in the measured round trips. websockets' Sans-I/O
`ClientProtocol` behind an `asyncio.Protocol` like this one still cost about 14 µs a frame
more (docs/design-choices.md). This client does only what the generator needs, with no task
per message:

- the opening handshake (`Sec-WebSocket-Accept` checked), no extensions;
- masked frames out (`send`), as RFC 6455 requires of a client;
- whole frames in, handed to `on_message` as `bytes` (binary) or `str` (text);
  fragmented messages are refused, since neither server under test sends them;
- ping answered with pong; the closing handshake (`closed` holds the close code).

    conn = await connect("ws://127.0.0.1:8000/v1/devices/X/stream", {"Authorization": ...})
    conn.send('{"type": "start"}')
    ready = await conn.recv()          # until on_message is set: messages queue for recv()
    conn.on_message = handle            # from now on: a callback per message
"""

from __future__ import annotations

import asyncio
import base64
import collections
import hashlib
import os
import random
from collections.abc import Callable
from urllib.parse import urlsplit

try:
    from websockets.speedups import apply_mask  # C; the websockets package is installed
except ImportError:  # pragma: no cover

    def apply_mask(data: bytes, mask: bytes) -> bytes:
        n = len(data)
        key = int.from_bytes((mask * (n // 4 + 1))[:n], "little")
        return (int.from_bytes(data, "little") ^ key).to_bytes(n, "little")


__all__ = ["WsClient", "WsError", "connect"]

_GUID = b"258EAFA5-E914-47DA-95CA-C5AB0DC85B11"
OP_CONT, OP_TEXT, OP_BINARY, OP_CLOSE, OP_PING, OP_PONG = 0x0, 0x1, 0x2, 0x8, 0x9, 0xA
_MAX_HEADER = 64 * 1024


class WsError(Exception):
    """A protocol violation, a refused handshake or a lost connection."""


def encode_frame(opcode: int, payload: bytes, mask: bytes) -> bytes:
    """One final, masked client frame."""
    n = len(payload)
    if n < 126:
        head = bytes((0x80 | opcode, 0x80 | n))
    elif n < 65536:
        head = bytes((0x80 | opcode, 0x80 | 126)) + n.to_bytes(2, "big")
    else:
        head = bytes((0x80 | opcode, 0x80 | 127)) + n.to_bytes(8, "big")
    return head + mask + apply_mask(payload, mask)


class WsClient(asyncio.Protocol):
    """One client connection (see the module docstring)."""

    def __init__(self, host: str, path: str, headers: dict[str, str], max_size: int) -> None:
        self._key = base64.b64encode(os.urandom(16)).decode()
        lines = [
            f"GET {path} HTTP/1.1",
            f"Host: {host}",
            "Upgrade: websocket",
            "Connection: Upgrade",
            f"Sec-WebSocket-Key: {self._key}",
            "Sec-WebSocket-Version: 13",
            *(f"{k}: {v}" for k, v in headers.items()),
        ]
        self._request = ("\r\n".join(lines) + "\r\n\r\n").encode("latin-1")
        self.max_size = max_size
        loop = asyncio.get_running_loop()
        self.handshake: asyncio.Future[None] = loop.create_future()
        self.closed: asyncio.Future[int] = loop.create_future()  # the close code
        self.on_message: Callable[[bytes | str], None] | None = None
        self._queue: collections.deque[bytes | str] = collections.deque()
        self._waiter: asyncio.Future[None] | None = None
        self._buf = b""
        self._open = False
        self._close_sent = False
        self.transport: asyncio.Transport | None = None

    # ------------------------------------------------------------ sending

    def send(self, message: bytes | str) -> None:
        """Send one text (str) or binary (bytes) message."""
        if isinstance(message, str):
            self._write(OP_TEXT, message.encode())
        else:
            self._write(OP_BINARY, message)

    def close(self, code: int = 1000) -> None:
        """Start the closing handshake (the server answers and closes the connection)."""
        if self._close_sent or self.transport is None or self.transport.is_closing():
            return  # already closing, or the connection is gone
        self._write(OP_CLOSE, code.to_bytes(2, "big"))
        self._close_sent = True

    def _write(self, opcode: int, payload: bytes) -> None:
        if self.transport is None or self.transport.is_closing():
            raise WsError("the connection is closed")
        self.transport.write(encode_frame(opcode, payload, random.randbytes(4)))

    # ---------------------------------------------------------- receiving

    async def recv(self) -> bytes | str:
        """The next message, while no `on_message` callback is set."""
        while not self._queue:
            if self.closed.done():
                raise WsError(f"the connection closed ({self.closed.result()})")
            self._waiter = asyncio.get_running_loop().create_future()
            await self._waiter
        return self._queue.popleft()

    def _deliver(self, message: bytes | str) -> None:
        if self.on_message is not None:
            self.on_message(message)
            return
        self._queue.append(message)
        self._wake()

    def _wake(self) -> None:
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)

    # ----------------------------------------------------- asyncio.Protocol

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]
        self.transport.write(self._request)

    def data_received(self, data: bytes) -> None:
        buf = self._buf + data if self._buf else data
        if not self._open:
            end = buf.find(b"\r\n\r\n")
            if end < 0:
                self._buf = buf
                if len(buf) > _MAX_HEADER:
                    self._fail(WsError("handshake response too long"))
                return
            self._check_handshake(buf[:end])
            buf = buf[end + 4 :]
            if not self._open:
                return
        pos, size = 0, len(buf)
        while size - pos >= 2:
            b0, b1 = buf[pos], buf[pos + 1]
            n, head = b1 & 0x7F, 2
            if n == 126:
                if size - pos < 4:
                    break
                n, head = int.from_bytes(buf[pos + 2 : pos + 4], "big"), 4
            elif n == 127:
                if size - pos < 10:
                    break
                n, head = int.from_bytes(buf[pos + 2 : pos + 10], "big"), 10
            if b1 & 0x80:
                self._fail(WsError("the server masked a frame"))
                return
            if n > self.max_size:
                self._fail(WsError(f"a frame of {n} bytes exceeds max_size {self.max_size}"))
                return
            if size - pos < head + n:
                break
            payload = buf[pos + head : pos + head + n]
            pos += head + n
            self._frame(b0, payload)
            if self.closed.done():
                return
        self._buf = buf[pos:] if pos < size else b""

    def _frame(self, b0: int, payload: bytes) -> None:
        opcode = b0 & 0x0F
        if opcode == OP_BINARY and b0 & 0x80:
            self._deliver(payload)
        elif opcode == OP_TEXT and b0 & 0x80:
            try:
                text = payload.decode()
            except UnicodeDecodeError:
                self._fail(WsError("a text frame is not valid UTF-8"))
                return
            self._deliver(text)
        elif opcode == OP_PING:
            if not self.transport.is_closing():
                self._write(OP_PONG, payload)
        elif opcode == OP_PONG:
            pass
        elif opcode == OP_CLOSE:
            code = int.from_bytes(payload[:2], "big") if len(payload) >= 2 else 1005
            if not self._close_sent and not self.transport.is_closing():
                self._write(OP_CLOSE, payload[:2])
                self._close_sent = True
            self._set_closed(code)
            self.transport.close()
        else:
            self._fail(WsError(f"unsupported frame: opcode {opcode}, fin {bool(b0 & 0x80)}"))

    def _check_handshake(self, head: bytes) -> None:
        lines = head.decode("latin-1").split("\r\n")
        status = lines[0].split(" ", 2)
        headers = {}
        for line in lines[1:]:
            name, _, value = line.partition(":")
            headers[name.strip().lower()] = value.strip()
        accept = base64.b64encode(hashlib.sha1(self._key.encode() + _GUID).digest()).decode()
        if len(status) < 2 or status[1] != "101":
            self._fail(WsError(f"handshake refused: {lines[0]}"))
        elif headers.get("sec-websocket-accept") != accept:
            self._fail(WsError("handshake: wrong Sec-WebSocket-Accept"))
        else:
            self._open = True
            self.handshake.set_result(None)

    def _set_closed(self, code: int) -> None:
        if not self.closed.done():
            self.closed.set_result(code)
        self._wake()

    def _fail(self, exc: Exception) -> None:
        if not self.handshake.done():
            self.handshake.set_exception(exc)
        if self.transport is not None:
            self.transport.close()
        self._set_closed(1002)

    def connection_lost(self, exc: Exception | None) -> None:
        if not self.handshake.done():
            self.handshake.set_exception(WsError(f"connection lost during the handshake: {exc}"))
        self._set_closed(1006)


async def connect(url: str, headers: dict[str, str], max_size: int = 2**24) -> WsClient:
    """Open a WebSocket connection to `url` (ws://host:port/path) and finish its handshake."""
    parts = urlsplit(url)
    if parts.scheme != "ws" or parts.hostname is None:
        raise ValueError(f"expected a ws:// URL, got {url!r}")
    path = parts.path + (f"?{parts.query}" if parts.query else "")
    port = parts.port or 80
    loop = asyncio.get_running_loop()
    _, conn = await loop.create_connection(
        lambda: WsClient(f"{parts.hostname}:{port}", path or "/", headers, max_size),
        parts.hostname,
        port,
    )
    await conn.handshake
    return conn
