"""A fleet on one machine: N concurrent devices streaming at 100 Hz in binary frames of 100
samples to `drift serve`, the load generator (two processes) on the same two cores, every
kept answer compared with `/compensate`. N grows until latency, errors or memory break; the
top of the sweep is 10,000 devices (1 M samples/s, 10 k frames/s). The devices stream to
the data plane (`--stream-port`) of one process, and of two (`--processes 2`), and, for
reference, to the API port of one process.

    python -m bench.bench_fleet [--quick] [--only dataplane,dataplane2,api]
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from bench.loadgen import LoadResult, LoadSpec, drift_server, run_load
from bench.loadgen.traffic import fleet_load

DEVICES = (1_000, 2_500, 5_000, 7_500, 10_000)
P99_MS = 50.0
RSS_MB = 2048.0
#: The sweeps: name → (the port the devices stream to, drift serve processes, title).
SWEEPS = {
    "dataplane": ("dataplane", 1, "the data plane of one drift serve process"),
    "dataplane2": ("dataplane", 2, "the data plane of drift serve --processes 2"),
    "api": ("api", 1, "the API port of one drift serve process"),
}


def fleet_spec(devices: int, quick: bool) -> LoadSpec:
    return fleet_load(
        devices, 100, 3.0 if quick else 10.0, processes=2, verify_every=64, connect_concurrency=64
    )


def holds(r: LoadResult) -> bool:
    """The fleet's goal at this size: p99 round trip, no error, server memory."""
    return r.ok and r.rtt_ms["p99"] <= P99_MS and r.server_rss_mb <= RSS_MB


def devices_per_core(r: LoadResult) -> float:
    return r.spec.streams / max(r.server_cpu_pct / 100.0, 1e-9)


def sweep(port: str, processes: int, quick: bool = False, sizes=None) -> list[LoadResult]:
    sizes = sizes or ((200, 500) if quick else DEVICES)
    limit = str(2 * max(sizes))
    env = {
        "DRIFT_MAX_STREAMS": limit,
        "DRIFT_MAX_STREAMS_PER_KEY": limit,
        "DRIFT_PROCESSES": str(processes),
    }
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'fleet.db'}"
        with drift_server(tmp, database_url=url) as srv:
            srv.train_device("LOAD-1")
        with drift_server(tmp, database_url=url, env=env) as srv:
            for devices in sizes:
                result = run_load(srv.via(port), fleet_spec(devices, quick))
                print(
                    f"[fleet] {port} × {processes}: {devices} devices: {result.summary()}",
                    file=sys.stderr,
                )
                results.append(result)
    return results


def sweep_rows(name: str, quick: bool = False) -> list[dict]:
    port, processes, title = SWEEPS[name]
    results = sweep(port, processes, quick)
    out = []
    for r in results:
        out.append(
            {
                "benchmark": f"{r.spec.streams:,} devices at 100 Hz, binary frames of 100, "
                f"{title}, generator on the same 2 cores",
                "measured": r.rtt_ms["p99"],
                "unit": "ms p99 round trip",
                "reference": f"{r.samples_per_s:,.0f} samples/s of "
                f"{r.spec.streams * 100:,} sent per s; {devices_per_core(r):,.0f} devices per "
                f"core of server CPU ({r.server_cpu_pct:.0f} %); p50 {r.rtt_ms['p50']:.1f} "
                f"ms; server RSS {r.server_rss_mb:.0f} MB; errors "
                f"{len(r.errors) + len(r.mismatches)}; {r.verified_frames} frames checked; "
                f"generator CPU {r.client_cpu_pct:.0f} %; {r.conditions()}",
                "target": f"p99 ≤ {P99_MS:.0f} ms, 0 errors, RSS ≤ 2 GB",
                "ok": holds(r),
            }
        )
    held = [r for r in results if holds(r)]
    broke = next((r for r in results if not holds(r)), None)
    best = held[-1] if held else None
    out.append(
        {
            "benchmark": f"devices per core of server CPU at the fleet's goal, {title} "
            "(largest size that holds it)",
            "measured": devices_per_core(best) if best else 0.0,
            "unit": "devices per core",
            "reference": (
                f"{best.spec.streams:,} devices held" if best else "no size held the goal"
            )
            + (
                f"; breaks at {broke.spec.streams:,} devices (p99 {broke.rtt_ms['p99']:.0f} "
                f"ms, RSS {broke.server_rss_mb:.0f} MB, errors "
                f"{len(broke.errors) + len(broke.mismatches)})"
                if broke
                else "; no size of the sweep broke it"
            ),
            "target": "(reported)",
            "ok": None,
        }
    )
    return out


def rows(quick: bool = False, only: str | None = None) -> list[dict]:
    out: list[dict] = []
    for name in SWEEPS:
        if only is None or name in only.split(","):
            out.extend(sweep_rows(name, quick))
    return out


if __name__ == "__main__":
    from bench.run import format_rows

    only = sys.argv[sys.argv.index("--only") + 1] if "--only" in sys.argv else None
    print(format_rows(rows(quick="--quick" in sys.argv, only=only)))
