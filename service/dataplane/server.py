"""The data plane's server: `WS /v1/devices/{serial}/stream` alone, on picows, on its own
port, in the API's process and on its event loop.

It shares everything with the API port (service.streaming.services: one model cache, one
registry of open streams, one rate limiter, one set of metrics), so a stream is served and
counted alike whichever port it came in on; only the WebSocket stack differs. Any other
path gets 404 before the upgrade. With several processes (`drift serve --processes N`) each
listens on the port with SO_REUSEPORT and the kernel spreads the connections.
"""

from __future__ import annotations

import asyncio
import logging
import re
from urllib.parse import unquote

from picows import WSUpgradeRequest, ws_create_server

from service.dataplane.connection import StreamConnection
from service.streaming.services import StreamServices

log = logging.getLogger("service.dataplane")

_PATH = re.compile(rb"/v1/devices/([^/?#]+)/stream(?:\?.*)?")
#: The largest WebSocket message read at all (uvicorn's default too); a stream refuses what
#: is over its own limit (settings.max_ws_frame_bytes, close 1009) with an error message.
MAX_MESSAGE_BYTES = 16 * 1024 * 1024
#: Seconds the open streams have to take their close (1012) when the server stops.
STOP_GRACE_S = 2.0


class DataPlane:
    """The data plane of one process: `start` listens, `stop` closes every stream 1012."""

    def __init__(
        self,
        services: StreamServices,
        host: str,
        port: int,
        reuse_port: bool = False,
        *,
        handshake_timeout_s: float,
    ) -> None:
        self.services = services
        self.host, self.requested_port, self.reuse_port = host, port, reuse_port
        #: Seconds a connection may take to send its upgrade request before it is closed
        #: (settings.header_timeout_s; the start message then has its own bound).
        self.handshake_timeout_s = handshake_timeout_s
        self.max_message_bytes = max(MAX_MESSAGE_BYTES, 2 * services.max_frame_bytes)
        self.connections: set[StreamConnection] = set()
        self.loop: asyncio.AbstractEventLoop | None = None
        self.port: int | None = None  # the port listened on (requested 0: the system's)
        self._server: asyncio.Server | None = None
        self._stopping: asyncio.Task | None = None

    def _route(self, request: WSUpgradeRequest) -> StreamConnection | None:
        """The listener of an upgrade request (None: 404)."""
        match = _PATH.fullmatch(request.path)
        if match is None:
            return None
        serial = unquote(match.group(1).decode("latin-1"))
        return StreamConnection(self, serial, request.headers.get("authorization"))

    async def start(self) -> None:
        # picows logs every connection at INFO (the streams log their own start and end)
        # and, below DEBUG, the bytes it reads, the upgrade request's key included: warnings
        # and errors only
        logging.getLogger("picows").setLevel(logging.WARNING)
        self.loop = asyncio.get_running_loop()
        self._server = await ws_create_server(
            self._route,
            self.host,
            self.requested_port,
            max_frame_size=self.max_message_bytes,
            websocket_handshake_timeout=self.handshake_timeout_s,
            logger_name="dataplane",
            reuse_port=self.reuse_port or None,
        )
        self.port = self._server.sockets[0].getsockname()[1]
        log.info("data plane listening on ws://%s:%d", self.host, self.port)

    def stop_soon(self) -> None:
        """`stop` from a signal handler (any thread)."""
        self.loop.call_soon_threadsafe(self._stop_task)

    def _stop_task(self) -> asyncio.Task:
        if self._stopping is None:
            self._stopping = self.loop.create_task(self._stop())
        return self._stopping

    async def stop(self) -> None:
        """Stop listening, close every open stream with 1012 (reconnect), and wait a little
        for them to go (once, however often it is called)."""
        if self._server is not None:
            await self._stop_task()

    async def _stop(self) -> None:
        self._server.close()
        for connection in list(self.connections):
            connection.shutdown()
        deadline = self.loop.time() + STOP_GRACE_S
        while self.connections and self.loop.time() < deadline:
            await asyncio.sleep(0.02)
        for connection in list(self.connections):
            connection.transport.disconnect(graceful=False)
        self._server = None
        log.info("data plane stopped")
