"""The cost of one stream message under each ASGI server: the same app (`drift serve`'s
factory, `service.cli.main:serve_app`), the same fleet load and the same checks as
bench/bench_load.py (1,000 streams at 100 Hz in binary frames of 10, every kept answer
compared with `/compensate`), under uvicorn with each of its WebSocket implementations and
under granian. The servers take turns, round after round, so that the VM's drifting speed
falls on each alike; the median run of each is shown.

    python -m bench.bench_servers [--quick]
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from bench.loadgen import LoadResult, LoadSpec, drift_server, run_load
from bench.loadgen.servers import ASGI_SERVERS, DRIFT_SERVE
from bench.loadgen.traffic import fleet_load


def fleet_spec(quick: bool) -> LoadSpec:
    """bench_load's 1,000-stream load (100 streams and 3 s with `quick`)."""
    return fleet_load(
        100 if quick else 1000, 10, 3.0 if quick else 10.0, processes=1, verify_every=8
    )


def cpu_us_per_frame(r: LoadResult) -> float:
    """The server's CPU per answered frame (µs): the cost of one message at a paced load."""
    return r.server_cpu_pct / 100.0 * 1e6 / max(r.frames_per_s, 1e-9)


def _median(runs: list[LoadResult]) -> LoadResult:
    return sorted(runs, key=cpu_us_per_frame)[len(runs) // 2]


def compare(quick: bool = False) -> dict[str, list[LoadResult]]:
    """Every server's runs of the fleet load, in interleaved rounds."""
    spec = fleet_spec(quick)
    rounds = 1 if quick else 3
    runs: dict[str, list[LoadResult]] = {name: [] for name in ASGI_SERVERS}
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'servers.db'}"
        with drift_server(tmp, database_url=url) as srv:
            srv.train_device("LOAD-1")
        for _ in range(rounds):
            for name in ASGI_SERVERS:
                with drift_server(tmp, database_url=url, server=name) as srv:
                    result = run_load(srv, spec)
                print(f"[servers] {name}: {result.summary()}", file=sys.stderr)
                runs[name].append(result)
    return runs


def rows(quick: bool = False) -> list[dict]:
    runs = compare(quick)
    reference = cpu_us_per_frame(_median(runs[DRIFT_SERVE]))
    out = []
    for name, server_runs in runs.items():
        r = _median(server_runs)
        errors = sum(len(x.errors) + len(x.mismatches) for x in server_runs)
        cost = cpu_us_per_frame(r)
        every = ", ".join(f"{cpu_us_per_frame(x):.0f}" for x in server_runs)
        out.append(
            {
                "benchmark": f"{r.spec.streams:,} streams at 100 Hz, frames of 10, under {name}"
                + (" (drift serve's)" if name == DRIFT_SERVE else "")
                + f" (median of {len(server_runs)} runs)",
                "measured": cost,
                "unit": "µs of server CPU per frame",
                "reference": f"× {cost / reference:.2f} of {DRIFT_SERVE}'s {reference:.0f} µs "
                f"(same run); runs {every} µs; {r.frames_per_s:,.0f} frames/s, rtt p99 "
                f"{r.rtt_ms['p99']:.1f} ms, server CPU {r.server_cpu_pct:.0f} %, RSS "
                f"{r.server_rss_mb:.0f} MB; errors {errors} in all runs; "
                f"{r.verified_frames} frames checked",
                "target": "(shown for context: the server of drift serve is chosen by it)",
                "ok": None if errors == 0 else False,
            }
        )
    return out


if __name__ == "__main__":
    from bench.run import format_rows

    print(format_rows(rows(quick="--quick" in sys.argv)))
