"""The stream handler's own CPU per frame, in process: the WebSocket handler's
`on_message` (its model-switch check, `StreamSession.handle`, the send) on a fake socket, so
neither uvicorn nor the network is in the figure. The 1,000-stream load pays
this on top of uvicorn's per-message cost (the echo ceiling's).

    python -m bench.bench_handler [--quick]
"""

from __future__ import annotations

import asyncio
import sys
import time
import types

import numpy as np
from starlette.websockets import WebSocketState

from models.drift import DriftModel
from models.simulate import simulate_runs
from service.api import stream as stream_api
from service.platform.metrics import make_metrics
from service.schemas.stream import StartMessage
from service.serving.cache import LoadedModel
from service.streaming import wire
from service.streaming.session import StreamSession


class _Cache:
    """The two ModelCache calls a frame makes: no revocation, version 1 active."""

    def is_revoked(self, key_id) -> bool:
        return False

    def active_version(self, serial: str) -> int:
        return 1


class _Socket:
    """Enough of a Starlette WebSocket for the data phase; counts the answers."""

    application_state = client_state = WebSocketState.CONNECTED

    def __init__(self) -> None:
        self.app = types.SimpleNamespace(
            state=types.SimpleNamespace(
                settings=types.SimpleNamespace(max_ws_frame_bytes=1 << 24),
                model_cache=_Cache(),
                streams=None,
                metrics=make_metrics(),
                rate_limiter=None,
                session_factory=None,
            )
        )
        self.sent = 0

    async def send_bytes(self, data: bytes) -> None:
        self.sent += 1


def _open_stream(model: DriftModel) -> tuple[stream_api._Connection, _Socket]:
    """A binary, one-axis, mode-off stream as the handler's start leaves it."""
    socket = _Socket()
    connection = stream_api._Connection(socket, "BENCH-1")
    connection.session = StreamSession(
        StartMessage(type="start", axes=["x"], format="binary"),
        LoadedModel("BENCH-1", 1, model, ""),
        max_frame_bytes=1 << 24,
    )
    return connection, socket


async def _per_frame(model: DriftModel, frame: int, n_frames: int, start_s: float) -> float:
    """Best of three passes: seconds of handler CPU per frame of `frame` samples."""
    messages = []
    for seq in range(n_frames):
        t = start_s + np.arange(seq * frame, (seq + 1) * frame) / 100.0
        data = wire.encode_columns(seq, [t, np.full(frame, -3.0)])
        messages.append({"type": "websocket.receive", "bytes": data})
    best = float("inf")
    for _ in range(3):
        connection, socket = _open_stream(model)
        started = time.perf_counter()
        for message in messages:
            await connection.on_message(message)
        best = min(best, (time.perf_counter() - started) / n_frames)
        assert socket.sent == n_frames
    return best


def rows(quick: bool = False) -> list[dict]:
    model = DriftModel().fit(simulate_runs(n_runs=9, seed=0)).prepare()
    out = []
    # frames cover 2,000 s (10) or 2,560 s (256) of a 100 Hz stream: within the training
    # range's table, or within its tail table when started 2 h after power-on
    for frame, n_frames, start_s, label in (
        (10, 20_000, 0.0, "after power-on"),
        (10, 20_000, 7200.0, "2 h after power-on (tail table)"),
        (256, 1_000, 0.0, "after power-on"),
    ):
        n_frames = n_frames // 10 if quick else n_frames
        per_frame = asyncio.run(_per_frame(model, frame, n_frames, start_s))
        out.append(
            {
                "benchmark": f"stream handler, binary frames of {frame}, {label}",
                "measured": per_frame * 1e6,
                "unit": "µs per frame",
                "reference": f"{frame / per_frame:,.0f} samples/s on one core; in process, "
                "no uvicorn (its per-message cost is the echo ceiling's)",
                "target": "(shown for context)",
                "ok": None,
            }
        )
    return out


if __name__ == "__main__":
    from bench.run import format_rows

    print(format_rows(rows(quick="--quick" in sys.argv)))
