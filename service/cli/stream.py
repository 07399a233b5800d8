"""`drift stream`: replay a CSV over the compensation WebSocket and print what it did.

    drift stream --url ws://127.0.0.1:8000 --serial S --token T --csv run.csv [--axes x,y] \
        [--unit g] [--frame 256] [--format json|binary] [--denoise off|causal|lag] [--rate HZ] \
        [--version N] [--retries 5]

The CSV has a header `t_s,<axes>[,temp_c]` (axes x, y, z; the MPU6050 names ax_g, ay_g,
az_g are read as x, y, z in g); `--axes` streams some of them (default: all). The start
declares whether frames carry temperature: they do exactly when the CSV has it, so a model
that needs temperature the CSV lacks refuses the stream at once, and a version activated
later that needs it is not switched to (the server says why; printed as a warning). `--url`
is the server's base URL (ws://, wss://, http:// or https://: the API port or the data
plane's) or the full stream URL.

When the connection drops or the server restarts (close 1012, 1001; through a balancer,
the device is then routed to another replica), the replay reconnects, starts again on the
same model version and sends again the frames not yet answered: each frame is answered
exactly once.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Collection, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from models.units import to_mg
from service.cli.recordings import nominal_input_mg, read_recording
from service.streaming import wire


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
    answered: list[int] = field(default_factory=list)  # the seq of each answer, in order
    reconnects: int = 0
    t_s: list[np.ndarray] = field(default_factory=list)
    out: dict[str, list[np.ndarray]] = field(default_factory=dict)
    sigma: dict[str, list[np.ndarray]] = field(default_factory=dict)  # with --uncertainty
    elapsed_s: float = 0.0


def _take(
    result: Result,
    axes: list[str],
    t: np.ndarray,
    values: dict[str, np.ndarray],
    sigma: dict[str, np.ndarray] | None = None,
) -> None:
    result.t_s.append(t)
    for a in axes:
        result.out.setdefault(a, []).append(values[a])
        if sigma is not None:
            result.sigma.setdefault(a, []).append(sigma[a])


def _take_rows(result: Result, axes: list[str], frame: bytes, uncertainty: bool) -> None:
    n = len(axes)
    _seq, rows = wire.decode(frame, 1 + n * (2 if uncertainty else 1))
    values = {a: rows[:, i + 1] for i, a in enumerate(axes)}
    sigma = {a: rows[:, 1 + n + i] for i, a in enumerate(axes)} if uncertainty else None
    _take(result, axes, rows[:, 0], values, sigma)


def _take_answer(result: Result, axes: list[str], message, uncertainty: bool) -> dict | None:
    """Take `message` when it is an answer (binary rows, a `compensated` message); any
    other text message, parsed."""
    if isinstance(message, bytes):
        _take_rows(result, axes, message, uncertainty)
        return None
    doc = json.loads(message)
    if doc["type"] != "compensated":
        return doc
    values = {a: np.asarray(doc[a]) for a in axes}
    given = doc.get("uncertainty")
    sigma = {a: np.asarray(given[a]) for a in axes} if given else None
    _take(result, axes, np.asarray(doc["t_s"]), values, sigma)
    return None


def _receive_answer(ws, axes: list[str], result: Result, uncertainty: bool = False) -> None:
    """Read messages until the answer to the last data frame (noting model switches)."""
    while (doc := _take_answer(result, axes, ws.recv(), uncertainty)) is not None:
        if doc["type"] == "model":
            if doc.get("detail"):  # the stream stays on its version
                print(f"drift stream: warning: {doc['detail']}", file=sys.stderr)
            else:
                result.versions.append(doc["model_version"])
        elif doc["type"] == "error":
            raise RuntimeError(f"server error {doc['status']}: {doc['detail']}")


#: Close codes after which a replay reconnects: the server going away (1001), restarting
#: (1012, uvicorn on SIGTERM), overloaded (1013, "retry later"), and 1006, a connection
#: that dropped without a close frame.
RECONNECT_CODES = frozenset({1001, 1006, 1012, 1013})
#: HTTP answers to the upgrade that mean "no replica right now" (a balancer's).
RECONNECT_STATUSES = frozenset({502, 503, 504})


def should_reconnect(exc: BaseException) -> bool:
    """Whether a failure is the connection or the server going away (reconnect and resume)
    rather than the server refusing the stream (an error message, a policy close)."""
    from websockets.exceptions import ConnectionClosed, InvalidStatus

    if isinstance(exc, ConnectionClosed):
        return exc.rcvd is None or exc.rcvd.code in RECONNECT_CODES
    if isinstance(exc, InvalidStatus):
        return exc.response.status_code in RECONNECT_STATUSES
    return isinstance(exc, OSError)  # refused, reset, timed out


def backoff_s(attempt: int, base_s: float = 0.2, cap_s: float = 5.0) -> float:
    """The wait before reconnect attempt `attempt` (1, 2, ...): doubling, capped."""
    return min(cap_s, base_s * 2 ** (attempt - 1))


def unanswered(sent: Iterable[int], answered: Collection[int]) -> list[int]:
    """The seqs of `sent` whose answer has not arrived, in order: what a reconnected stream
    sends again, so that every frame is answered exactly once."""
    return [seq for seq in sent if seq not in answered]


def resume_start(start: dict, versions: list[int]) -> dict:
    """The start message of a reconnect: the first one, pinned to the version that was
    answering (the frames after the drop are compensated by the model of those before)."""
    return {**start, "version": start.get("version") or versions[-1]}


def _open(ws, start: dict) -> dict:
    """Send `start`; the server's ready message (RuntimeError when it refuses)."""
    ws.send(json.dumps(start))
    ready = json.loads(ws.recv())
    if ready.get("type") != "ready":
        raise RuntimeError(f"server refused the stream: {ready}")
    if start.get("format") == "binary" and ready.get("binary_layout") != wire.LAYOUT:
        # another layout's frames would be misread, not refused
        raise RuntimeError(
            f"the server's binary frames are layout {ready.get('binary_layout')}, "
            f"this client's {wire.LAYOUT}"
        )
    return ready


def _send_frame(ws, fmt: str, seq: int, cols: list[np.ndarray], axes: list[str]) -> None:
    if fmt == "binary":
        ws.send(wire.encode_columns(seq, cols))
        return
    doc = {"type": "samples", "seq": seq, "t_s": cols[0].tolist()}
    doc.update({a: cols[i + 1].tolist() for i, a in enumerate(axes)})
    if len(cols) > len(axes) + 1:
        doc["temperature_c"] = cols[-1].tolist()
    ws.send(json.dumps(doc))


def _stop(ws, axes: list[str], result: Result, uncertainty: bool = False) -> None:
    """Send stop and take what the server still held back, until it closes."""
    from websockets.exceptions import ConnectionClosed

    try:
        ws.send(json.dumps({"type": "stop"}))
        while True:
            _take_answer(result, axes, ws.recv(), uncertainty)
    except ConnectionClosed:
        pass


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
    retries: int = 5,
    uncertainty: bool = False,
    connect: Callable | None = None,
) -> Result:
    """Send `data` frame by frame, waiting for each answer; returns what came back.

    Once the stream is open, when the connection drops or the server goes away
    (`should_reconnect`), reconnects up to `retries` times in a row (`backoff_s` apart),
    starts again pinned to the version that was answering and sends again the frames not
    yet answered (`unanswered`). With `denoise` causal or lag the new stream's window
    starts afresh at that frame, and in lag mode the samples the closed stream still held
    back are not recovered (`summary` shows received < sent)."""
    if connect is None:
        from websockets.sync.client import connect

    axes = list(data.axes)
    result = Result()
    start = {
        "type": "start",
        "axes": axes,
        "unit": unit,
        "version": version,
        "denoise": denoise,
        "format": fmt,
        "temperature": data.temperature is not None,
        "uncertainty": uncertainty,
    }
    n = len(data.t_s)
    slices = [slice(lo, min(n, lo + frame)) for lo in range(0, n, frame)]
    answered: set[int] = set()
    failures = 0
    began = time.perf_counter()
    while True:
        try:
            with connect(
                url, additional_headers={"Authorization": f"Bearer {token}"}, max_size=None
            ) as ws:
                if not result.versions:
                    ready = _open(ws, start)
                    result.versions.append(ready["model_version"])
                    result.lag_samples = int(ready.get("lag_samples", 0))
                    began = time.perf_counter()
                else:
                    ready = _open(ws, resume_start(start, result.versions))
                    if ready["model_version"] != result.versions[-1]:
                        raise RuntimeError(f"resumed on another model version: {ready}")
                temperature = data.temperature
                columns = ready.get("columns_in")
                expected = ["t_s", *axes] + (["temp_c"] if temperature is not None else [])
                if columns != expected:  # what the start declared
                    raise RuntimeError(f"the server reads rows as {columns}, not {expected}")
                for seq in unanswered(range(len(slices)), answered):
                    sl = slices[seq]
                    if rate_hz:
                        time.sleep(max(0.0, began + sl.start / rate_hz - time.perf_counter()))
                    sent = time.perf_counter()
                    cols = [data.t_s[sl]] + [data.axes[a][sl] for a in axes]
                    if temperature is not None:
                        cols.append(temperature[sl])
                    _send_frame(ws, fmt, seq, cols, axes)
                    _receive_answer(ws, axes, result, uncertainty)
                    answered.add(seq)
                    failures = 0
                    result.answered.append(seq)
                    result.rtt_s.append(time.perf_counter() - sent)
                    result.frames += 1
                    result.samples_sent += sl.stop - sl.start
                _stop(ws, axes, result, uncertainty)
                break
        except Exception as exc:
            # a stream that never opened is not retried: the URL, key or serial is wrong
            if not result.versions or not should_reconnect(exc) or failures >= retries:
                raise
            failures += 1
            result.reconnects += 1
            time.sleep(backoff_s(failures))
    result.elapsed_s = time.perf_counter() - began
    return result


def summary(data: Replay, result: Result, unit: str) -> str:
    """The printed report of a replay."""
    received = sum(len(t) for t in result.t_s)
    lines = [
        f"frames: {result.frames}  samples sent: {result.samples_sent}  "
        f"received: {received}  lag_samples: {result.lag_samples}",
        "model version: " + " -> ".join(str(v) for v in result.versions),
        f"reconnects: {result.reconnects}",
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
        f"error: the RMS about the axis's input (the nominal one, its mean rounded to a whole g), "
        f"in {unit}"
    )
    lines.append(
        f"{'axis':<5} {'input':>9} {'raw mean':>12} {'raw std':>12} {'comp mean':>12} "
        f"{'comp std':>12} {'raw error':>12} {'comp error':>12}"
    )
    per_mg = float(to_mg(1.0, unit)) if unit != "lsb" else None
    for a, raw in data.axes.items():
        comp = np.concatenate(result.out.get(a, [np.empty(0)]))
        ref = 0.0 if per_mg is None else nominal_input_mg(raw * per_mg) / per_mg
        cells = [f"{raw.mean():12.6g}", f"{raw.std():12.6g}"]
        if comp.size:
            cells += [f"{comp.mean():12.6g}", f"{comp.std():12.6g}"]
        else:
            cells += [f"{'-':>12}", f"{'-':>12}"]
        cells.append(f"{_rms(raw - ref):12.6g}")
        cells.append(f"{_rms(comp - ref):12.6g}" if comp.size else f"{'-':>12}")
        lines.append(f"{a:<5} {ref:9.6g} " + " ".join(cells))
    if result.sigma:
        lines.append(f"uncertainty: the 1-σ of the drift each sample still holds, in {unit}")
        for a in data.axes:
            sigma = np.concatenate(result.sigma.get(a, [np.empty(0)]))
            if sigma.size:
                lines.append(
                    f"{a:<5} first {sigma[0]:.4g}  median {np.median(sigma):.4g}  "
                    f"last {sigma[-1]:.4g}"
                )
    return "\n".join(lines)


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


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
            retries=args.retries,
            uncertainty=args.uncertainty,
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
    p.add_argument(
        "--retries",
        type=int,
        default=5,
        help="reconnects in a row after a drop or a server restart (0: none)",
    )
    p.add_argument(
        "--uncertainty",
        action="store_true",
        help="ask for each sample's 1-σ (the version's error model) and report it",
    )
    p.set_defaults(func=run)
