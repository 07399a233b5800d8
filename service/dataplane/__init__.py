"""The data plane: the stream on its own port, on picows (a WebSocket stack with Cython
framing), beside the API in the same process (`server`: listening and stopping;
`connection`: one stream's socket around its StreamSession). Started with the app when
`settings.stream_port` is set (`drift serve --stream-port`, `DRIFT_STREAM_PORT`)."""

from __future__ import annotations

import signal
import threading
from typing import Any

from service.dataplane.server import DataPlane
from service.streaming.services import StreamServices

__all__ = ["DataPlane", "data_plane_port", "start", "stop"]


async def start(app: Any) -> None:
    """Start app.state.data_plane when the settings name a stream port (after the model
    cache: the streams use it)."""
    settings = app.state.settings
    app.state.data_plane = None
    if settings.stream_port is None:
        return
    plane = DataPlane(
        StreamServices.of(app.state),
        settings.host,
        settings.stream_port,
        reuse_port=settings.processes > 1,
        handshake_timeout_s=settings.header_timeout_s,
    )
    await plane.start()
    app.state.data_plane = plane
    _stop_on_sigterm(plane)


def _stop_on_sigterm(plane: DataPlane) -> None:
    """On SIGTERM, close the data plane's streams (1012) at once, as uvicorn closes the API
    port's, rather than after the requests in flight (at the lifespan's end); then let the
    server's own handler (uvicorn's graceful shutdown) run. Only the main thread receives
    signals (an app in a test client's thread keeps the lifespan's stop alone)."""
    if threading.current_thread() is not threading.main_thread():
        return
    previous = signal.getsignal(signal.SIGTERM)
    if not callable(previous):  # no server's handler to run after ours
        return

    def on_sigterm(signum: int, frame: Any) -> None:
        plane.stop_soon()
        previous(signum, frame)

    signal.signal(signal.SIGTERM, on_sigterm)


async def stop(app: Any) -> None:
    """Close the data plane's streams (1012) and stop listening."""
    plane = getattr(app.state, "data_plane", None)
    if plane is not None:
        await plane.stop()
        app.state.data_plane = None


def data_plane_port(app: Any) -> int | None:
    """The port this process's data plane listens on (None: none runs)."""
    plane = getattr(app.state, "data_plane", None)
    return plane.port if plane is not None else None
