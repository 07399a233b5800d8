"""The ceilings of the stream benchmarks: a bare WebSocket echo on each stack a stream runs
on.

Each speaks just enough of the stream protocol for the load generator: the text `start`
message is answered with a text `ready`, then every binary or text frame is answered with
the same frame (same size), and `{"type": "stop"}` closes 1000. No model, no validation,
no metrics: what the WebSocket stack costs on its own.

- `--stack starlette` (the default): Starlette under uvicorn, with the options of `drift
  serve` (service/cli/main.py), the API port's stack;
- `--stack picows`: picows on uvloop, the data plane's stack (service/dataplane), each
  frame echoed from picows's read callback with its payload as a memoryview (no copy of
  ours: the barest use of picows).

    python -m bench.echo_server --port 8100 [--stack picows] [--ws websockets] [--loop auto]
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
    parser.add_argument("--stack", choices=["starlette", "picows"], default="starlette")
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
        "stack": args.stack,
        "host": args.host,
        "port": args.port,
        "ws": args.ws,
        "loop": args.loop,
        "ws_per_message_deflate": args.deflate,
        "log_level": "warning",
        "access_log": False,
    }


def _picows_echo(host: str, port: int) -> None:
    """The echo on picows (uvloop), until killed."""

    import uvloop
    from picows import WSCloseCode, WSListener, WSMsgType, ws_create_server

    class Echo(WSListener):
        started = False

        def on_ws_frame(self, transport, frame) -> None:
            kind = frame.msg_type
            if kind is WSMsgType.BINARY:
                transport.send(WSMsgType.BINARY, frame.get_payload_as_memoryview())
            elif kind is WSMsgType.TEXT:
                text = frame.get_payload_as_utf8_text()
                if not self.started:
                    self.started = True
                    transport.send(WSMsgType.TEXT, READY)
                elif text.startswith(('{"type":"stop"', '{"type": "stop"')):
                    transport.send_close(WSCloseCode.OK)
                    transport.disconnect()
                else:
                    transport.send(WSMsgType.TEXT, text)
            elif kind is WSMsgType.CLOSE:
                transport.send_close(frame.get_close_code())
                transport.disconnect()

    async def serve() -> None:
        server = await ws_create_server(lambda request: Echo(), host, port)
        await server.serve_forever()

    uvloop.run(serve())


def main(argv: list[str] | None = None) -> None:
    options = server_options(argv)
    if options.pop("stack") == "picows":
        _picows_echo(options["host"], options["port"])
        return
    import uvicorn

    uvicorn.run(app, **options)


if __name__ == "__main__":
    main()
