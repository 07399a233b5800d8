"""One stream on the data plane: picows's frames to a StreamSession and its answers back.

picows parses the WebSocket framing in Cython and calls `on_ws_frame` for each frame from
the event loop's read callback, with no task or queue per message. A frame that the session
answers at once (`StreamSession.answers_now`: no switch due, small enough) is answered in
that call. Anything that must wait (the start, which reads the database; a model switch; a
frame big enough for a worker thread) goes to one task per connection, which takes the
messages in order; while it runs the socket is not read, so nothing piles up here.

Like service.api.stream, this is only the socket: what a message means is
service.streaming.session.
"""

from __future__ import annotations

import asyncio
import collections
import logging
from typing import TYPE_CHECKING

from picows import WSCloseCode, WSFrame, WSListener, WSMsgType, WSTransport

from service.schemas.stream import CloseCode
from service.streaming import session as stream_session
from service.streaming.errors import Close
from service.streaming.session import StreamSession, closing, disconnected

if TYPE_CHECKING:
    from service.dataplane.server import DataPlane

log = logging.getLogger("service.dataplane")

#: Seconds the server waits for the client's close frame after sending its own.
CLOSE_TIMEOUT_S = 5.0

_BINARY, _TEXT, _CONTINUATION, _CLOSE = (
    WSMsgType.BINARY,
    WSMsgType.TEXT,
    WSMsgType.CONTINUATION,
    WSMsgType.CLOSE,
)


class StreamConnection(WSListener):
    """One WebSocket of the data plane (see the module docstring)."""

    def __init__(self, plane: DataPlane, serial: str, authorization: str | None) -> None:
        self.plane = plane
        self.serial = serial
        self.authorization = authorization
        self.transport: WSTransport | None = None
        self.session: StreamSession | None = None
        self.closing = False  # our close frame is sent: the rest is discarded
        self._pending: collections.deque[str | bytes] = collections.deque()
        self._task: asyncio.Task | None = None
        self._fragments: list[bytes] | None = None  # a message in several frames
        self._fragments_text = False
        self._fragments_size = 0
        self._timer: asyncio.TimerHandle | None = None
        self._busy = self._blocked = False  # reading paused: a task runs / writes back up
        self._gone = False  # the connection closed

    # ------------------------------------------------------------- picows

    def on_ws_connected(self, transport: WSTransport) -> None:
        self.transport = transport
        self.plane.connections.add(self)
        self._timer = self.plane.loop.call_later(stream_session.START_TIMEOUT_S, self._no_start)

    def on_ws_frame(self, transport: WSTransport, frame: WSFrame) -> None:
        if self.closing:
            if frame.msg_type is _CLOSE:
                transport.disconnect()
            return
        kind = frame.msg_type
        whole = frame.fin and self._fragments is None  # a message in one frame
        if kind is _BINARY and whole:
            message: str | bytes = frame.get_payload_as_bytes()
        elif kind is _TEXT and whole:
            try:
                message = frame.get_payload_as_utf8_text()
            except UnicodeDecodeError:
                self._fail(Close(CloseCode.INVALID, 422, "a text frame is not valid UTF-8"))
                return
        else:
            message = self._other(frame)
            if message is None:
                return
        session = self.session
        if session is not None and self._task is None and session.answers_now(message):
            try:
                answer = session.handle(message)
            except Close as close:
                self._fail(close)
                return
            send = transport.send
            for out in answer.frames:
                send(_BINARY if type(out) is bytes else _TEXT, out)
            if answer.close is not None:
                self._end(answer.close)
            return
        self._later(message)

    def on_ws_disconnected(self, transport: WSTransport) -> None:
        self._gone = True
        self.plane.connections.discard(self)
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        if self._task is not None:
            self._task.cancel()
            self._task = None
        if not self.closing:
            disconnected(self.serial, self.session)
        if self.session is not None:
            self.session.close()

    def pause_writing(self) -> None:
        self._blocked = True
        self._reading()

    def resume_writing(self) -> None:
        self._blocked = False
        self._reading()

    # ----------------------------------------------------------- messages

    def _other(self, frame: WSFrame) -> str | bytes | None:
        """A fragment (the whole message once its last frame came) or a control frame."""
        kind = frame.msg_type
        limit = self.plane.max_message_bytes
        if kind is _BINARY or kind is _TEXT:  # the first fragment
            if self._fragments is not None:
                self._fail(Close(CloseCode.INVALID, 422, "a new message inside a fragmented one"))
                return None
            self._fragments, self._fragments_text = [], kind is _TEXT
            self._fragments_size = 0
        elif kind is _CONTINUATION:
            if self._fragments is None:
                self._fail(Close(CloseCode.INVALID, 422, "a continuation frame with no message"))
                return None
        elif kind is _CLOSE:
            self._echo_close(frame)
            return None
        else:  # ping (answered by picows), pong
            return None
        self._fragments_size += frame.payload_size
        if self._fragments_size > limit:
            self._fail(Close(CloseCode.TOO_BIG, 413, f"frame larger than {limit} bytes"))
            return None
        self._fragments.append(frame.get_payload_as_bytes())
        if not frame.fin:
            return None
        data, text = b"".join(self._fragments), self._fragments_text
        self._fragments = None
        if not text:
            return data
        try:
            return data.decode()
        except UnicodeDecodeError:
            self._fail(Close(CloseCode.INVALID, 422, "a text frame is not valid UTF-8"))
            return None

    def _later(self, message: str | bytes) -> None:
        """Queue a message for the connection's task (started if none runs)."""
        self._pending.append(message)
        if self._task is None:
            if self._timer is not None:  # the start message came
                self._timer.cancel()
                self._timer = None
            self._busy = True
            self._reading()
            self._task = self.plane.loop.create_task(self._drain())

    async def _drain(self) -> None:
        """Take the queued messages in order: the start, then frames that must wait."""
        try:
            while self._pending and not self.closing:
                message = self._pending.popleft()
                if self.session is None:
                    session = await StreamSession.open(
                        self.plane.services, self.serial, self.authorization, message
                    )
                    if self._gone:  # the client left while the start was read
                        session.close()
                        return
                    self.session = session
                    self._send(session.ready)
                    continue
                answer = await self.session.answer(message)
                for out in answer.frames:
                    self._send(out)
                if answer.close is not None:
                    self._end(answer.close)
        except Close as close:
            self._fail(close)
        except asyncio.CancelledError:
            raise
        except Exception:  # a bug: the stream ends, the server goes on
            log.exception("stream failed: serial=%s", self.serial)
            self._fail(Close(CloseCode.INTERNAL, 500, "internal error"))
        finally:
            self._task = None
            self._busy = False
            self._reading()

    # ------------------------------------------------------------- output

    def _send(self, frame: str | bytes) -> None:
        if not self._gone:
            self.transport.send(_BINARY if type(frame) is bytes else _TEXT, frame)

    def _fail(self, close: Close) -> None:
        """Send the error message of `close` (when it has one) and close with its code."""
        error = closing(close, self.serial, self.session)
        if error is not None and not self.closing:
            self._send(error)
        self._end(close.code)

    def _end(self, code: int) -> None:
        """Send our close frame, then wait (at most CLOSE_TIMEOUT_S) for the client's."""
        if self.closing or self._gone:
            return
        self.closing = True
        self._pending.clear()
        self.transport.send_close(WSCloseCode(code))
        if self._timer is not None:
            self._timer.cancel()
        self._timer = self.plane.loop.call_later(CLOSE_TIMEOUT_S, self.transport.disconnect)
        self._blocked = self._busy = False
        self._reading()

    def _echo_close(self, frame: WSFrame) -> None:
        """The client closes: answer with its code, then close the connection."""
        self.closing = True
        try:
            code = frame.get_close_code()
        except ValueError:
            code = WSCloseCode.OK
        if code is WSCloseCode.NO_INFO:
            code = WSCloseCode.OK
        self.transport.send_close(code)
        self.transport.disconnect()

    def _no_start(self) -> None:
        self._timer = None
        if self.session is None and self._task is None and not self.closing:
            self._fail(Close(CloseCode.POLICY, 408, "no start message in time"))

    def shutdown(self) -> None:
        """The server is stopping: close 1012 ("restarting: reconnect")."""
        self._end(CloseCode.RESTART)

    def _reading(self) -> None:
        """Read the socket unless a task runs or the client does not read its answers."""
        transport = self.transport.underlying_transport
        if self._gone or transport.is_closing():
            return
        if self._busy or self._blocked:
            transport.pause_reading()
        else:
            transport.resume_reading()
