"""The client processes: each an asyncio loop driving its share of the streams."""

from __future__ import annotations

import asyncio
import contextlib
import gc
import json
import time
from dataclasses import asdict

import numpy as np

from bench.loadgen.checker import AnswerChecker
from bench.loadgen.probes import LoopLag
from bench.loadgen.traffic import LoadSpec, make_pool
from bench.wsclient import WsClient, connect


class GeneratedStream(AnswerChecker):
    """One device stream of the generator: sends, checks, and times its frames."""

    def __init__(self, spec: LoadSpec, sid: int, pool: np.ndarray) -> None:
        super().__init__(spec, sid, pool)
        self.sent_at: dict[int, float] = {}
        self.rtts: list[float] = []
        self.rtt_sent: list[float] = []  # when each timed frame was sent (perf_counter)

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
                    self.rtt_sent.append(sent)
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
        # stop once every stream of the load has sent its last frame (a frame interval after
        # the deadline), so that the streams' ends, all within one interval, are not in the
        # round trips of the frames still being answered: a fleet does not stop at once
        await asyncio.sleep(max(0.0, deadline + (interval or 0.0) - loop.time()))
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
    streams = [GeneratedStream(spec, sid, pool) for sid in sids]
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

    async def open_one(s: GeneratedStream) -> None:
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
    for s in streams:  # each stream's first frames encoded now, not all in the first second
        s.encode(0)
    conn.send(("connected", len(sockets)))
    # wait for the parent's go (all processes connected); the start time is shared
    t_wall_start = await loop.run_in_executor(None, start_event.get)
    t_start = loop.time() + max(0.0, t_wall_start - time.time())
    deadline = t_start + spec.duration_s
    await asyncio.sleep(max(0.0, t_start - loop.time()))

    async def run_one(s: GeneratedStream) -> None:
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
    probe = LoopLag(loop, deadline, lags)
    try:
        await asyncio.gather(*(run_one(s) for s in streams))
    finally:
        gc.enable()
        probe.stop()
    rtts = np.concatenate([np.asarray(s.rtts, dtype=np.float64) for s in streams] or [[]])
    # when each was sent, in seconds after the start (the slow frames' place in the run)
    perf_start = time.perf_counter() - (loop.time() - t_start)
    sent = np.concatenate([np.asarray(s.rtt_sent, dtype=np.float64) for s in streams] or [[]])
    conn.send(("done", [asdict(s.r) for s in streams], rtts, np.asarray(lags), sent - perf_start))


def client_main(spec: LoadSpec, url: str, token: str, sids, start_queue, conn) -> None:
    try:
        import uvloop

        uvloop.install()
    except ImportError:  # pragma: no cover
        pass
    try:
        asyncio.run(_client_async(spec, url, token, sids, start_queue, conn))
    except BaseException as exc:  # noqa: BLE001 - whatever it is, the parent is told
        with contextlib.suppress(OSError):
            conn.send(("failed", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()
