"""`drift stream`: replay a CSV over the compensation WebSocket and print what it did.

    drift stream --url ws://127.0.0.1:8000 --serial S --token T --csv run.csv [--axes x,y] \
        [--unit g] [--frame 256] [--format json|binary] [--denoise off|causal|lag] [--rate HZ]

The CSV has a header `t_s,<axes>[,temp_c]` (axes x, y, z; the MPU6050 names ax_g, ay_g,
az_g are read as x, y, z in g); `--axes` streams some of them (default: all). The CSV's
temperature is sent when the model uses it. `--url` is the server's base URL (ws://,
wss://, http:// or https://) or the full stream URL.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from service import wire
from service.recordings import read_recording


@dataclass
class Replay:
    """A CSV's samples: t_s, {axis: values}, temperature or None, and the unit guessed."""

    t_s: np.ndarray
    axes: dict[str, np.ndarray]
    temperature: np.ndarray | None
    unit_hint: str


def read_csv(path: Path) -> Replay:
    """Read a replay CSV (see the module docstring); axes without a unit suffix are mg."""
    rec = read_recording(path, default_unit="mg")
    return Replay(rec.t_s, rec.axes, rec.temperature_c, rec.single_unit())


def stream_url(url: str, serial: str) -> str:
    """The WebSocket URL of `serial`'s stream from a base or full URL."""
    url = url.rstrip("/")
    for http, ws in (("http://", "ws://"), ("https://", "wss://")):
        if url.startswith(http):
            url = ws + url[len(http) :]
    if "/stream" not in url:
        url += f"/v1/devices/{serial}/stream"
    return url


@dataclass
class Result:
    """What a replay did."""

    frames: int = 0
    samples_sent: int = 0
    versions: list[int] = field(default_factory=list)
    lag_samples: int = 0
    rtt_s: list[float] = field(default_factory=list)
    t_s: list[np.ndarray] = field(default_factory=list)
    out: dict[str, list[np.ndarray]] = field(default_factory=dict)
    elapsed_s: float = 0.0


def _take(result: Result, axes: list[str], t: np.ndarray, values: dict[str, np.ndarray]) -> None:
    result.t_s.append(t)
    for a in axes:
        result.out.setdefault(a, []).append(values[a])


def _take_rows(result: Result, axes: list[str], frame: bytes) -> None:
    _seq, rows = wire.decode(frame, 1 + len(axes))
    _take(result, axes, rows[:, 0], {a: rows[:, i + 1] for i, a in enumerate(axes)})


def _receive_answer(ws, fmt: str, axes: list[str], result: Result) -> None:
    """Read messages until the answer to the last data frame (noting model switches)."""
    while True:
        message = ws.recv()
        if isinstance(message, bytes):
            _take_rows(result, axes, message)
            return
        doc = json.loads(message)
        if doc["type"] == "model":
            result.versions.append(doc["model_version"])
        elif doc["type"] == "error":
            raise RuntimeError(f"server error {doc['status']}: {doc['detail']}")
        elif doc["type"] == "compensated":
            _take(result, axes, np.asarray(doc["t_s"]), {a: np.asarray(doc[a]) for a in axes})
            return


def replay(
    url: str,
    token: str,
    data: Replay,
    *,
    unit: str,
    frame: int = 256,
    fmt: str = "json",
    denoise: str = "off",
    rate_hz: float | None = None,
    version: int | None = None,
) -> Result:
    """Send `data` frame by frame, waiting for each answer; returns what came back."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    axes = list(data.axes)
    result = Result()
    with connect(url, additional_headers={"Authorization": f"Bearer {token}"}, max_size=None) as ws:
        ws.send(
            json.dumps(
                {
                    "type": "start",
                    "axes": axes,
                    "unit": unit,
                    "version": version,
                    "denoise": denoise,
                    "format": fmt,
                }
            )
        )
        ready = json.loads(ws.recv())
        if ready.get("type") != "ready":
            raise RuntimeError(f"server refused the stream: {ready}")
        result.versions.append(ready["model_version"])
        result.lag_samples = int(ready.get("lag_samples", 0))
        temperature = data.temperature if ready.get("temperature") else None
        if ready.get("temperature") and temperature is None:
            raise RuntimeError("the model uses temperature, and the CSV has no temp_c column")
        began = time.perf_counter()
        n = len(data.t_s)
        for seq, lo in enumerate(range(0, n, frame)):
            sl = slice(lo, min(n, lo + frame))
            if rate_hz:
                time.sleep(max(0.0, began + lo / rate_hz - time.perf_counter()))
            sent = time.perf_counter()
            if fmt == "binary":
                cols = [data.t_s[sl]] + [data.axes[a][sl] for a in axes]
                if temperature is not None:
                    cols.append(temperature[sl])
                ws.send(wire.encode_columns(seq, cols))
            else:
                doc = {"type": "samples", "seq": seq, "t_s": data.t_s[sl].tolist()}
                doc.update({a: data.axes[a][sl].tolist() for a in axes})
                if temperature is not None:
                    doc["temperature_c"] = temperature[sl].tolist()
                ws.send(json.dumps(doc))
            _receive_answer(ws, fmt, axes, result)
            result.rtt_s.append(time.perf_counter() - sent)
            result.frames += 1
            result.samples_sent += sl.stop - sl.start
        ws.send(json.dumps({"type": "stop"}))
        try:
            while True:
                message = ws.recv()
                if isinstance(message, bytes) or json.loads(message)["type"] == "compensated":
                    if isinstance(message, bytes):
                        _take_rows(result, axes, message)
                    else:
                        doc = json.loads(message)
                        _take(
                            result,
                            axes,
                            np.asarray(doc["t_s"]),
                            {a: np.asarray(doc[a]) for a in axes},
                        )
        except ConnectionClosed:
            pass
        result.elapsed_s = time.perf_counter() - began
    return result


def summary(data: Replay, result: Result, unit: str) -> str:
    """The printed report of a replay."""
    received = sum(len(t) for t in result.t_s)
    lines = [
        f"frames: {result.frames}  samples sent: {result.samples_sent}  "
        f"received: {received}  lag_samples: {result.lag_samples}",
        "model version: " + " -> ".join(str(v) for v in result.versions),
        f"elapsed: {result.elapsed_s:.3f} s  "
        f"({result.samples_sent / max(result.elapsed_s, 1e-9):,.0f} samples/s, "
        f"{result.frames / max(result.elapsed_s, 1e-9):,.0f} frames/s)",
    ]
    if result.rtt_s:
        rtt = np.asarray(result.rtt_s) * 1e3
        lines.append(
            f"round trip: p50 {np.percentile(rtt, 50):.2f} ms  p99 {np.percentile(rtt, 99):.2f} ms"
        )
    lines.append(
        f"{'axis':<5} {'raw mean':>12} {'raw std':>12} {'comp mean':>12} {'comp std':>12}  ({unit})"
    )
    for a, raw in data.axes.items():
        comp = np.concatenate(result.out.get(a, [np.empty(0)]))
        cm = f"{comp.mean():12.6g}" if comp.size else f"{'-':>12}"
        cs = f"{comp.std():12.6g}" if comp.size else f"{'-':>12}"
        lines.append(f"{a:<5} {raw.mean():12.6g} {raw.std():12.6g} {cm} {cs}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Entry point of `drift stream`."""
    try:
        data = read_csv(Path(args.csv))
        if args.axes:
            wanted = [a.strip() for a in args.axes.split(",") if a.strip()]
            missing = [a for a in wanted if a not in data.axes]
            if missing:
                raise ValueError(f"the CSV has no axis {missing[0]!r}; it has {list(data.axes)}")
            data = Replay(
                data.t_s, {a: data.axes[a] for a in wanted}, data.temperature, data.unit_hint
            )
    except (OSError, ValueError) as exc:
        print(f"drift stream: {exc}", file=sys.stderr)
        return 2
    unit = args.unit or data.unit_hint
    url = stream_url(args.url, args.serial)
    try:
        result = replay(
            url,
            args.token,
            data,
            unit=unit,
            frame=args.frame,
            fmt=args.format,
            denoise=args.denoise,
            rate_hz=args.rate,
            version=args.version,
        )
    except Exception as exc:  # connection refused, closed with an error, ...
        print(f"drift stream: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    print(summary(data, result, unit))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `drift stream` to the `drift` parser."""
    p = subparsers.add_parser(
        "stream",
        help="replay a CSV over the compensation WebSocket",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--url", default="ws://127.0.0.1:8000", help="server base or stream URL")
    p.add_argument("--serial", required=True)
    p.add_argument("--token", required=True, help="an API key with the 'stream' scope")
    p.add_argument("--csv", required=True, help="t_s,<axes>[,temp_c] (or ax_g,ay_g,az_g)")
    p.add_argument("--axes", default=None, help="comma-separated axes to stream (default: all)")
    p.add_argument(
        "--unit",
        choices=["g", "mg", "m/s2"],
        default=None,
        help="unit of the CSV's axes (default: g for *_g columns, else mg)",
    )
    p.add_argument("--frame", type=int, default=256, help="samples per frame")
    p.add_argument("--format", choices=["json", "binary"], default="json")
    p.add_argument("--denoise", choices=["off", "causal", "lag"], default="off")
    p.add_argument(
        "--rate",
        type=float,
        default=None,
        help="pace at HZ samples/s (default: as fast as answered)",
    )
    p.add_argument("--version", type=int, default=None, help="pin a model version")
    p.set_defaults(func=run)
