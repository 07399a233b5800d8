"""The two ports that answer a stream, for tests: the API port (Starlette's test client, in
process) and the data plane (a real socket to the app's picows server, which the test
client's lifespan runs on its event loop). `connect(client, url, port)` gives either one
the test client's WebSocket interface, so one protocol test runs against both."""

from __future__ import annotations

import contextlib
import json
from typing import Any

from starlette.websockets import WebSocketDisconnect
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection
from websockets.sync.client import connect as ws_connect

#: The ports a stream test runs against.
PORTS = ("api", "dataplane")
TIMEOUT_S = 20.0


class DataPlaneSocket:
    """A websockets client to the data plane, with the interface of Starlette's
    WebSocketTestSession (the methods the tests use): a close from the server is a
    WebSocketDisconnect with its code."""

    def __init__(self, base: str, url: str, headers: dict | None = None) -> None:
        self.target = base + url
        self.headers = headers or {}
        self.ws: ClientConnection | None = None

    def __enter__(self) -> DataPlaneSocket:
        self.ws = ws_connect(
            self.target,
            additional_headers=self.headers,
            max_size=None,
            open_timeout=TIMEOUT_S,
            legacy=True,  # opened here, closed by __exit__
        )
        return self

    def __exit__(self, *exc: object) -> None:
        self.ws.close()

    # ------------------------------------------------------------ sending

    def send_text(self, data: str) -> None:
        self._send(data)

    def send_bytes(self, data: bytes) -> None:
        self._send(data)

    def send_json(self, data: Any) -> None:
        self._send(json.dumps(data))

    def _send(self, data: str | bytes) -> None:
        # a server that already closed is seen by the next receive, as in Starlette's
        with contextlib.suppress(ConnectionClosed):
            self.ws.send(data)

    # ---------------------------------------------------------- receiving

    def receive(self) -> dict:
        """The next message as the test client gives it ({"type": "websocket.send", "text"
        | "bytes"}, or {"type": "websocket.close", "code"})."""
        try:
            data = self.ws.recv(timeout=TIMEOUT_S)
        except ConnectionClosed as closed:
            code = closed.rcvd.code if closed.rcvd is not None else 1006
            return {"type": "websocket.close", "code": code}
        key = "text" if isinstance(data, str) else "bytes"
        return {"type": "websocket.send", key: data}

    def _data(self, key: str) -> Any:
        message = self.receive()
        if message["type"] == "websocket.close":
            raise WebSocketDisconnect(message["code"])
        assert key in message, f"expected a {key} message, got {message}"
        return message[key]

    def receive_text(self) -> str:
        return self._data("text")

    def receive_bytes(self) -> bytes:
        return self._data("bytes")

    def receive_json(self) -> Any:
        return json.loads(self._data("text"))

    def close(self, code: int = 1000) -> None:
        self.ws.close(code)


def data_plane_base(app) -> str:
    """ws://host:port of an app's data plane (its lifespan running)."""
    plane = app.state.data_plane
    assert plane is not None, "the app runs no data plane (settings.stream_port)"
    return f"ws://127.0.0.1:{plane.port}"


def connect(client, url: str, port: str, headers: dict | None = None):
    """A WebSocket to `url` of the test client's app, on the API port or the data plane."""
    if port == "api":
        return client.websocket_connect(url, headers=headers or {})
    if port == "dataplane":
        return DataPlaneSocket(data_plane_base(client.app), url, headers)
    raise ValueError(f"unknown port {port!r}")
