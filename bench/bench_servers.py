"""The cost of one stream message on each server, every run's server CPU per answered frame:

- **ports**: the stream on the data plane (picows, `drift serve --stream-port`) and on the
  API port (uvicorn), beside the bare picows echo and the bare Starlette echo
  (bench/echo_server.py) of the same frames; closed loop (one client process, one frame in
  flight per stream): 64 streams of 256-row binary frames, 256 streams of 10-row frames.
  The four take turns, round after round, in one sitting; the median run of each is shown.
  The data plane is adopted only with a gain: at least × 1.5 the frames per core of the API
  port, and at most × 2.5 (256 rows) / × 2.0 (10 rows) the picows echo's CPU per frame.
- **asgi**: the same app (`drift serve`'s factory, `service.cli.main:serve_app`) under uvicorn
  with each of its WebSocket implementations and under granian, on the 1,000-stream load of
  bench/bench_load.py (100 Hz, binary frames of 10, every kept answer compared with
  `/compensate`): which server the API port runs on.

    python -m bench.bench_servers [--quick] [--only ports,asgi]
"""

from __future__ import annotations

import contextlib
import sys
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

from bench.loadgen import LoadResult, LoadSpec, Server, drift_server, echo_server, run_load
from bench.loadgen.servers import ASGI_SERVERS, DRIFT_SERVE
from bench.loadgen.traffic import fleet_load

#: The stream ports' comparison: closed-loop loads, (streams, rows per frame).
CLOSED_LOOPS = ((64, 256), (256, 10))
#: Done when, on the data plane, CPU per frame ≤ this × the picows echo's (by rows).
ECHO_RATIO = {256: 2.5, 10: 2.0}
#: ... and frames per core ≥ this × the API port's.
GAIN = 1.5
DATA_PLANE, API_PORT, PICOWS_ECHO, STARLETTE_ECHO = (
    "stream on the data plane (picows)",
    "stream on the API port (uvicorn)",
    "bare picows echo",
    "bare Starlette echo (uvicorn)",
)


def cpu_us_per_frame(r: LoadResult) -> float:
    """The server's CPU per answered frame (µs): the cost of one message."""
    return r.server_cpu_pct / 100.0 * 1e6 / max(r.frames_per_s, 1e-9)


def _median(runs: list[LoadResult]) -> LoadResult:
    return sorted(runs, key=cpu_us_per_frame)[len(runs) // 2]


def _errors(runs: list[LoadResult]) -> int:
    return sum(len(x.errors) + len(x.mismatches) for x in runs)


# ------------------------------------------------------------------------------ ports


def closed_loop(streams: int, frame: int, quick: bool) -> LoadSpec:
    """`streams` streams of `frame`-row binary frames, one in flight each, one client."""
    return LoadSpec(
        streams=streams // 4 if quick else streams,
        frame=frame,
        in_flight=1,
        duration_s=2.0 if quick else 8.0,
        processes=1,
        verify_every=16,
    )


@contextlib.contextmanager
def _echo(stack: str) -> Iterator[Server]:
    with echo_server(["--stack", stack]) as server:
        yield server


def compare_ports(quick: bool = False) -> dict[tuple[int, int], dict[str, list[LoadResult]]]:
    """Every target's runs of each closed-loop load, in interleaved rounds: the two echoes,
    then one `drift serve` answering on both ports (the order of the ports alternating)."""
    rounds = 1 if quick else 3
    runs: dict[tuple[int, int], dict[str, list[LoadResult]]] = {
        load: {name: [] for name in (DATA_PLANE, API_PORT, PICOWS_ECHO, STARLETTE_ECHO)}
        for load in CLOSED_LOOPS
    }
    with tempfile.TemporaryDirectory() as tmp:
        url = _trained_database(tmp, "ports.db")
        for k in range(rounds):
            for load in CLOSED_LOOPS:
                spec = closed_loop(*load, quick)
                for name, stack in ((PICOWS_ECHO, "picows"), (STARLETTE_ECHO, "starlette")):
                    with _echo(stack) as echo:
                        result = run_load(echo, replace(spec, echo=True))
                    _note(runs[load][name], name, result)
                with drift_server(tmp, database_url=url) as srv:
                    ports = ((DATA_PLANE, "dataplane"), (API_PORT, "api"))
                    for name, port in ports if k % 2 == 0 else ports[::-1]:
                        _note(runs[load][name], name, run_load(srv.via(port), spec))
    return runs


def _note(runs: list[LoadResult], name: str, result: LoadResult) -> None:
    print(
        f"[servers] {name}: {cpu_us_per_frame(result):.1f} µs/frame; {result.summary()}",
        file=sys.stderr,
    )
    runs.append(result)


def port_rows(quick: bool = False) -> list[dict]:
    out = []
    for (_, frame), by_target in compare_ports(quick).items():
        cost = {name: cpu_us_per_frame(_median(r)) for name, r in by_target.items()}
        picows, starlette = cost[PICOWS_ECHO], cost[STARLETTE_ECHO]
        gain = cost[API_PORT] / cost[DATA_PLANE]  # frames per core, data plane / API port
        for name, target_runs in by_target.items():
            r = _median(target_runs)
            errors = _errors(target_runs)
            every = ", ".join(f"{cpu_us_per_frame(x):.0f}" for x in target_runs)
            reference = (
                f"× {cost[name] / picows:.2f} of the picows echo's {picows:.1f} µs, "
                f"× {cost[name] / starlette:.2f} of the Starlette echo's {starlette:.1f} µs "
                f"(same run); runs {every} µs; {r.frames_per_s:,.0f} frames/s, rtt p50 "
                f"{r.rtt_ms['p50']:.2f} / p99 {r.rtt_ms['p99']:.2f} ms, server CPU "
                f"{r.server_cpu_pct:.0f} %, RSS {r.server_rss_mb:.0f} MB; errors {errors} "
                f"in all runs; {r.verified_frames} frames checked; {r.conditions()}"
            )
            target, ok = "(reference)", None if errors == 0 else False
            if name == DATA_PLANE:
                limit = ECHO_RATIO[frame]
                reference += f"; × {gain:.2f} the frames per core of the API port"
                target = f"≤ × {limit} of the picows echo; ≥ × {GAIN} the API port's frames/core"
                ok = errors == 0 and cost[name] <= limit * picows and gain >= GAIN
            out.append(
                {
                    "benchmark": f"{r.spec.streams:,} streams, binary frames of {frame}, closed "
                    f"loop: {name} (median of {len(target_runs)} runs)",
                    "measured": cost[name],
                    "unit": "µs of server CPU per frame",
                    "reference": reference,
                    "target": target,
                    "ok": ok,
                }
            )
    return out


# ------------------------------------------------------------------------------- asgi


def fleet_spec(quick: bool) -> LoadSpec:
    """bench_load's 1,000-stream load (100 streams and 3 s with `quick`)."""
    return fleet_load(
        100 if quick else 1000, 10, 3.0 if quick else 10.0, processes=1, verify_every=8
    )


def _trained_database(tmp: str, name: str) -> str:
    """The URL of a SQLite database in `tmp` where device LOAD-1 has a trained model."""
    url = f"sqlite:///{Path(tmp) / name}"
    with drift_server(tmp, database_url=url) as srv:
        srv.train_device("LOAD-1")
    return url


def compare(quick: bool = False) -> dict[str, list[LoadResult]]:
    """Every ASGI server's runs of the fleet load, in interleaved rounds."""
    spec = fleet_spec(quick)
    rounds = 1 if quick else 3
    runs: dict[str, list[LoadResult]] = {name: [] for name in ASGI_SERVERS}
    with tempfile.TemporaryDirectory() as tmp:
        url = _trained_database(tmp, "servers.db")
        for _ in range(rounds):
            for name in ASGI_SERVERS:
                with drift_server(tmp, database_url=url, server=name) as srv:
                    result = run_load(srv, spec)
                print(f"[servers] {name}: {result.summary()}", file=sys.stderr)
                runs[name].append(result)
    return runs


def asgi_rows(quick: bool = False) -> list[dict]:
    runs = compare(quick)
    reference = cpu_us_per_frame(_median(runs[DRIFT_SERVE]))
    out = []
    for name, server_runs in runs.items():
        r = _median(server_runs)
        errors = _errors(server_runs)
        cost = cpu_us_per_frame(r)
        every = ", ".join(f"{cpu_us_per_frame(x):.0f}" for x in server_runs)
        out.append(
            {
                "benchmark": f"{r.spec.streams:,} streams at 100 Hz, frames of 10, under {name}"
                + (" (drift serve's API port)" if name == DRIFT_SERVE else "")
                + f" (median of {len(server_runs)} runs)",
                "measured": cost,
                "unit": "µs of server CPU per frame",
                "reference": f"× {cost / reference:.2f} of {DRIFT_SERVE}'s {reference:.0f} µs "
                f"(same run); runs {every} µs; {r.frames_per_s:,.0f} frames/s, rtt p99 "
                f"{r.rtt_ms['p99']:.1f} ms, server CPU {r.server_cpu_pct:.0f} %, RSS "
                f"{r.server_rss_mb:.0f} MB; errors {errors} in all runs; "
                f"{r.verified_frames} frames checked",
                "target": "(shown for context: the API port's server is chosen by it)",
                "ok": None if errors == 0 else False,
            }
        )
    return out


PARTS: dict[str, Callable[..., list[dict]]] = {"ports": port_rows, "asgi": asgi_rows}


def rows(quick: bool = False, only: str | None = None) -> list[dict]:
    out: list[dict] = []
    for name, part in PARTS.items():
        if only is None or name in only.split(","):
            out.extend(part(quick=quick))
    return out


if __name__ == "__main__":
    from bench.run import format_rows

    only = sys.argv[sys.argv.index("--only") + 1] if "--only" in sys.argv else None
    print(format_rows(rows(quick="--quick" in sys.argv, only=only)))
