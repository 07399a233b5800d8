"""Load benchmarks: one `drift serve` process on this machine (and two, for the
1,000-stream and `lag` loads), the load generator (bench/loadgen/) on the same cores.

- streams: 64 binary streams of 256-sample frames (and the echo ceiling, same frames and
  server settings), 64 JSON streams, 1,000 streams at 100 Hz in frames of 10, 64 `lag`
  streams; every answer checked (bench/loadgen/);
- uploads: 50 concurrent uploads of 100 k-sample three-axis runs (PostgreSQL);
- training: 100 paper-sized devices queued at once, one `drift worker` then two (PostgreSQL).

    python -m bench.bench_load [--quick] [--only streams,uploads,training]
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import httpx
import numpy as np

from bench.loadgen import TOKEN, LoadResult, LoadSpec, Server, drift_server, echo_server, run_load

PG_ADMIN = os.environ.get("DRIFT_BENCH_POSTGRES", "postgresql://postgres@127.0.0.1:5432/postgres")


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.1f}/{five:.1f}"


def _detail(r: LoadResult) -> str:
    return (
        f"{r.frames_per_s:,.0f} frames/s; rtt p50 {r.rtt_ms['p50']:.1f} / p99 "
        f"{r.rtt_ms['p99']:.1f} / max {r.rtt_ms['max']:.1f} ms; server CPU "
        f"{r.server_cpu_pct:.0f} %, RSS {r.server_rss_mb:.0f} MB; errors "
        f"{len(r.errors) + len(r.mismatches)}; {r.verified_frames} frames checked; "
        f"{r.conditions()}"
    )


# --------------------------------------------------------------------------- streams


def _median_run(runs: list[LoadResult], by: str = "p99") -> LoadResult:
    """The run with the median p99 (or samples/s, `by="rate"`): a single 10 s run here
    varies by ×3, with the VM's speed and the hypervisor's steal."""
    if by == "rate":
        return sorted(runs, key=lambda r: r.samples_per_s)[len(runs) // 2]
    return sorted(runs, key=lambda r: r.rtt_ms["p99"])[len(runs) // 2]


def stream_rows(quick: bool = False) -> list[dict]:
    duration = 3.0 if quick else 10.0
    # Repeats of the binary load (with the echo's, interleaved), of the fleet load (on the
    # drift server and the echo) and of the lag load: the median run, every run shown.
    repeats = {"binary": 1 if quick else 3, "fleet": 1 if quick else 5, "lag": 1 if quick else 3}
    n_conc = 100 if quick else 1000
    out: list[dict] = []
    results: dict[str, LoadResult] = {}
    all_runs: dict[str, list[LoadResult]] = {}
    specs = {
        "binary": LoadSpec(streams=64, frame=256, fmt="binary", duration_s=duration),
        "json": LoadSpec(streams=64, frame=256, fmt="json", duration_s=duration),
        # One generator process carries 10 k frames/s (bench/wsclient.py); a second one
        # only adds a third busy process on two cores. Both are measured and shown.
        "fleet": LoadSpec(
            streams=n_conc,
            frame=10,
            fmt="binary",
            rate_hz=100.0,
            in_flight=8,
            duration_s=duration,
            processes=1,
            verify_every=8,
        ),
        "lag": LoadSpec(streams=64, frame=256, denoise="lag", duration_s=duration),
    }

    def record(name: str, runs: list[LoadResult], label: str, by: str = "p99") -> None:
        for r in runs:
            print(f"[load] {label}: {r.summary()}", file=sys.stderr)
        results[name] = _median_run(runs, by=by)
        all_runs[name] = runs

    def echo_spec(name: str) -> LoadSpec:
        return LoadSpec(**{**specs[name].__dict__, "echo": True})

    with tempfile.TemporaryDirectory() as tmp:
        with drift_server(tmp) as srv, echo_server() as echo:
            srv.train_device("LOAD-1")
            specs["fleet-2"] = LoadSpec(**{**specs["fleet"].__dict__, "processes": 2})
            # The echo ratio: the service's runs and the echo's interleaved, so that the
            # VM's drifting speed falls on both alike; the median run of each.
            pairs = [
                (run_load(srv, specs["binary"]), run_load(echo, echo_spec("binary")))
                for _ in range(repeats["binary"])
            ]
            record("binary", [d for d, _ in pairs], "binary", by="rate")
            record("echo-binary", [e for _, e in pairs], "echo binary", by="rate")
            for name, spec in specs.items():
                if name != "binary":
                    runs = [run_load(srv, spec) for _ in range(repeats.get(name, 1))]
                    record(name, runs, name, by="rate" if name == "lag" else "p99")
            for name in ("json", "fleet"):
                runs = [run_load(echo, echo_spec(name)) for _ in range(repeats.get(name, 1))]
                record(f"echo-{name}", runs, f"echo {name}")
        # The machine's second core: the same service in two processes on one port
        # (`drift serve --processes 2`), for the loads the generator leaves room for.
        with (
            tempfile.TemporaryDirectory() as tmp2,
            drift_server(tmp2, env={"DRIFT_PROCESSES": "2"}) as srv,
        ):
            srv.train_device("LOAD-1")
            for name in ("fleet", "lag"):
                runs = [run_load(srv, specs[name]) for _ in range(repeats[name])]
                record(
                    f"{name}-p2",
                    runs,
                    f"{name} (2 processes)",
                    by="rate" if name == "lag" else "p99",
                )
    b, eb = results["binary"], results["echo-binary"]
    ratio = b.samples_per_s / max(eb.samples_per_s, 1e-9)
    out.append(
        {
            "benchmark": "64 streams, binary frames of 256, denoise off"
            + (f" (median of {len(pairs)} runs)" if len(pairs) > 1 else ""),
            "measured": b.samples_per_s,
            "unit": "samples/s",
            "reference": f"{_detail(b)}; {_load()}",
            "target": "≥ 1e6 samples/s",
            "ok": bool(b.ok and b.samples_per_s >= 1e6),
        }
    )
    out.append(
        {
            "benchmark": "… the same over the echo ceiling (bare Starlette echo, same frames)"
            + (f", medians of {len(pairs)} interleaved runs" if len(pairs) > 1 else ""),
            "measured": ratio,
            "unit": "× echo",
            "reference": f"echo {eb.samples_per_s:,.0f} samples/s, "
            f"{eb.frames_per_s:,.0f} frames/s, rtt p50 {eb.rtt_ms['p50']:.1f} ms, server CPU "
            f"{eb.server_cpu_pct:.0f} %; samples/s of the runs, ours / echo: "
            + "; ".join(f"{d.samples_per_s:,.0f} / {e.samples_per_s:,.0f}" for d, e in pairs),
            "target": "≥ 0.5",
            "ok": bool(b.ok and eb.ok and ratio >= 0.5),
        }
    )
    j, ej = results["json"], results["echo-json"]
    out.append(
        {
            "benchmark": "64 streams, JSON frames of 256, denoise off",
            "measured": j.samples_per_s,
            "unit": "samples/s",
            "reference": f"{_detail(j)}; echo {ej.samples_per_s:,.0f} samples/s "
            f"(× {j.samples_per_s / max(ej.samples_per_s, 1e-9):.2f})",
            "target": "≥ 2e5 samples/s",
            "ok": bool(j.ok and j.samples_per_s >= 2e5),
        }
    )
    f = results["fleet"]

    def p99s(name: str) -> str:
        return "; ".join(f"{r.rtt_ms['p99']:.1f} ({r.conditions()})" for r in all_runs[name])

    out.append(
        {
            "benchmark": f"{n_conc:,} streams at 100 Hz, binary frames of 10: p99 round trip "
            f"(median of {len(all_runs['fleet'])} runs)",
            "measured": f.rtt_ms["p99"],
            "unit": "ms",
            "reference": f"p99 ms of the runs: {p99s('fleet')}; median run: "
            f"{f.samples_per_s:,.0f} samples/s; {_detail(f)}; echo p99 ms: "
            f"{p99s('echo-fleet')}, at {results['echo-fleet'].samples_per_s:,.0f} samples/s, "
            f"server CPU {results['echo-fleet'].server_cpu_pct:.0f} %; with 2 generator "
            f"processes: p99 {results['fleet-2'].rtt_ms['p99']:.1f} ms, server CPU "
            f"{results['fleet-2'].server_cpu_pct:.0f} %",
            "target": "p99 ≤ 20 ms, 0 errors, RSS ≤ 1 GB",
            "ok": bool(f.ok and f.rtt_ms["p99"] <= 20.0 and f.server_rss_mb <= 1024),
        }
    )
    f2 = results["fleet-p2"]
    out.append(
        {
            "benchmark": f"… the same with 2 API processes (`drift serve --processes 2`, "
            f"median of {len(all_runs['fleet-p2'])} runs)",
            "measured": f2.rtt_ms["p99"],
            "unit": "ms",
            "reference": f"p99 ms of the runs: {p99s('fleet-p2')}; median run: "
            f"{f2.samples_per_s:,.0f} samples/s; {_detail(f2)}",
            "target": "p99 ≤ 20 ms, 0 errors, RSS ≤ 1 GB",
            "ok": bool(f2.ok and f2.rtt_ms["p99"] <= 20.0 and f2.server_rss_mb <= 1024),
        }
    )
    lag = results["lag"]
    out.append(
        {
            "benchmark": "64 streams, binary frames of 256, denoise lag"
            + (f" (median of {len(all_runs['lag'])} runs)" if len(all_runs["lag"]) > 1 else ""),
            "measured": lag.samples_per_s,
            "unit": "samples/s",
            "reference": "samples/s of the runs: "
            + "; ".join(f"{r.samples_per_s:,.0f} ({r.conditions()})" for r in all_runs["lag"])
            + f"; median run: {_detail(lag)}; {_load()}",
            "target": "≥ 3e5 samples/s",
            "ok": bool(lag.ok and lag.samples_per_s >= 3e5),
        }
    )
    lag2 = results["lag-p2"]
    out.append(
        {
            "benchmark": "… the same with 2 API processes (`drift serve --processes 2`"
            + (
                f", median of {len(all_runs['lag-p2'])} runs)"
                if len(all_runs["lag-p2"]) > 1
                else ")"
            ),
            "measured": lag2.samples_per_s,
            "unit": "samples/s",
            "reference": "samples/s of the runs: "
            + "; ".join(f"{r.samples_per_s:,.0f} ({r.conditions()})" for r in all_runs["lag-p2"])
            + f"; median run: {_detail(lag2)}; "
            f"× {lag2.samples_per_s / max(lag.samples_per_s, 1e-9):.2f} of one process",
            "target": "≥ 3e5 samples/s",
            "ok": bool(lag2.ok and lag2.samples_per_s >= 3e5),
        }
    )
    return out


# --------------------------------------------------------------------------- PostgreSQL


@contextlib.contextmanager
def pg_database():
    """A fresh PostgreSQL database for one benchmark (dropped afterwards)."""
    import psycopg

    name = f"driftcomp_bench_{uuid.uuid4().hex[:10]}"
    with psycopg.connect(PG_ADMIN, autocommit=True) as con:
        con.execute(f'CREATE DATABASE "{name}"')
    base = PG_ADMIN.rsplit("/", 1)[0]
    try:
        yield f"{base.replace('postgresql://', 'postgresql+psycopg://')}/{name}"
    finally:
        with psycopg.connect(PG_ADMIN, autocommit=True) as con:
            con.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@contextlib.contextmanager
def workers(database_url: str, n: int):
    """`n` `drift worker` processes on `database_url`."""
    drift = str(Path(sys.executable).with_name("drift"))
    env = dict(os.environ, DRIFT_DATABASE_URL=database_url, DRIFT_LOG_LEVEL="WARNING")
    procs = [
        subprocess.Popen(
            [drift, "worker"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        for _ in range(n)
    ]
    try:
        yield procs
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()


class _Sampler:
    """CPU seconds and peak RSS of a process tree while in use."""

    def __init__(self, pid: int) -> None:
        import psutil

        self.proc = psutil.Process(pid)
        self.peak = 0
        self._stop = threading.Event()

    def __enter__(self):
        self.cpu0 = sum(self.proc.cpu_times()[:2])
        self.t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(0.1):
            with contextlib.suppress(Exception):
                self.peak = max(self.peak, self.proc.memory_info().rss)

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.cpu_pct = (
            100
            * (sum(self.proc.cpu_times()[:2]) - self.cpu0)
            / max(1e-9, time.monotonic() - self.t0)
        )


# --------------------------------------------------------------------------- uploads


def _run_body(i: int, n: int) -> bytes:
    rng = np.random.default_rng(1000 + i)
    t = np.arange(n) / 100.0
    axes = {a: np.round(rng.normal(0, 5, n), 4).tolist() for a in ("x", "y", "z")}
    return json.dumps(
        {"t_s": t.tolist(), "unit": "mg", "axes": axes, "label": f"bench run {i}"}
    ).encode()


def upload_load(
    srv: Server, n_runs: int = 50, n_samples: int = 100_000, stop=None, body=_run_body
) -> dict:
    """`n_runs` concurrent uploads (10 devices) of `body(i, n_samples)`, then the same
    again; checks each run is stored exactly once. Returns the figures."""
    bodies = [body(i, n_samples) for i in range(n_runs)]
    serials = [f"LINE-{i % 10:02d}" for i in range(n_runs)]
    headers = {"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"}

    async def post_all() -> tuple[list[int], list[str], float]:
        limits = httpx.Limits(max_connections=n_runs, max_keepalive_connections=n_runs)
        async with httpx.AsyncClient(base_url=srv.base, timeout=600, limits=limits) as c:
            started = time.perf_counter()
            rs = await asyncio.gather(
                *(
                    c.post(f"/v1/devices/{s}/runs", content=b, headers=headers)
                    for s, b in zip(serials, bodies, strict=True)
                )
            )
            elapsed = time.perf_counter() - started
        ids = [r.json().get("id", "") if r.status_code < 300 else "" for r in rs]
        return [r.status_code for r in rs], ids, elapsed

    with _Sampler(srv.pid) as sampler:
        codes, ids, elapsed = asyncio.run(post_all())
    codes2, ids2, elapsed2 = asyncio.run(post_all())
    stored = []
    with httpx.Client(base_url=srv.base, headers=headers, timeout=60) as c:
        for s in sorted(set(serials)):
            stored += [r["id"] for r in c.get(f"/v1/devices/{s}/runs?limit=100").json()["items"]]
    ok = (
        codes == [201] * n_runs
        and codes2 == [200] * n_runs
        and ids2 == ids
        and sorted(stored) == sorted(ids)
        and len(set(ids)) == n_runs
    )
    return {
        "ok": ok,
        "elapsed_s": elapsed,
        "runs_per_s": n_runs / elapsed,
        "samples_per_s": n_runs * n_samples / elapsed,
        "mb_per_s": sum(map(len, bodies)) / elapsed / 1e6,
        "again_s": elapsed2,
        "codes": sorted(set(codes)),
        "codes_again": sorted(set(codes2)),
        "stored": len(stored),
        "server_cpu_pct": sampler.cpu_pct,
        "server_rss_mb": sampler.peak / 2**20,
        "body_mb": len(bodies[0]) / 1e6,
    }


def upload_rows(quick: bool = False) -> list[dict]:
    n_runs, n_samples = (10, 20_000) if quick else (50, 100_000)
    with (
        tempfile.TemporaryDirectory() as tmp,
        pg_database() as url,
        drift_server(tmp, database_url=url) as srv,
    ):
        u = upload_load(srv, n_runs, n_samples)
    print(f"[load] uploads: {u}", file=sys.stderr)
    return [
        {
            "benchmark": f"{n_runs} concurrent uploads, JSON, {n_samples:,} samples × 3 axes "
            "(PostgreSQL)",
            "measured": u["samples_per_s"],
            "unit": "samples/s",
            "reference": f"{u['runs_per_s']:.2f} runs/s, {u['mb_per_s']:.0f} MB/s of JSON, "
            f"{u['elapsed_s']:.1f} s; stored {u['stored']} (each once; the same again: "
            f"HTTP {u['codes_again']} in {u['again_s']:.1f} s); server CPU "
            f"{u['server_cpu_pct']:.0f} %, RSS {u['server_rss_mb']:.0f} MB; {_load()}",
            "target": "all stored once; throughput reported",
            "ok": bool(u["ok"]),
        }
    ]


# --------------------------------------------------------------------------- training


def _upload_devices(srv: Server, serials: list[str]) -> None:
    from models.simulate import simulate_runs

    headers = {"Authorization": f"Bearer {TOKEN}"}

    async def go() -> None:
        gate = asyncio.Semaphore(16)
        async with httpx.AsyncClient(base_url=srv.base, headers=headers, timeout=120) as raw:
            c = _Retrying(raw)  # a repeated upload of the same content answers 200

            async def one(serial: str, body: dict) -> None:
                async with gate:
                    (await c.post(f"/v1/devices/{serial}/runs", json=body)).raise_for_status()

            tasks = []
            for d, serial in enumerate(serials):
                for run in simulate_runs(n_runs=9, seed=d):
                    body = {
                        "t_s": run.t_s.tolist(),
                        "unit": "mg",
                        "axes": {"x": run.axes["x"].tolist()},
                        "reference": {"x": run.reference_mg["x"]},
                    }
                    tasks.append(one(serial, body))
            await asyncio.gather(*tasks)

    asyncio.run(go())


def _train_all(srv: Server, serials: list[str], request: dict | None = None) -> dict:
    """Queue one job per device at once (training `request`); wait until every version
    is ready."""
    headers = {"Authorization": f"Bearer {TOKEN}"}

    async def go() -> dict:
        async with httpx.AsyncClient(base_url=srv.base, headers=headers, timeout=120) as raw:
            c = _Retrying(raw)
            started = time.perf_counter()
            rs = await asyncio.gather(
                *(c.post(f"/v1/devices/{s}/models", json=request or {}) for s in serials)
            )
            queued = time.perf_counter() - started
            jobs = {
                r.json()["job"]["id"]: s
                for s, r in zip(serials, rs, strict=True)
                if r.status_code == 202
            }
            status: dict[str, dict] = {}
            deadline = time.perf_counter() + 1800
            while len(status) < len(jobs) and time.perf_counter() < deadline:
                await asyncio.sleep(0.5)
                pending = [j for j in jobs if j not in status]
                replies = await asyncio.gather(*(c.get(f"/v1/jobs/{j}") for j in pending))
                for j, r in zip(pending, replies, strict=True):
                    body = r.json()
                    if body.get("status") in ("succeeded", "failed"):
                        status[j] = body
            elapsed = time.perf_counter() - started
            versions = await asyncio.gather(
                *(
                    c.get(f"/v1/devices/{jobs[j]}/models/{b['model_version']}")
                    for j, b in status.items()
                    if b.get("model_version") is not None
                )
            )
        ready = sum(1 for v in versions if v.status_code == 200 and v.json()["status"] == "ready")
        return {
            "jobs": len(jobs),
            "queued_s": queued,
            "elapsed_s": elapsed,
            "succeeded": sum(1 for b in status.values() if b["status"] == "succeeded"),
            "ready": ready,
            "jobs_per_s": len(jobs) / elapsed,
        }

    return asyncio.run(go())


class _Retrying:
    """An httpx.AsyncClient that repeats a request after a transport error.

    A keep-alive connection that the server closes (idle timeout) just as the client reuses
    it fails with ReadError; every request made here is safe to repeat (a second training
    request for a device returns its queued job).
    """

    def __init__(self, client: httpx.AsyncClient, attempts: int = 3) -> None:
        self.client = client
        self.attempts = attempts

    async def _send(self, method: str, url: str, **kw) -> httpx.Response:
        for attempt in range(self.attempts):
            try:
                return await self.client.request(method, url, **kw)
            except httpx.TransportError:
                if attempt == self.attempts - 1:
                    raise
                await asyncio.sleep(0.1)
        raise AssertionError("unreachable")

    async def get(self, url: str, **kw) -> httpx.Response:
        return await self._send("GET", url, **kw)

    async def post(self, url: str, **kw) -> httpx.Response:
        return await self._send("POST", url, **kw)


def training_rows(quick: bool = False) -> list[dict]:
    n = 10 if quick else 100
    serials = [f"FLEET-{i:04d}" for i in range(n)]
    env = {"DRIFT_IN_PROCESS_WORKER": "false"}
    with (
        tempfile.TemporaryDirectory() as tmp,
        pg_database() as url,
        drift_server(tmp, database_url=url, env=env) as srv,
    ):
        _upload_devices(srv, serials)
        results = train_with_workers(srv, url, serials)
    return worker_rows(results, f"training {n} paper-sized devices queued at once", n)


def train_with_workers(srv, url: str, serials: list[str], body: dict | None = None) -> dict:
    """Train every device with one `drift worker`, then again (version 2) with two:
    {workers: _train_all's result}."""
    results = {}
    for k in (1, 2):
        with workers(url, k) as procs:
            time.sleep(5.0)  # the workers' start (imports) is not training time
            if any(p.poll() is not None for p in procs):
                raise RuntimeError("a drift worker exited at start")
            results[k] = _train_all(srv, serials, body)
        print(f"[load] training, {k} worker(s): {results[k]}", file=sys.stderr)
    return results


def worker_rows(results: dict, label: str, n_devices: int) -> list[dict]:
    """The rows of train_with_workers: jobs/s per worker count, against one worker."""
    rows = []
    for k, r in results.items():
        rows.append(
            {
                "benchmark": f"{label}, {k} worker{'s' if k > 1 else ''} (PostgreSQL)",
                "measured": r["jobs_per_s"],
                "unit": "jobs/s",
                "reference": f"{r['ready']}/{r['jobs']} versions ready in {r['elapsed_s']:.1f} s"
                + (
                    f"; × {r['jobs_per_s'] / results[1]['jobs_per_s']:.2f} of one worker"
                    if k > 1
                    else ""
                )
                + f"; {_load()}",
                "target": "all versions ready; jobs/s reported",
                "ok": bool(r["ready"] == r["jobs"] == n_devices),
            }
        )
    return rows


PARTS = {"streams": stream_rows, "uploads": upload_rows, "training": training_rows}


def rows(quick: bool = False, only: str | None = None) -> list[dict]:
    out: list[dict] = []
    for name, part in PARTS.items():
        if only and name not in only.split(","):
            continue
        out.extend(part(quick=quick))
    machine_load = os.getloadavg()
    for row in out:
        row.setdefault("machine_load", machine_load)
    return out


if __name__ == "__main__":
    from bench.run import format_rows

    only = None
    if "--only" in sys.argv:
        only = sys.argv[sys.argv.index("--only") + 1]
    print(f"load average before: {os.getloadavg()}")
    print(format_rows(rows(quick="--quick" in sys.argv, only=only)))
    print(f"load average after: {os.getloadavg()}")
