"""The API port's HTTP protocol: uvicorn's, with a bound on how long a connection may take to
send a request head.

uvicorn closes a connection that stays silent after a response (`timeout_keep_alive`, 5 s),
but arms nothing before a connection's first request or while a request's head trickles in:
a client that opens a socket and sends nothing, or half a request line, keeps it (and its
file descriptor) for as long as it likes. `HeadTimeoutProtocol` closes a connection that has
no complete request head `settings.header_timeout_s` after it opened or after its previous
response; a request being served is left to its own bounds (a body's: middleware, 408), and
an upgraded WebSocket to the stream's.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any

from service.platform.settings import get_settings

try:  # the protocol uvicorn's "auto" picks
    import httptools  # noqa: F401
    from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol as _Protocol
except ImportError:  # pragma: no cover - httptools is a dependency
    from uvicorn.protocols.http.h11_impl import H11Protocol as _Protocol

log = logging.getLogger("service.platform.httpserver")

#: uvicorn's `http` option of `drift serve` (an import string: every worker imports it).
HTTP_PROTOCOL = "service.platform.httpserver:HeadTimeoutProtocol"


class HeadTimeoutProtocol(_Protocol):
    """uvicorn's HTTP/1.1 protocol, closing a connection with no complete request head in
    time (see the module docstring)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.header_timeout_s = get_settings().header_timeout_s
        self._head_timer: asyncio.TimerHandle | None = None

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm_head_timer()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing():
            self._arm_head_timer()

    def connection_lost(self, exc: Exception | None) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None
        super().connection_lost(exc)

    def _arm_head_timer(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
        self._head_timer = self.loop.call_later(self.header_timeout_s, self._head_timeout)

    def _head_timeout(self) -> None:
        self._head_timer = None
        transport = self.transport
        if transport.is_closing() or transport.get_protocol() is not self:
            return  # closed, or upgraded to a WebSocket (the stream bounds its own start)
        if self.cycle is not None and not self.cycle.response_complete:
            return  # its head came: the request is being served
        log.info("closing a connection with no request head in %g s", self.header_timeout_s)
        transport.close()
