"""Changes pushed by the database: how soon an activation reaches other replicas' streams,
and what an idle replica costs the database.

Two `drift serve` processes on one fresh PostgreSQL database (A and B; a `drift worker`
only while the device is trained). N streams open on B, each sending a two-sample JSON
frame every FRAME_S (a stream switches at its next frame); versions are activated through
A one after another, at random spacings, and each stream's time from the activate request
to its `model` message is recorded. Then the streams stop sending and the database's
transactions (`pg_stat_database.xact_commit + xact_rollback`, read from another database)
are counted over a window: what the idle replica's activation checks cost. Each is
measured with B listening (the default) and, as the reference in the same run, with B
polling only (`DRIFT_ACTIVATION_LISTEN=false`, a poll every `DRIFT_ACTIVATION_POLL_S`).

    python -m bench.bench_push [--quick]
"""

from __future__ import annotations

import asyncio
import json
import random
import sys
import tempfile
import time
from dataclasses import dataclass, field

import httpx
import numpy as np
import psycopg
from websockets.asyncio.client import connect

from bench.bench_load import PG_ADMIN, pg_database, workers
from bench.loadgen import Server, drift_server

SERIAL = "PUSH-1"
FRAME_S = 0.02  # each stream's frame interval: the switch waits for the next frame
TARGET_P99_MS = 100.0


@dataclass
class Stream:
    """One device stream on B: frames every FRAME_S, the time of each `model` message."""

    ws: object
    switches: list[tuple[int, float]] = field(default_factory=list)
    sending: bool = True
    seq: int = 0

    async def run(self) -> None:
        t = 10.0
        while True:
            if not self.sending:
                await asyncio.sleep(FRAME_S)
                continue
            self.seq += 1
            frame = {"type": "samples", "seq": self.seq, "t_s": [t, t + 0.01], "x": [0.1, 0.1]}
            t += 0.02
            await self.ws.send(json.dumps(frame))
            while True:
                out = json.loads(await self.ws.recv())
                if out["type"] == "model":
                    self.switches.append((out["model_version"], time.monotonic()))
                    continue
                if out["type"] != "compensated":
                    raise RuntimeError(f"unexpected answer: {out}")
                break
            await asyncio.sleep(FRAME_S)

    def seen(self, version: int, since: float) -> float | None:
        times = [t for v, t in self.switches if v == version and t >= since]
        return min(times) if times else None


def _prepare(srv: Server, url: str) -> str:
    """Device SERIAL with versions 1 and 2 (2 active) and a stored `stream` key's token."""
    from models.simulate import simulate_runs

    with httpx.Client(base_url=srv.base, headers=srv.headers(), timeout=120) as c:
        for run in simulate_runs(3, seed=1, n_samples=256, axes=("x",)):
            body = {
                "t_s": run.t_s.tolist(),
                "unit": "mg",
                "axes": {"x": run.axes["x"].tolist()},
                "reference": {"x": run.reference_mg["x"]},
            }
            c.post(f"/v1/devices/{SERIAL}/runs", json=body).raise_for_status()
        with workers(url, 1):
            for want in (1, 2):
                r = c.post(
                    f"/v1/devices/{SERIAL}/models?wait=true", json={"params": {"sigma": 10.0}}
                )
                if r.status_code != 201 or r.json()["version"] != want:
                    raise RuntimeError(f"training failed: HTTP {r.status_code} {r.text[:300]}")
    from service.platform.db import make_engine, make_session_factory, session_scope
    from service.queries.keys import create_key

    engine = make_engine(url)
    try:
        with session_scope(make_session_factory(engine)) as session:
            _key, token = create_key(session, "bench-push", ["stream"])
    finally:
        engine.dispose()
    return token


def _transactions(database: str) -> int:
    """Committed + rolled-back transactions of `database` so far (read from `postgres`, so
    that reading them is not counted)."""
    with psycopg.connect(PG_ADMIN, autocommit=True) as con:
        row = con.execute(
            "SELECT xact_commit + xact_rollback FROM pg_stat_database WHERE datname = %s",
            (database,),
        ).fetchone()
    return int(row[0])


async def _measure(a: Server, b: Server, token: str, n_streams: int, n_acts: int, idle_s: float):
    """(switch latencies, A's answer times, the cold switch, all in ms; idle transactions
    per second) with the streams open on B."""
    headers = {"Authorization": f"Bearer {token}"}
    url = f"{b.ws_base}/v1/devices/{SERIAL}/stream"
    streams = []
    for _ in range(n_streams):
        ws = await connect(url, additional_headers=headers, max_queue=None)
        await ws.send(json.dumps({"type": "start", "axes": ["x"]}))
        ready = json.loads(await ws.recv())
        if ready.get("type") != "ready":
            raise RuntimeError(f"stream refused: {ready}")
        streams.append(Stream(ws))
    tasks = [asyncio.create_task(s.run()) for s in streams]
    latencies: list[float] = []  # ms, each stream of each measured activation
    answered: list[float] = []  # ms, A's answer to each measured activate request
    cold = 0.0  # ms, the last stream's switch to a version B had not loaded yet
    rng = random.Random(7)
    version = 2
    try:
        async with httpx.AsyncClient(base_url=a.base, headers=a.headers(), timeout=30) as http:
            await asyncio.sleep(0.5)
            # two first activations, not counted: B loads version 1 (the first stays apart)
            for i in range(n_acts + 2):
                await asyncio.sleep(rng.uniform(0.2, 0.7))  # no phase-lock with a poll
                version = 1 if version == 2 else 2
                started = time.monotonic()
                r = await http.post(f"/v1/devices/{SERIAL}/models/{version}/activate")
                r.raise_for_status()
                answer_ms = (time.monotonic() - started) * 1000.0
                deadline = started + 5.0
                while any(s.seen(version, started) is None for s in streams):
                    if time.monotonic() > deadline or any(t.done() for t in tasks):
                        raise RuntimeError(f"streams did not switch to v{version} in 5 s")
                    await asyncio.sleep(0.002)
                these = [(s.seen(version, started) - started) * 1000.0 for s in streams]
                if i == 0:
                    cold = max(these)
                elif i >= 2:
                    latencies += these
                    answered.append(answer_ms)
        for s in streams:  # idle: the streams stay open (watched), no frames
            s.sending = False
        await asyncio.sleep(1.5)  # let the backends' statistics settle
        database = b.database_url.rsplit("/", 1)[1]
        before, t0 = await asyncio.to_thread(_transactions, database), time.monotonic()
        await asyncio.sleep(idle_s)
        after, t1 = await asyncio.to_thread(_transactions, database), time.monotonic()
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        for s in streams:
            await s.ws.close()
    return latencies, answered, cold, (after - before) / (t1 - t0)


def measure(quick: bool = False) -> dict:
    n_streams = 20 if quick else 50
    n_acts = 6 if quick else 30
    idle_s = 5.0 if quick else 10.0
    out: dict = {"streams": n_streams, "activations": n_acts, "idle_s": idle_s}
    modes = {"listen": {}, "poll": {"DRIFT_ACTIVATION_LISTEN": "false"}}
    quiet = {"DRIFT_IN_PROCESS_WORKER": "false"}
    with (
        tempfile.TemporaryDirectory() as tmp,
        pg_database() as url,
        drift_server(tmp, database_url=url, env=quiet) as a,
    ):
        token = _prepare(a, url)
        for mode, env in modes.items():
            with drift_server(tmp, database_url=url, env={**quiet, **env}) as b:
                measured = asyncio.run(_measure(a, b, token, n_streams, n_acts, idle_s))
            latencies, answered, cold, tps = measured
            lat = np.asarray(latencies)
            out[mode] = {
                "p50_ms": float(np.percentile(lat, 50)),
                "p99_ms": float(np.percentile(lat, 99)),
                "max_ms": float(lat.max()),
                "answer_p50_ms": float(np.percentile(answered, 50)),
                "cold_ms": cold,
                "idle_tps": tps,
            }
    return out


def rows(quick: bool = False) -> list[dict]:
    r = measure(quick)
    listen, poll = r["listen"], r["poll"]
    setup = (
        f"{r['streams']} streams on replica B, frames every {FRAME_S * 1000:.0f} ms, "
        f"{r['activations']} activations through replica A"
    )
    return [
        {
            "benchmark": "activation through replica A to the model message on replica B's "
            "streams, LISTEN/NOTIFY (p99)",
            "measured": listen["p99_ms"],
            "unit": "ms",
            "reference": f"p50 {listen['p50_ms']:.0f} ms, max {listen['max_ms']:.0f} ms, of "
            f"which A's answer to the activate request p50 {listen['answer_p50_ms']:.0f} ms; "
            f"poll only (0.5 s): p50 {poll['p50_ms']:.0f} ms, p99 {poll['p99_ms']:.0f} ms; "
            f"{setup}, timed from the activate request (a stream switches at its next frame; "
            f"both versions loaded on B: a version's first switch, its load included, "
            f"{listen['cold_ms']:.0f} ms)",
            "target": f"≤ {TARGET_P99_MS:.0f} ms",
            "ok": bool(listen["p99_ms"] <= TARGET_P99_MS),
        },
        {
            "benchmark": f"database transactions of an idle replica with {r['streams']} watched "
            "streams, listening (fallback poll every 30 s)",
            "measured": listen["idle_tps"],
            "unit": "/s",
            "reference": f"poll only (every 0.5 s): {poll['idle_tps']:.2f}/s; "
            f"pg_stat_database xact_commit + xact_rollback over {r['idle_s']:.0f} s",
            "target": "≤ 1/10 of poll only",
            "ok": bool(listen["idle_tps"] <= poll["idle_tps"] / 10.0),
        },
    ]


if __name__ == "__main__":
    from bench.run import format_rows

    print(format_rows(rows(quick="--quick" in sys.argv)))
