"""A stream frame's own CPU, in process, with no socket: what both ports run per frame.

- `StreamSession.answers_now` and `handle` (the stream's logic: decode, the checks, the
  compensator, the answer's encoding, the frame counts), on frames of 10, 100 and 256 rows
  sampled at 100 Hz: just after power-on, 2 h after it (the tail table) and a day after it
  (far beyond the training runs' span, where a stream spends most of its hours). Target:
  the tail costs what power-on costs (a frame's cost does not depend on how long the
  device has been on).
- The same frames with `uncertainty: true` (σ per axis in each answer). Target: at most
  × 1.3 of the frames without it.
- The data plane's adapter around it (`StreamConnection.on_ws_frame` on picows frames, a
  transport that only counts what is sent), in the tail: what the data plane adds to
  `handle`, before picows's framing and the socket (bench_servers measures those).

    python -m bench.bench_handler [--quick]
"""

from __future__ import annotations

import sys
import time
import types
from functools import partial

import numpy as np
from picows import WSMsgType
from picows.picows import _make_test_ws_frame

from bench.timing import min_interleaved
from models.drift import DriftModel
from models.simulate import simulate_runs
from service.dataplane.connection import StreamConnection
from service.schemas.stream import StartMessage
from service.serving.cache import LoadedModel
from service.streaming import wire
from service.streaming.session import StreamSession

FS_HZ = 100.0
#: The tail may cost at most this much more than just after power-on (the noise of a
#: best-of-five figure on this machine).
TAIL_RATIO = 1.2
#: Asking for the uncertainty may cost at most this much per sample.
UNCERTAINTY_RATIO = 1.3
START_S = {"after power-on": 0.0, "2 h after power-on": 7200.0, "a day after power-on": 86400.0}


def _session(model: DriftModel, uncertainty: bool = False) -> StreamSession:
    """A binary, one-axis, mode-off stream as its start leaves it."""
    start = StartMessage(type="start", axes=["x"], format="binary", uncertainty=uncertainty)
    return StreamSession(start, LoadedModel("BENCH-1", 1, model, ""), max_frame_bytes=1 << 24)


def _frames(rows: int, n_frames: int, start_s: float) -> list[bytes]:
    out = []
    for seq in range(n_frames):
        t = start_s + np.arange(seq * rows, (seq + 1) * rows) / FS_HZ
        out.append(wire.encode_columns(seq, [t, np.full(rows, -3.0)]))
    return out


def handle_us(
    model: DriftModel, rows: int, n_frames: int, start_s: float, uncertainty: bool = False
) -> float:
    """Best of five passes: µs per frame of `answers_now` + `handle`."""
    frames = _frames(rows, n_frames, start_s)
    best = float("inf")
    for _ in range(5):
        session = _session(model, uncertainty)
        answers_now, handle = session.answers_now, session.handle
        started = time.perf_counter()
        for frame in frames:
            if answers_now(frame):
                handle(frame)
        best = min(best, (time.perf_counter() - started) / n_frames)
        assert session.frames == n_frames
    return best * 1e6


class _Transport:
    """What StreamConnection uses of a picows transport on the hot path; counts sends."""

    def __init__(self) -> None:
        self.sent = 0
        self.underlying_transport = types.SimpleNamespace(is_closing=lambda: False)

    def send(self, kind, data) -> None:
        self.sent += 1


def data_plane_us(model: DriftModel, rows: int, n_frames: int, start_s: float) -> float:
    """Best of five passes: µs per frame of the data plane's `on_ws_frame` (with handle)."""
    frames = [
        _make_test_ws_frame(WSMsgType.BINARY, frame, True, False)
        for frame in _frames(rows, n_frames, start_s)
    ]
    plane = types.SimpleNamespace(connections=set(), loop=None, max_message_bytes=1 << 24)
    best = float("inf")
    for _ in range(5):
        connection = StreamConnection(plane, "BENCH-1", None)
        transport = connection.transport = _Transport()
        connection.session = _session(model)
        on_frame = connection.on_ws_frame
        started = time.perf_counter()
        for frame in frames:
            on_frame(transport, frame)
        best = min(best, (time.perf_counter() - started) / n_frames)
        assert transport.sent == n_frames
    return best * 1e6


def rows(quick: bool = False) -> list[dict]:
    model = DriftModel().fit(simulate_runs(n_runs=9, seed=0)).prepare()
    span_s = max(run.t_s[-1] for run in simulate_runs(n_runs=9, seed=0))
    scale = 10 if quick else 1
    counts = {10: 20_000 // scale, 100: 4_000 // scale, 256: 2_000 // scale}
    out = []
    for frame, n_frames in counts.items():
        measured = {label: handle_us(model, frame, n_frames, s) for label, s in START_S.items()}
        first = measured["after power-on"]
        for label, us in measured.items():
            tail = label != "after power-on"
            out.append(
                {
                    "benchmark": f"stream handler, binary frames of {frame} at 100 Hz, {label}",
                    "measured": us,
                    "unit": "µs per frame",
                    "reference": f"{frame / us * 1e6:,.0f} samples/s on one core; "
                    + (
                        f"× {us / first:.2f} of after power-on ({first:.1f} µs, same run)"
                        if tail
                        else f"the training runs span {span_s:.0f} s"
                    )
                    + "; StreamSession.answers_now + handle, in process, no socket",
                    "target": f"≤ × {TAIL_RATIO} of after power-on" if tail else "(reference)",
                    "ok": us <= TAIL_RATIO * first if tail else None,
                }
            )
    for frame, n_frames in ((10, counts[10]), (256, counts[256])):
        for label in ("after power-on", "a day after power-on"):
            start_s = START_S[label]
            # interleaved, the best of each: the machine's noise is slower than a pass
            plain, sigma = min_interleaved(
                partial(handle_us, model, frame, n_frames, start_s),
                partial(handle_us, model, frame, n_frames, start_s, True),
            )
            out.append(
                {
                    "benchmark": f"stream handler with uncertainty, frames of {frame}, {label}",
                    "measured": sigma,
                    "unit": "µs per frame",
                    "reference": f"× {sigma / plain:.2f} of the same frames without it "
                    f"({plain:.1f} µs, same run): σ per axis after the compensated axes",
                    "target": f"≤ × {UNCERTAINTY_RATIO} of without",
                    "ok": sigma <= UNCERTAINTY_RATIO * plain,
                }
            )
    for frame, n_frames in ((10, counts[10]), (256, counts[256])):
        start_s = START_S["a day after power-on"]
        plane = data_plane_us(model, frame, n_frames, start_s)
        alone = handle_us(model, frame, n_frames, start_s)
        out.append(
            {
                "benchmark": f"data plane adapter, binary frames of {frame}, a day after power-on",
                "measured": plane,
                "unit": "µs per frame",
                "reference": f"handle alone {alone:.1f} µs (same run): the adapter adds "
                f"{plane - alone:.1f} µs; StreamConnection.on_ws_frame on picows frames, "
                "no socket",
                "target": "(shown for context)",
                "ok": None,
            }
        )
    return out


if __name__ == "__main__":
    from bench.run import format_rows

    print(format_rows(rows(quick="--quick" in sys.argv)))
