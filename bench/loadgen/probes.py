"""The machine during a load: its steal, speed, wake-up cost, the server's full
collections and the generator's own event-loop lag."""

from __future__ import annotations

import asyncio
import math
import socket
import subprocess
import sys
import time

import httpx
import numpy as np

from bench.loadgen.servers import Server

LAG_EVERY_S = 0.005  # the generator's loop-lag probe (see LoopLag)


class LoopLag:
    """The generator's own event-loop delay: a timer every LAG_EVERY_S records how late
    it ran, until `deadline`. A late generator reads answers late, and that delay is in
    the measured round trips, although the server under test did not cause it."""

    def __init__(self, loop: asyncio.AbstractEventLoop, deadline: float, out: list) -> None:
        self.loop, self.deadline, self.out = loop, deadline, out
        due = loop.time() + LAG_EVERY_S
        self.handle = loop.call_at(due, self._tick, due)

    def _tick(self, due: float) -> None:
        now = self.loop.time()
        self.out.append(now - due)
        if now < self.deadline:
            self.handle = self.loop.call_at(now + LAG_EVERY_S, self._tick, now + LAG_EVERY_S)

    def stop(self) -> None:
        self.handle.cancel()


def percent_text(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1f} %"


def gc_text(gc_full: tuple[int, float, float] | None) -> str:
    if gc_full is None:
        return ""
    n, seconds, longest = gc_full
    if n == 0:
        return ", no full GC"
    return f", full GCs {n} ({1e3 * seconds:.0f} ms, longest ≤ {1e3 * longest:.0f} ms)"


def gc_pause_counts(server: Server) -> dict[str, float] | None:
    """The server's generation-2 `drift_gc_pause_seconds` series (cumulative bucket
    counts by bound, "count" and "sum"), or None when it has no such metric (the echo)."""
    try:
        text = httpx.get(server.base + "/metrics", timeout=10).text
    except httpx.HTTPError:
        return None
    out: dict[str, float] = {}
    for line in text.splitlines():
        if not line.startswith("drift_gc_pause_seconds") or 'generation="2"' not in line:
            continue
        name, _, value = line.rpartition(" ")
        if name.startswith("drift_gc_pause_seconds_bucket"):
            out[name.split('le="', 1)[1].split('"', 1)[0]] = float(value)
        elif name.startswith("drift_gc_pause_seconds_count"):
            out["count"] = float(value)
        elif name.startswith("drift_gc_pause_seconds_sum"):
            out["sum"] = float(value)
    return out if "count" in out else None


def gc_full_between(
    before: dict[str, float] | None, after: dict[str, float] | None
) -> tuple[int, float, float] | None:
    """(full collections, their seconds, bucket bound of the longest) between two
    `gc_pause_counts` readings; the bound is inf when the longest passed every bucket."""
    if before is None or after is None:
        return None
    n = int(after["count"] - before["count"])
    seconds = after["sum"] - before["sum"]
    bounds = sorted((float(k), k) for k in after if k not in ("count", "sum", "+Inf"))
    longest = next((b for b, k in bounds if after[k] - before.get(k, 0.0) >= n), math.inf)
    return n, seconds, longest if n else 0.0


def cpu_times() -> list[int] | None:
    """The machine's CPU time counters (/proc/stat, first line), or None off Linux."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu" or len(fields) < 9:
        return None
    return [int(v) for v in fields[1:]]


def steal_between(before: list[int] | None, after: list[int] | None) -> float | None:
    """Percent of all CPU time between two `cpu_times()` readings that was stolen."""
    if before is None or after is None:
        return None
    deltas = [b - a for a, b in zip(before, after, strict=True)]
    total = sum(deltas[:8])  # user … steal; guest time is already inside user
    return 100.0 * deltas[7] / total if total > 0 else None


def speed_reference_us() -> float:
    """Best of 5 runs of a fixed pure-Python loop, in µs (lower is a faster machine)."""
    best = float("inf")
    for _ in range(5):
        started = time.perf_counter()
        acc = 0
        for i in range(20_000):
            acc += i * i % 7
        best = min(best, time.perf_counter() - started)
    return best * 1e6


_RECEIVER = """
import socket
server = socket.create_server(("127.0.0.1", 0))
print(server.getsockname()[1], flush=True)
conn, _ = server.accept()
while conn.recv(65536):
    pass
"""


def wake_send_us(n: int = 1000) -> float:
    """Median µs of one 98-byte loopback TCP send to a process asleep in recv: a round
    trip of the load pays this twice (each side wakes the other), and on this VM it is
    the largest part of the server's CPU per frame, and what varies most."""
    receiver = subprocess.Popen(
        [sys.executable, "-c", _RECEIVER], stdout=subprocess.PIPE, text=True
    )
    try:
        port = int(receiver.stdout.readline())
        with socket.create_connection(("127.0.0.1", port)) as sock:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            message = b"x" * 98
            times = []
            for _ in range(n):
                started = time.perf_counter()
                sock.send(message)
                times.append(time.perf_counter() - started)
                time.sleep(2e-4)  # the receiver is asleep again before the next send
    finally:
        try:
            receiver.wait(timeout=10)  # it exits when the connection closes
        except subprocess.TimeoutExpired:
            receiver.kill()
            receiver.wait()
    return 1e6 * float(np.median(times))
