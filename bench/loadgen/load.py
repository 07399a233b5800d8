"""One load end to end: client processes against a server, their results merged, the
numbers verified against `/compensate` (off) or a replay (lag, causal)."""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
import os
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field

import httpx
import numpy as np

from bench.loadgen.client import client_main
from bench.loadgen.probes import (
    cpu_times,
    gc_full_between,
    gc_pause_counts,
    gc_text,
    percent_text,
    speed_reference_us,
    steal_between,
    wake_send_us,
)
from bench.loadgen.servers import Server, drift_server, echo_server
from bench.loadgen.traffic import FS_HZ, LoadSpec, make_pool, stream_values


@dataclass
class LoadResult:
    spec: LoadSpec
    elapsed_s: float
    samples: int
    frames: int
    samples_sent: int
    frames_sent: int
    rtt_ms: dict[str, float]
    errors: list[str]
    streams_ok: int
    server_cpu_pct: float  # of one core (200 % = both cores of this machine)
    server_rss_mb: float  # peak
    client_cpu_pct: float
    load_avg: tuple[float, float, float]
    verified_frames: int = 0
    verified_streams: int = 0
    mismatches: list[str] = field(default_factory=list)
    #: Share of the machine's CPU time the hypervisor gave to others during the run
    #: (/proc/stat "steal"); None where the kernel does not report it.
    steal_pct: float | None = None
    steal_peak_pct: float | None = None  # ... in its worst 0.1 s
    #: µs of a fixed pure-Python loop just before the run: this VM's speed drifts, and a
    #: slower figure here explains a slower run.
    speed_ref_us: float = 0.0
    #: µs of a loopback send that wakes a sleeping process, just before the run
    #: (`wake_send_us`): the per-message cost that dominates the server's CPU here.
    wake_send_us: float = 0.0
    #: The generator's own event-loop delay during the run (ms: p50, p99, max), from a
    #: timer every 5 ms: the part of the round trips that the generator itself added.
    client_lag_ms: dict[str, float] = field(default_factory=dict)
    #: The server's full garbage collections during the run (its /metrics; drift only):
    #: how many, their total seconds, and the bucket bound of the longest (s).
    gc_full: tuple[int, float, float] | None = None
    #: The worst second of the run by its p99 round trip: (its start, s after the load's
    #: start; that p99, ms), where the slow frames were.
    worst_second: tuple[int, float] | None = None

    @property
    def samples_per_s(self) -> float:
        return self.samples / self.elapsed_s if self.elapsed_s > 0 else 0.0

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.elapsed_s if self.elapsed_s > 0 else 0.0

    @property
    def ok(self) -> bool:
        return not self.errors and not self.mismatches and self.streams_ok == self.spec.streams

    def summary(self) -> str:
        s = self.spec
        return (
            f"{s.streams} streams {s.fmt} frame={s.frame} denoise={s.denoise} "
            f"rate={s.rate_hz}: {self.samples_per_s:,.0f} samples/s, "
            f"{self.frames_per_s:,.0f} frames/s, rtt p50 {self.rtt_ms['p50']:.2f} "
            f"p99 {self.rtt_ms['p99']:.2f} max {self.rtt_ms['max']:.2f} ms, server cpu "
            f"{self.server_cpu_pct:.0f}% rss {self.server_rss_mb:.0f} MB, client cpu "
            f"{self.client_cpu_pct:.0f}%, errors {len(self.errors)}, mismatches "
            f"{len(self.mismatches)}, verified {self.verified_frames} frames, "
            f"load {self.load_avg[0]:.2f}; {self.conditions()}"
        )

    def conditions(self) -> str:
        """The machine during the run: steal (whole run / worst 0.1 s), the speed
        reference, the wake-up send, the server's full collections (drift only) and
        the generator's own event-loop lag."""
        return (
            f"steal {percent_text(self.steal_pct)}/{percent_text(self.steal_peak_pct)}, "
            f"ref {self.speed_ref_us:.0f} µs, wake-up send {self.wake_send_us:.0f} µs"
            f"{gc_text(self.gc_full)}, generator loop lag p99 "
            f"{self.client_lag_ms.get('p99', math.nan):.1f} ms"
            + (
                f", worst second {self.worst_second[0]} s in (p99 {self.worst_second[1]:.1f} ms)"
                if self.worst_second
                else ""
            )
        )


def run_load(server: Server, spec: LoadSpec, serial: str = "LOAD-1") -> LoadResult:
    """Run `spec` against `server` (drift or echo) and check every answer."""
    import psutil

    url = f"{server.ws_base}/v1/devices/{serial}/stream"
    k = max(1, min(spec.processes, spec.streams))
    shares = [list(range(i, spec.streams, k)) for i in range(k)]
    ctx = mp.get_context("spawn")
    start_queues = [ctx.Queue() for _ in range(k)]
    pipes = [ctx.Pipe(duplex=False) for _ in range(k)]
    procs = [
        ctx.Process(
            target=client_main,
            args=(spec, url, server.token, shares[i], start_queues[i], pipes[i][1]),
            daemon=True,
        )
        for i in range(k)
    ]
    for p in procs:
        p.start()
    for _, w in pipes:
        w.close()
    errors: list[str] = []
    for (r, _), proc in zip(pipes, procs, strict=True):
        kind, payload = _report(r, proc, 180, "connected")[:2]
        if kind == "failed":
            errors.append(f"client process: {payload}")
    speed_ref = speed_reference_us()
    wake_ref = wake_send_us()
    # full GCs from /metrics: only for one process (with several, a scrape sees one)
    count_gc = not spec.echo and server.processes == 1
    gc_before = gc_pause_counts(server) if count_gc else None
    server_proc = psutil.Process(server.pid)
    family = [server_proc, *server_proc.children(recursive=True)]
    clients = [psutil.Process(p.pid) for p in procs]
    peak_rss = [sum(p.memory_info().rss for p in family)]
    stop_sampling = threading.Event()

    steal_peak: list[float | None] = [None]

    def sample_rss() -> None:  # and the worst 0.1 s of steal
        last = cpu_times()
        while not stop_sampling.wait(0.1):
            with contextlib.suppress(psutil.Error):
                peak_rss[0] = max(peak_rss[0], sum(p.memory_info().rss for p in family))
            now = cpu_times()
            steal = steal_between(last, now)
            if steal is not None:
                steal_peak[0] = max(steal_peak[0] or 0.0, steal)
            last = now

    sampler = threading.Thread(target=sample_rss, daemon=True)
    cpu0 = sum(sum(p.cpu_times()[:2]) for p in family)
    ccpu0 = sum(sum(p.cpu_times()[:2]) for p in clients)
    wall0 = time.monotonic()
    stat0 = cpu_times()
    t_start_wall = time.time() + 0.2
    t_start_mono = time.monotonic() + 0.2
    sampler.start()
    for q in start_queues:
        q.put(t_start_wall)
    results: list[dict] = []
    rtts: list[np.ndarray] = []
    rtt_sent: list[np.ndarray] = []
    client_lags: list[np.ndarray] = []
    timeout = spec.duration_s + 120
    for (r, _), proc in zip(pipes, procs, strict=True):
        message = _report(r, proc, timeout, "finished")
        if message[0] == "failed":
            errors.append(f"client process: {message[1]}")
            continue
        results.extend(message[1])
        rtts.append(message[2])
        client_lags.append(message[3])
        rtt_sent.append(message[4])
    cpu1 = sum(sum(p.cpu_times()[:2]) for p in family)
    ccpu1 = ccpu0
    with contextlib.suppress(psutil.Error):
        ccpu1 = sum(sum(p.cpu_times()[:2]) for p in clients)
    wall1 = time.monotonic()
    stat1 = cpu_times()
    stop_sampling.set()
    sampler.join()
    for p in procs:
        p.join(timeout=30)
        if p.is_alive():
            p.kill()
    for res in results:
        errors.extend(f"stream {res['sid']}: {e}" for e in res["errors"])
    last = max((res["last_answer"] for res in results if res["last_answer"]), default=wall1)
    elapsed = max(1e-9, last - t_start_mono)
    rtt = _percentiles(np.concatenate(rtts) * 1e3 if rtts else np.zeros(0))
    result = LoadResult(
        spec=spec,
        elapsed_s=elapsed,
        samples=sum(res["samples_answered"] for res in results),
        frames=sum(res["frames_answered"] for res in results),
        samples_sent=sum(res["samples_sent"] for res in results),
        frames_sent=sum(res["frames_sent"] for res in results),
        rtt_ms=rtt,
        client_lag_ms=_percentiles(
            np.concatenate(client_lags) * 1e3 if client_lags else np.zeros(0)
        ),
        errors=errors,
        streams_ok=sum(1 for res in results if not res["errors"]),
        server_cpu_pct=100.0 * (cpu1 - cpu0) / max(1e-9, wall1 - wall0),
        server_rss_mb=peak_rss[0] / 2**20,
        client_cpu_pct=100.0 * (ccpu1 - ccpu0) / max(1e-9, wall1 - wall0),
        load_avg=os.getloadavg(),
        steal_pct=steal_between(stat0, stat1),
        steal_peak_pct=steal_peak[0],
        gc_full=gc_full_between(gc_before, gc_pause_counts(server)) if count_gc else None,
        worst_second=_worst_second(rtts, rtt_sent),
        speed_ref_us=speed_ref,
        wake_send_us=wake_ref,
    )
    if not spec.echo:
        _verify(server, spec, serial, results, result)
    return result


def _report(conn, proc, timeout_s: float, stage: str) -> tuple:
    """A client process's next message, or ("failed", why) when there is none: no report
    in time, or the process ended without one (it died before it could catch its error:
    an import or start-up failure, a signal; its traceback is on stderr)."""
    if not conn.poll(timeout_s):
        return ("failed", f"pid {proc.pid} not {stage} within {timeout_s:.0f} s")
    try:
        return conn.recv()
    except EOFError:
        proc.join(timeout=5)
        return ("failed", f"pid {proc.pid} exited with code {proc.exitcode} before it {stage}")


def _worst_second(rtts: list[np.ndarray], sent: list[np.ndarray]) -> tuple[int, float] | None:
    """(second after the start, its p99 ms) of the second whose frames' p99 was worst."""
    if not rtts:
        return None
    rtt, at = np.concatenate(rtts) * 1e3, np.floor(np.concatenate(sent)).astype(np.int64)
    worst = None
    for second in np.unique(at):
        p99 = float(np.percentile(rtt[at == second], 99))
        if worst is None or p99 > worst[1]:
            worst = (int(second), p99)
    return worst


def _percentiles(values_ms: np.ndarray) -> dict[str, float]:
    if not values_ms.size:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan}
    return {
        "p50": float(np.percentile(values_ms, 50)),
        "p99": float(np.percentile(values_ms, 99)),
        "max": float(values_ms.max()),
    }


def _verify(server: Server, spec: LoadSpec, serial: str, results, result: LoadResult) -> None:
    """Compare kept answers with `/compensate` (off) or a StreamCompensator replay (lag)."""
    if spec.denoise == "off":
        with httpx.Client(base_url=server.base, headers=server.headers(), timeout=120) as c:
            for res in results:
                if not res["kept"]:
                    continue
                seqs = [k[0] for k in res["kept"]]
                idx = np.concatenate(
                    [np.arange(s * spec.frame, (s + 1) * spec.frame) for s in seqs]
                )
                sent_x = [v for k in res["kept"] for v in k[1]]
                got = np.array([v for k in res["kept"] for v in k[2]])
                r = c.post(
                    f"/v1/devices/{serial}/compensate",
                    json={"t_s": (idx / FS_HZ).tolist(), "unit": "mg", "axes": {"x": sent_x}},
                )
                if r.status_code != 200:
                    result.mismatches.append(f"stream {res['sid']}: /compensate {r.status_code}")
                    continue
                want = np.asarray(r.json()["axes"]["x"])
                if not np.array_equal(want, got):
                    bad = int(np.flatnonzero(want != got)[0])
                    result.mismatches.append(
                        f"stream {res['sid']}: sample {idx[bad]}: stream {got[bad]!r}, "
                        f"/compensate {want[bad]!r}"
                    )
                result.verified_frames += len(seqs)
                result.verified_streams += 1
        return
    from models.streaming import StreamCompensator

    version = _active_version(server, serial)
    model = server.load_model(serial, version)
    pool = make_pool()
    for res in results:
        if res["whole"] is None:
            continue
        counts, got = res["whole"]
        sc = StreamCompensator(model, axes=["x"], denoise=spec.denoise)
        outs, start = [], 0
        for n in counts:
            idx = np.arange(start, start + n)
            outs.append(sc.push(idx / FS_HZ, {"x": stream_values(idx, res["sid"], pool)}).axes["x"])
            start += n
        outs.append(sc.flush().axes["x"])
        want = np.concatenate(outs)
        got = np.asarray(got)
        if want.shape != got.shape or not np.array_equal(want, got):
            result.mismatches.append(
                f"stream {res['sid']}: replay differs ({want.shape} vs {got.shape})"
            )
        result.verified_frames += len(counts)
        result.verified_streams += 1


def _active_version(server: Server, serial: str) -> int:
    r = httpx.get(f"{server.base}/v1/devices/{serial}", headers=server.headers(), timeout=30)
    r.raise_for_status()
    return int(r.json()["active_version"])


def main(argv: list[str] | None = None) -> int:
    """CLI: one load against a fresh `drift serve` (and the echo with --echo)."""
    import argparse

    p = argparse.ArgumentParser(description="WebSocket stream load generator")
    p.add_argument("--streams", type=int, default=64)
    p.add_argument("--frame", type=int, default=256)
    p.add_argument("--format", dest="fmt", default="binary", choices=["binary", "json"])
    p.add_argument("--denoise", default="off", choices=["off", "causal", "lag"])
    p.add_argument("--rate", type=float, default=None, help="samples/s per stream")
    p.add_argument("--in-flight", type=int, default=4)
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--processes", type=int, default=2)
    p.add_argument("--echo", action="store_true", help="also run against the echo ceiling")
    p.add_argument("--uvicorn", default=None, help="extra uvicorn options (experiments)")
    args = p.parse_args(argv)
    spec = LoadSpec(
        streams=args.streams,
        frame=args.frame,
        fmt=args.fmt,
        denoise=args.denoise,
        rate_hz=args.rate,
        in_flight=args.in_flight,
        duration_s=args.duration,
        processes=args.processes,
    )
    extra = args.uvicorn.split() if args.uvicorn else None
    with tempfile.TemporaryDirectory() as tmp, drift_server(tmp, uvicorn_args=extra) as srv:
        srv.train_device("LOAD-1")
        res = run_load(srv, spec)
        print("drift:", res.summary())
        for e in (res.errors + res.mismatches)[:10]:
            print("  ", e)
    if args.echo:
        echo_args = []
        if extra:
            for opt in ("--ws", "--loop"):
                if opt in extra:
                    echo_args += [opt, extra[extra.index(opt) + 1]]
            if "--ws-per-message-deflate" in extra:
                value = extra[extra.index("--ws-per-message-deflate") + 1]
                echo_args.append("--deflate" if value.lower() == "true" else "--no-deflate")
        with echo_server(echo_args) as e:
            er = run_load(e, LoadSpec(**{**asdict(spec), "echo": True}))
            print("echo: ", er.summary())
            print(f"ratio {res.samples_per_s / max(er.samples_per_s, 1e-9):.2f}")
    return 0
