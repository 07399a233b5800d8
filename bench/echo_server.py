"""The ceiling of the stream benchmark: a bare Starlette WebSocket echo.

It speaks just enough of the stream protocol for the load generator: the text `start`
message is answered with a text `ready`, then every binary or text frame is answered with
the same frame (same size), and `{"type": "stop"}` closes 1000. No model, no validation,
no metrics: what uvicorn + Starlette + the WebSocket implementation cost on their own.

    python -m bench.echo_server --port 8100 [--ws websockets] [--loop auto] [--deflate]

The uvicorn options default to what `drift serve` uses (service/cli/main.py), so the echo and
the service run on the same server settings.
"""

from __future__ import annotations

import argparse
import json

from starlette.applications import Starlette
from starlette.routing import WebSocketRoute
from starlette.websockets import WebSocket, WebSocketDisconnect

READY = json.dumps(
    {"type": "ready", "model_version": 0, "axes": ["x"], "unit": "mg", "lag_samples": 0}
)


async def echo(websocket: WebSocket) -> None:
    await websocket.accept()
    try:
        start = await websocket.receive_text()
        if json.loads(start).get("type") != "start":
            await websocket.close(1003)
            return
        await websocket.send_text(READY)
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
            data = message.get("bytes")
            if data is not None:
                await websocket.send_bytes(data)
                continue
            text = message.get("text") or ""
            if text.startswith('{"type":"stop"') or text.startswith('{"type": "stop"'):
                await websocket.close(1000)
                return
            await websocket.send_text(text)
    except WebSocketDisconnect:
        return


app = Starlette(routes=[WebSocketRoute("/v1/devices/{serial}/stream", echo)])


def server_options(argv: list[str] | None = None) -> dict:
    """uvicorn's keyword arguments for the echo: `drift serve`'s unless overridden."""
    from service.cli.main import UVICORN_OPTIONS as opts

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--ws", default=opts.get("ws", "auto"))
    parser.add_argument("--loop", default=opts.get("loop", "auto"))
    parser.add_argument(
        "--deflate",
        action=argparse.BooleanOptionalAction,
        default=opts.get("ws_per_message_deflate", True),
        help="permessage-deflate (uvicorn ws_per_message_deflate)",
    )
    args = parser.parse_args(argv)
    return {
        "host": args.host,
        "port": args.port,
        "ws": args.ws,
        "loop": args.loop,
        "ws_per_message_deflate": args.deflate,
        "log_level": "warning",
        "access_log": False,
    }


def main(argv: list[str] | None = None) -> None:
    import uvicorn

    uvicorn.run(app, **server_options(argv))


if __name__ == "__main__":
    main()
