"""Load generator for `WS /v1/devices/{serial}/stream`.

K client processes (multiprocessing), each an asyncio loop with its share of N device
streams (bench/wsclient.py: a lean RFC 6455 client driven by callbacks). Every stream
sends frames of `frame` samples, JSON or binary, either as fast as the server answers
(`in_flight` frames pipelined) or paced at `rate_hz` samples per second, for `duration_s`
seconds after all streams are connected; then `stop`. Reported: aggregate samples/s and
frames/s, round trip per frame (p50/p99/max), server CPU and peak RSS (psutil on the
server pid), errors.

Bookkeeping, on every frame: the answer's seq is the next one sent (exactly once, in
order) and its times are exactly the next samples sent (nothing lost, duplicated or
reordered, also in `lag` mode where answers trail by G samples); at the end every sent
sample was answered. Numbers: every `verify_every`-th frame of every stream (denoise
`off`) is kept and checked after the load against `POST /compensate` of the same samples
(compensation is elementwise there, so a subset compensates the same); in `lag` mode the
first streams keep everything and are replayed through `StreamCompensator` with the same
artifact (loaded from the server's database) and the same frame cuts.

    from bench.loadgen import LoadSpec, drift_server, run_load
    with drift_server(tmpdir) as srv:
        serial = srv.train_device("LOAD-1")
        result = run_load(srv, LoadSpec(streams=64, frame=256), serial)
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import json
import math
import multiprocessing as mp
import os
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import httpx
import numpy as np

from bench.wsclient import WsClient, connect

TOKEN = "bench-load-admin-token"
FS_HZ = 100.0  # nominal sample rate of the generated streams (t_s = index / FS_HZ)
POOL = 1 << 16  # generated values are slices of one pool of this many mg values
LAG_EVERY_S = 0.005  # the generator's loop-lag probe (see _LoopLag)
CHUNK_SAMPLES = 2048  # a stream encodes its frames in chunks of about this many samples


# --------------------------------------------------------------------------- servers


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Server:
    """A server under test: its base URL, process, and (drift only) database."""

    base: str
    proc: subprocess.Popen
    database_url: str | None = None
    token: str = TOKEN
    processes: int = 1  # API processes (DRIFT_PROCESSES); /metrics is one process's

    @property
    def ws_base(self) -> str:
        return self.base.replace("http://", "ws://")

    @property
    def pid(self) -> int:
        return self.proc.pid

    def headers(self) -> dict:
        return {"Authorization": f"Bearer {self.token}"}

    def train_device(self, serial: str, n_runs: int = 9, seed: int = 0) -> int:
        """Upload `n_runs` simulated paper-sized runs and train; returns the version."""
        from models.simulate import simulate_runs

        with httpx.Client(base_url=self.base, headers=self.headers(), timeout=120) as c:
            for run in simulate_runs(n_runs=n_runs, seed=seed):
                c.post(
                    f"/v1/devices/{serial}/runs",
                    json={
                        "t_s": run.t_s.tolist(),
                        "unit": "mg",
                        "axes": {"x": run.axes["x"].tolist()},
                        "reference": {"x": run.reference_mg["x"]},
                    },
                ).raise_for_status()
            r = c.post(f"/v1/devices/{serial}/models?wait=true", json={})
            if r.status_code != 201:
                raise RuntimeError(f"training failed: HTTP {r.status_code} {r.text[:300]}")
            return int(r.json()["version"])

    def load_model(self, serial: str, version: int):
        """The DriftModel of (serial, version), read from the server's database."""
        from sqlalchemy import create_engine, text

        from models.drift import DriftModel

        engine = create_engine(self.database_url)
        try:
            with engine.connect() as con:
                blob = con.execute(
                    text(
                        "select mv.artifact from model_versions mv join devices d"
                        " on d.id = mv.device_id where d.serial = :s and mv.version = :v"
                    ),
                    {"s": serial, "v": version},
                ).scalar_one()
        finally:
            engine.dispose()
        return DriftModel.from_bytes(bytes(blob)).prepare()


def _wait_ready(base: str, proc: subprocess.Popen, path: str, timeout_s: float = 60) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode}")
        with contextlib.suppress(httpx.HTTPError):
            if httpx.get(base + path, timeout=1).status_code < 500:
                return
        time.sleep(0.1)
    raise RuntimeError("server did not become ready")


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


@contextlib.contextmanager
def drift_server(
    workdir: Path | str,
    *,
    database_url: str | None = None,
    env: dict | None = None,
    uvicorn_args: list[str] | None = None,
    log_path: Path | str | None = None,
) -> Iterator[Server]:
    """A real `drift serve` on a free port (temp SQLite unless `database_url`).

    `uvicorn_args` (experiments only): run `uvicorn service.app:create_app --factory` with
    these extra options instead, after `drift migrate`, to compare server settings.
    """
    port = free_port()
    url = database_url or f"sqlite:///{Path(workdir) / 'load.db'}"
    full_env = dict(
        os.environ,
        DRIFT_DATABASE_URL=url,
        DRIFT_ADMIN_TOKEN=TOKEN,
        DRIFT_LOG_LEVEL="WARNING",
        DRIFT_MAX_STREAMS="5000",
        DRIFT_MAX_STREAMS_PER_KEY="5000",
        **(env or {}),
    )
    bindir = Path(sys.executable).parent
    if uvicorn_args is None:
        cmd = [str(bindir / "drift"), "serve", "--host", "127.0.0.1", "--port", str(port)]
    else:
        subprocess.run([str(bindir / "drift"), "migrate"], env=full_env, check=True)
        cmd = [
            sys.executable,
            "-m",
            "uvicorn",
            "service.app:create_app",
            "--factory",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--log-level",
            "warning",
            "--no-access-log",
            *uvicorn_args,
        ]
    out = open(log_path, "ab") if log_path else subprocess.DEVNULL  # noqa: SIM115
    proc = subprocess.Popen(cmd, env=full_env, stdout=out, stderr=out)
    base = f"http://127.0.0.1:{port}"
    try:
        _wait_ready(base, proc, "/readyz")
        yield Server(base, proc, url, processes=int(full_env.get("DRIFT_PROCESSES", "1")))
    finally:
        _stop(proc)
        if log_path:
            out.close()


@contextlib.contextmanager
def echo_server(extra_args: list[str] | None = None) -> Iterator[Server]:
    """bench/echo_server.py under uvicorn with `drift serve`'s settings, on a free port."""
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "bench.echo_server", "--port", str(port), *(extra_args or [])],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        _wait_ready(base, proc, "/")
        yield Server(base, proc)
    finally:
        _stop(proc)


# --------------------------------------------------------------------------- the load


@dataclass
class LoadSpec:
    """One load: N streams of frames of `frame` samples for `duration_s` seconds."""

    streams: int = 64
    frame: int = 256
    fmt: str = "binary"  # "binary" | "json"
    denoise: str = "off"  # "off" | "causal" | "lag"
    rate_hz: float | None = None  # samples/s per stream; None: as fast as answered
    in_flight: int = 4  # frames pipelined per stream (unpaced); a cap when paced
    duration_s: float = 10.0
    processes: int = 2
    verify_every: int = 16  # off: keep every k-th frame for the /compensate check
    verify_streams: int = 2  # lag/causal: streams kept whole for the replay check
    echo: bool = False  # the server is the echo: check bookkeeping only
    connect_concurrency: int = 32  # per process


@dataclass
class StreamResult:
    sid: int
    frames_sent: int = 0
    frames_answered: int = 0
    samples_sent: int = 0
    samples_answered: int = 0
    first_send: float = 0.0
    last_answer: float = 0.0
    errors: list[str] = field(default_factory=list)
    kept: list[tuple[int, list[float], list[float]]] = field(default_factory=list)
    whole: tuple[list, list] | None = None  # lag: (frames' sample counts, answered x)


def make_pool() -> np.ndarray:
    """The POOL mg values every stream's samples are taken from (the same in every run)."""
    return np.round(np.random.default_rng(12345).normal(-3.0, 1.5, POOL), 6)


def _values(index: np.ndarray, sid: int, pool: np.ndarray) -> np.ndarray:
    return pool[(index + 7919 * sid) % POOL]


def _frames_per_chunk(frame: int) -> int:
    """Frames a stream encodes per numpy pass: up to 64, about CHUNK_SAMPLES samples."""
    return max(1, min(64, CHUNK_SAMPLES // frame))


class _SampleTimes:
    """The sample times idx / FS_HZ (idx = 0, 1, 2, …) that every stream sends, shared by
    the streams of a process: as one buffer of little-endian float64 bytes and as one list
    of Python floats, each built on first use and grown by doubling.

    An answer's times are checked against a slice of these (bytes for a binary answer,
    floats for a JSON one) instead of numpy work per frame. Computed as `frame_samples`
    computes them (int64 arange / FS_HZ, correctly rounded), so equal means bit-equal."""

    def __init__(self, initial: int = 1 << 12) -> None:
        self.initial = initial
        self._raw = b""
        self._floats: list[float] = []

    def _size(self, have: int, end: int) -> int:
        n = max(have, self.initial)
        while n < end:
            n *= 2
        return n

    def raw(self, start: int, end: int) -> bytes:
        """Times start … end-1 as little-endian float64 bytes."""
        if 8 * end > len(self._raw):
            n = self._size(len(self._raw) // 8, end)
            self._raw = (np.arange(n) / FS_HZ).astype("<f8", copy=False).tobytes()
        return self._raw[8 * start : 8 * end]

    def floats(self, start: int, end: int) -> list[float]:
        """Times start … end-1 as Python floats."""
        if end > len(self._floats):
            self._floats = (np.arange(self._size(len(self._floats), end)) / FS_HZ).tolist()
        return self._floats[start:end]


_TIMES = _SampleTimes()  # per process (the client processes are spawned)
_SEQ = struct.Struct("<Q")  # a binary frame's leading seq

#: A column of an answer: the raw little-endian float64 bytes of a binary answer (bytes, or
#: a memoryview of 8-byte items) or the floats of a JSON answer.
Column = bytes | memoryview | list[float]


def _column_array(column: Column) -> np.ndarray:
    """A column as float64 numpy (only for the answers whose values are kept)."""
    if isinstance(column, list):
        return np.asarray(column, dtype=np.float64)
    return np.frombuffer(bytes(column), dtype="<f8")


class _Stream:
    """One device stream of the generator."""

    def __init__(self, spec: LoadSpec, sid: int, pool: np.ndarray) -> None:
        self.spec, self.sid, self.pool = spec, sid, pool
        self.r = StreamResult(sid)
        self.sent_at: dict[int, float] = {}
        self.rtts: list[float] = []
        self.next_answer_seq = 0
        self.keep_whole = spec.denoise != "off" and sid < spec.verify_streams and not spec.echo
        # mode off: every keep_every-th answer is kept for the /compensate check (0: none)
        self.keep_every = spec.verify_every if spec.denoise == "off" and not spec.echo else 0
        self.whole_counts: list[int] = []
        self.whole_out: list[np.ndarray] = []
        self.times = _TIMES
        # the encoded chunk of frames (see encode): its number and its frames
        self._per_chunk = _frames_per_chunk(spec.frame)
        self._chunk = -1
        self._frames: list[bytes] = []  # binary
        self._t_lists: list[list[float]] = []  # JSON
        self._x_lists: list[list[float]] = []

    def frame_samples(self, seq: int) -> tuple[np.ndarray, np.ndarray]:
        """(t, x) of frame `seq`: the reference for what is sent and kept."""
        idx = np.arange(seq * self.spec.frame, (seq + 1) * self.spec.frame)
        return idx / FS_HZ, _values(idx, self.sid, self.pool)

    def _encode_chunk(self, chunk: int) -> None:
        """Frames chunk·k … chunk·k + k-1 in one numpy pass: per frame, only a slice (binary)
        or a json.dumps of ready lists (JSON) is left. Same numbers as `frame_samples`:
        the elementwise formulas do not depend on how many samples one call covers."""
        frame, k = self.spec.frame, self._per_chunk
        first = chunk * k
        idx = np.arange(first * frame, (first + k) * frame)
        t = (idx / FS_HZ).reshape(k, frame)
        x = _values(idx, self.sid, self.pool).reshape(k, frame)
        if self.spec.fmt == "binary":
            # one row per frame, laid out as on the wire: uint64 seq, then (t, x) pairs
            rows = np.empty((k, 1 + 2 * frame), dtype="<u8")
            rows[:, 0] = np.arange(first, first + k)
            values = rows.view("<f8")
            values[:, 1::2] = t
            values[:, 2::2] = x
            data, size = rows.tobytes(), rows.itemsize * rows.shape[1]
            self._frames = [data[i * size : (i + 1) * size] for i in range(k)]
        else:
            self._t_lists, self._x_lists = t.tolist(), x.tolist()
        self._chunk = chunk

    def encode(self, seq: int) -> bytes | str:
        """Frame `seq` as sent: binary (uint64 seq, float64 rows [t, x], little-endian) or
        a JSON `samples` message. Any seq; the chunk is re-encoded when seq leaves it."""
        chunk, i = divmod(seq, self._per_chunk)
        if chunk != self._chunk:
            self._encode_chunk(chunk)
        if self.spec.fmt == "binary":
            return self._frames[i]
        return json.dumps(
            {"type": "samples", "seq": seq, "t_s": self._t_lists[i], "x": self._x_lists[i]},
            separators=(",", ":"),
        )

    def decode(self, reply: bytes | str) -> tuple[int, Column, Column] | None:
        """(seq, t, x) of a data answer; None for a control message (model switch).

        Binary: t is the bytes of the t column and x a memoryview of the x column (8-byte
        items), both raw little-endian float64, so that no numpy call is made per frame.
        JSON: the parsed lists of floats."""
        if isinstance(reply, bytes):
            if len(reply) < 8 or (len(reply) - 8) % 16:
                raise RuntimeError(
                    f"binary answer of {len(reply)} bytes is not a seq and rows of (t, x)"
                )
            rows = memoryview(reply)[8:].cast("Q")  # 8-byte items; bytes kept as they are
            return _SEQ.unpack_from(reply)[0], rows[0::2].tobytes(), rows[1::2]
        message = json.loads(reply)
        kind = message.get("type")
        if kind == "model":
            return None
        if kind == "error":
            raise RuntimeError(f"server error {message.get('status')}: {message.get('detail')}")
        if kind not in ("compensated", "samples"):
            raise RuntimeError(f"unexpected message {kind!r}")
        seq, t, x = int(message["seq"]), message["t_s"], message["x"]
        if not isinstance(t, list) or not isinstance(x, list) or len(t) != len(x):
            raise RuntimeError(f"answer {seq}: t_s and x are not two lists of the same length")
        return seq, t, x

    def check_answer(self, seq: int, t: Column, x: Column, *, final: bool) -> None:
        """Exactly once, in order; the answered times are the next samples sent, bit for bit
        (compared as bytes or floats with the shared table of sample times)."""
        r = self.r
        if not final:
            if seq != self.next_answer_seq:
                raise RuntimeError(f"answer seq {seq}, expected {self.next_answer_seq}")
            self.next_answer_seq += 1
            r.frames_answered += 1
        start = r.samples_answered
        if isinstance(t, list):
            n = len(t)
            same = t == self.times.floats(start, start + n)
        else:
            n = len(t) >> 3
            same = t == self.times.raw(start, start + n)
        if n:
            if not same:
                raise RuntimeError(
                    f"frame {seq}: answered times are not samples {start}..{start + n - 1} "
                    "(lost, duplicated or reordered samples)"
                )
            r.samples_answered += n
        if self.keep_whole:
            self.whole_out.append(_column_array(x))
        elif self.keep_every and not final and seq % self.keep_every == 0:
            _, sent_x = self.frame_samples(seq)
            r.kept.append((seq, sent_x.tolist(), _column_array(x).tolist()))

    async def run(self, conn: WsClient, t_start: float, deadline: float) -> None:
        """Send frames until `deadline` and check every answer, then stop the stream.

        Callbacks on the event loop (a timer per paced frame, one call per answer) rather
        than tasks: the generator must leave the two cores to the server under test."""
        spec = self.spec
        loop = asyncio.get_running_loop()
        interval = None if spec.rate_hz is None else spec.frame / spec.rate_hz
        phase = 0.0 if interval is None else interval * ((self.sid * 0.6180339887) % 1.0)
        done: asyncio.Future[None] = loop.create_future()
        state = {"seq": 0, "in_flight": 0, "over": False, "blocked": False}

        def finish(exc: BaseException | None = None) -> None:
            if not done.done():
                if exc is None:
                    done.set_result(None)
                else:
                    done.set_exception(exc)

        def send_one() -> None:
            seq = state["seq"]
            frame = self.encode(seq)
            self.sent_at[seq] = time.perf_counter()
            if seq == 0:
                self.r.first_send = time.monotonic()
            conn.send(frame)
            self.r.frames_sent += 1
            self.r.samples_sent += spec.frame
            if self.keep_whole:
                self.whole_counts.append(spec.frame)
            state["seq"] = seq + 1
            state["in_flight"] += 1

        def sending_over() -> None:
            state["over"] = True
            if state["in_flight"] == 0:
                finish()

        def schedule_next() -> None:  # paced
            due = t_start + phase + state["seq"] * interval
            if due >= deadline:
                sending_over()
            else:
                loop.call_at(due, on_due)

        def send_next() -> None:
            if loop.time() >= deadline:
                sending_over()
                return
            send_one()
            if interval is not None:
                schedule_next()

        def on_due() -> None:  # a paced frame's time came
            if done.done():
                return
            try:
                if state["in_flight"] >= spec.in_flight:
                    state["blocked"] = True  # sent as soon as an answer frees the window
                else:
                    send_next()
            except Exception as exc:  # noqa: BLE001 - the stream's error
                finish(exc)

        def on_message(reply: bytes | str) -> None:
            if done.done():
                return
            try:
                decoded = self.decode(reply)
                if decoded is None:
                    return
                seq, t, x = decoded
                sent = self.sent_at.pop(seq, None)
                if sent is not None:
                    self.rtts.append(time.perf_counter() - sent)
                self.check_answer(seq, t, x, final=False)
                self.r.last_answer = time.monotonic()
                state["in_flight"] -= 1
                if state["over"]:
                    if state["in_flight"] == 0:
                        finish()
                elif interval is None:
                    send_next()
                elif state["blocked"]:
                    state["blocked"] = False
                    send_next()
            except Exception as exc:  # noqa: BLE001
                finish(exc)

        conn.on_message = on_message
        conn.closed.add_done_callback(
            lambda _: finish(RuntimeError("the connection ended before every frame was answered"))
        )
        if interval is None:
            for _ in range(spec.in_flight):
                if state["over"]:
                    break
                send_next()
        else:
            schedule_next()
        await done
        # stop: the server flushes what it holds back (lag), then closes 1000
        finals: list[bytes | str] = []
        conn.on_message = finals.append
        conn.send(json.dumps({"type": "stop"}))
        with contextlib.suppress(asyncio.TimeoutError):
            await asyncio.wait_for(asyncio.shield(conn.closed), 30)
        for reply in finals:
            decoded = self.decode(reply)
            if decoded is not None:
                self.check_answer(decoded[0], decoded[1], decoded[2], final=True)
        if not spec.echo and self.r.samples_answered != self.r.samples_sent:
            raise RuntimeError(
                f"{self.r.samples_sent} samples sent, {self.r.samples_answered} answered"
            )
        if self.keep_whole:
            self.r.whole = (
                self.whole_counts,
                np.concatenate(self.whole_out).tolist() if self.whole_out else [],
            )


async def _client_async(spec: LoadSpec, url: str, token: str, sids, start_event, conn) -> None:
    pool = make_pool()
    loop = asyncio.get_running_loop()
    streams = [_Stream(spec, sid, pool) for sid in sids]
    sockets: dict[int, WsClient] = {}
    gate = asyncio.Semaphore(spec.connect_concurrency)
    start = json.dumps(
        {
            "type": "start",
            "axes": ["x"],
            "unit": "mg",
            "denoise": spec.denoise,
            "format": spec.fmt,
        }
    )

    async def open_one(s: _Stream) -> None:
        async with gate:
            ws = None
            try:
                ws = await asyncio.wait_for(
                    connect(url, {"Authorization": f"Bearer {token}"}, max_size=2**24), 60
                )
                ws.send(start)
                ready = json.loads(await asyncio.wait_for(ws.recv(), 60))
                if ready.get("type") != "ready":
                    raise RuntimeError(f"start answered {ready}")
                sockets[s.sid] = ws
            except Exception as exc:  # noqa: BLE001 - reported as an error of the stream
                s.r.errors.append(f"connect: {type(exc).__name__}: {exc}")
                if ws is not None and ws.transport is not None:
                    ws.transport.close()

    await asyncio.gather(*(open_one(s) for s in streams))
    conn.send(("connected", len(sockets)))
    # wait for the parent's go (all processes connected); the start time is shared
    t_wall_start = await loop.run_in_executor(None, start_event.get)
    t_start = loop.time() + max(0.0, t_wall_start - time.time())
    deadline = t_start + spec.duration_s
    await asyncio.sleep(max(0.0, t_start - loop.time()))

    async def run_one(s: _Stream) -> None:
        ws = sockets.get(s.sid)
        if ws is None:
            return
        try:
            await s.run(ws, t_start, deadline)
        except Exception as exc:  # noqa: BLE001
            s.r.errors.append(f"{type(exc).__name__}: {exc}")
        finally:
            ws.close()
            if ws.transport is not None:
                ws.transport.close()

    # No cyclic GC while measuring: the generator's garbage is freed by reference counting,
    # and a full collection over its kept answers would pause it for tens of ms, which
    # would show up as round-trip time of the server.
    gc.collect()
    gc.disable()
    lags: list[float] = []
    probe = _LoopLag(loop, deadline, lags)
    try:
        await asyncio.gather(*(run_one(s) for s in streams))
    finally:
        gc.enable()
        probe.stop()
    rtts = np.concatenate([np.asarray(s.rtts, dtype=np.float64) for s in streams] or [[]])
    conn.send(("done", [asdict(s.r) for s in streams], rtts, np.asarray(lags)))


class _LoopLag:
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


def _client_main(spec: LoadSpec, url: str, token: str, sids, start_queue, conn) -> None:
    try:
        import uvloop

        uvloop.install()
    except ImportError:  # pragma: no cover
        pass
    try:
        asyncio.run(_client_async(spec, url, token, sids, start_queue, conn))
    except Exception as exc:  # noqa: BLE001
        conn.send(("failed", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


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
            f"steal {_pct(self.steal_pct)}/{_pct(self.steal_peak_pct)}, "
            f"ref {self.speed_ref_us:.0f} µs, wake-up send {self.wake_send_us:.0f} µs"
            f"{_gc_text(self.gc_full)}, generator loop lag p99 "
            f"{self.client_lag_ms.get('p99', math.nan):.1f} ms"
        )


def _pct(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1f} %"


def _gc_text(gc_full: tuple[int, float, float] | None) -> str:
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
            target=_client_main,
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
    for r, _ in pipes:
        if not r.poll(180):
            raise RuntimeError("client processes did not connect in time")
        kind, payload = r.recv()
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
    client_lags: list[np.ndarray] = []
    timeout = spec.duration_s + 120
    for r, _ in pipes:
        if not r.poll(timeout):
            errors.append("a client process did not finish in time")
            continue
        message = r.recv()
        if message[0] == "failed":
            errors.append(f"client process: {message[1]}")
            continue
        results.extend(message[1])
        rtts.append(message[2])
        client_lags.append(message[3])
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
        speed_ref_us=speed_ref,
        wake_send_us=wake_ref,
    )
    if not spec.echo:
        _verify(server, spec, serial, results, result)
    return result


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
            outs.append(sc.push(idx / FS_HZ, {"x": _values(idx, res["sid"], pool)}).axes["x"])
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


if __name__ == "__main__":
    sys.exit(main())
