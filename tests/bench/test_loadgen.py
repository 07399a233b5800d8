"""The load generator's bookkeeping, on a small load: no figures are asserted,
only that every frame is answered once, in order, with the numbers of /compensate, and
that the checks catch a lost, reordered or altered answer."""

from __future__ import annotations

import json

import numpy as np
import pytest

import bench.loadgen as lg
from bench.loadgen import (
    FS_HZ,
    GeneratedStream,
    LoadSpec,
    drift_server,
    echo_server,
    load,
    run_load,
    traffic,
)
from service.streaming import wire

pytestmark = pytest.mark.slow


def _stream(sid: int = 3, **kw) -> GeneratedStream:
    pool = np.linspace(-5.0, 5.0, 1 << 16)
    return GeneratedStream(LoadSpec(**{"frame": 4, **kw}), sid=sid, pool=pool)


def _answer(fmt: str, seq: int, t, x) -> bytes | str:
    """A server answer of these times and values, as the service sends it."""
    if fmt == "binary":
        return wire.encode_columns(seq, [np.asarray(t), np.asarray(x)])
    t_s, values = np.asarray(t, dtype=np.float64).tolist(), np.asarray(x).tolist()
    message = {"type": "compensated", "seq": seq, "model_version": 1, "t_s": t_s, "x": values}
    return json.dumps(message)


def _feed(s: GeneratedStream, seq: int, t, x, *, final: bool = False) -> None:
    """Decode and check an answer as GeneratedStream.run does (the answer's own format)."""
    decoded = s.decode(_answer(s.spec.fmt, seq, t, x))
    assert decoded is not None and decoded[0] == seq
    s.check_answer(*decoded, final=final)


def _reference_encode(s: GeneratedStream, seq: int) -> bytes | str:
    """Frame `seq` encoded one frame at a time (the generator packs a chunk per pass)."""
    t, x = s.frame_samples(seq)
    if s.spec.fmt == "binary":  # a binary frame has the layout of a binary answer
        return _answer("binary", seq, t, x)
    return json.dumps(
        {"type": "samples", "seq": seq, "t_s": t.tolist(), "x": x.tolist()},
        separators=(",", ":"),
    )


FORMATS = pytest.mark.parametrize("fmt", ["binary", "json"])


@FORMATS
def test_answers_in_order_pass(fmt):
    s = _stream(fmt=fmt)
    for seq in range(5):
        _feed(s, seq, *s.frame_samples(seq))
    assert (s.r.frames_answered, s.r.samples_answered) == (5, 20)
    assert [k[0] for k in s.r.kept] == [3]  # verify_every=16: stream 3 keeps frame 3, 19, …


@FORMATS
@pytest.mark.parametrize(
    "answers, message",
    [
        ([0, 2], "answer seq 2, expected 1"),  # a frame lost
        ([1], "answer seq 1, expected 0"),  # reordered
        ([0, 0], "answer seq 0, expected 1"),  # duplicated
    ],
)
def test_seq_faults_are_caught(fmt, answers, message):
    s = _stream(fmt=fmt)
    with pytest.raises(RuntimeError, match=message):
        for seq in answers:
            _feed(s, seq, *s.frame_samples(seq))


@FORMATS
def test_lost_samples_are_caught(fmt):
    s = _stream(fmt=fmt, denoise="lag")
    t, x = s.frame_samples(0)
    _feed(s, 0, t[:2], x[:2])  # lag mode: part of a frame is fine
    with pytest.raises(RuntimeError, match="lost, duplicated or reordered"):
        _feed(s, 1, t[3:], x[3:])  # sample 2 skipped


def _one_bit_off(t: np.ndarray, i: int) -> np.ndarray:
    t = t.copy()
    t.view(np.uint64)[i] ^= 1  # the last bit of the mantissa
    return t


@FORMATS
@pytest.mark.parametrize(
    "fault",
    [
        lambda s: [(0, _one_bit_off(s.frame_samples(0)[0], 2), s.frame_samples(0)[1])],
        lambda s: [(0, _one_bit_off(s.frame_samples(0)[0], 0), s.frame_samples(0)[1])],
        lambda s: [(0, *(np.delete(c, 1) for c in s.frame_samples(0)))],  # a sample missing
        lambda s: [(0, *(c[1:] for c in s.frame_samples(0)))],  # the first sample missing
        lambda s: [s.frame_samples(0), s.frame_samples(0)],  # a frame duplicated, new seq
        lambda s: [s.frame_samples(1)],  # a frame skipped, right seq
        lambda s: [(0, *(c[[0, 2, 1, 3]] for c in s.frame_samples(0)))],  # reordered
        lambda s: [(0, *(np.insert(c, 2, c[1]) for c in s.frame_samples(0)))],  # a dup
    ],
    ids=[
        "bit-off",
        "first-bit-off",
        "missing",
        "first-missing",
        "dup-frame",
        "skip",
        "reorder",
        "dup-sample",
    ],
)
def test_wrong_times_are_caught(fmt, fault):
    s = _stream(fmt=fmt)
    answers = fault(s)
    with pytest.raises(RuntimeError, match="lost, duplicated or reordered"):
        for seq, answer in enumerate(answers):
            t, x = answer[-2:]
            _feed(s, seq, t, x)


@FORMATS
def test_bit_off_after_many_frames_is_caught(fmt):
    # past the first growth of the shared table of times (4,096 samples)
    s = _stream(fmt=fmt, frame=50)
    for seq in range(100):
        _feed(s, seq, *s.frame_samples(seq))
    t, x = s.frame_samples(100)
    with pytest.raises(RuntimeError, match="samples 5000..5049"):
        _feed(s, 100, _one_bit_off(t, 49), x)


def test_malformed_answers_are_caught():
    s = _stream()
    with pytest.raises(
        RuntimeError, match="binary answer: the 56 bytes after the header are not whole rows of 2"
    ):
        s.decode(_answer("binary", 0, *s.frame_samples(0))[:-8])  # half a row
    with pytest.raises(RuntimeError, match="server error 422: bad"):
        s.decode(json.dumps({"type": "error", "status": 422, "detail": "bad"}))
    with pytest.raises(RuntimeError, match="unexpected message 'ready'"):
        s.decode(json.dumps({"type": "ready"}))
    with pytest.raises(RuntimeError, match="same length"):
        s.decode(json.dumps({"type": "compensated", "seq": 0, "t_s": [0.0], "x": []}))
    assert s.decode(json.dumps({"type": "model", "model_version": 2})) is None


@FORMATS
def test_kept_values_are_the_answered_ones(fmt):
    s = _stream(fmt=fmt, verify_every=2)
    answered = []
    for seq in range(5):
        t, x = s.frame_samples(seq)
        x = -2.0 * x + 0.1  # "compensated"
        answered.append(x)
        _feed(s, seq, t, x)
    assert [k[0] for k in s.r.kept] == [1, 3]  # stream 3: the odd frames
    for seq, sent, got in s.r.kept:
        assert sent == s.frame_samples(seq)[1].tolist()
        assert got == answered[seq].tolist()


def test_streams_keep_their_frames_at_different_times():
    # a paced load's streams each keep one of the frames the run sends, spread over the run
    # (not all at its first frame: a burst of the generator's work at the start)
    spec = {"verify_every": 64, "rate_hz": 100.0, "frame": 100, "duration_s": 10.0}
    phases = [_stream(sid=sid, **spec).keep_phase for sid in range(20)]
    assert sorted(set(phases)) == list(range(10))  # 10 frames sent: each is someone's


@FORMATS
def test_whole_streams_keep_every_answered_value(fmt):
    s = _stream(sid=0, fmt=fmt, denoise="lag", verify_streams=1)
    assert s.keep_whole
    t, x = s.frame_samples(0)
    _feed(s, 0, t[:0], x[:0])  # lag: nothing yet
    _feed(s, 1, t[:3], x[:3] + 1)
    t1, x1 = s.frame_samples(1)
    _feed(s, 1, np.r_[t[3:], t1], np.r_[x[3:], x1] + 1, final=True)  # the flush
    assert s.r.samples_answered == 8
    assert np.concatenate(s.whole_out).tolist() == (np.r_[x, x1] + 1).tolist()


@FORMATS
@pytest.mark.parametrize("frame", [4, 300, 4096])
def test_frames_equal_the_reference_encoding(fmt, frame):
    pool = lg.make_pool()
    for sid in (0, 3, 999):
        s = GeneratedStream(LoadSpec(frame=frame, fmt=fmt), sid=sid, pool=pool)
        k = traffic.frames_per_chunk(frame)
        # in order across chunk boundaries (as sent), then back and forth
        seqs = [*range(2 * k + 2), 5 * k - 1, 5 * k, 3, 7 * k + 1, 0]
        for seq in seqs:
            assert s.encode(seq) == _reference_encode(s, seq), (sid, seq)


def test_sample_times_grow_by_doubling():
    times = traffic.SampleTimes(initial=8)
    want = np.arange(100) / FS_HZ
    assert times.raw(3, 5) == want[3:5].astype("<f8").tobytes()
    assert times.raw(90, 100) == want[90:100].astype("<f8").tobytes()
    assert len(times._raw) == 8 * 128
    assert times.floats(0, 9) == want[:9].tolist()
    assert times.floats(97, 100) == want[97:100].tolist() and len(times._floats) == 128
    assert times.raw(5, 5) == b"" and times.floats(7, 7) == []


def test_frames_are_deterministic():
    s = _stream(fmt="binary")
    data = s.encode(5)
    seq, rows = wire.decode(data, 2)
    assert seq == 5
    assert np.array_equal(rows[:, 0], np.arange(20, 24) / FS_HZ)
    assert s.decode(data)[0] == 5


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with drift_server(tmp_path_factory.mktemp("load")) as srv:
        srv.train_device("LOAD-1")
        yield srv


@pytest.mark.parametrize("port", ["api", "dataplane"])
@pytest.mark.parametrize("fmt", ["binary", "json"])
def test_small_load_is_answered_exactly(server, fmt, port):
    spec = LoadSpec(streams=4, frame=32, fmt=fmt, duration_s=1.0, processes=2, verify_every=4)
    res = run_load(server.via(port), spec)
    assert res.ok, res.errors + res.mismatches
    assert res.frames == res.frames_sent > 0
    assert res.samples == res.samples_sent == 32 * res.frames
    assert res.verified_streams == 4 and res.verified_frames >= 4
    assert res.rtt_ms["p50"] > 0 and res.server_rss_mb > 0
    assert res.speed_ref_us > 0 and res.wake_send_us > 0
    assert 0 <= res.client_lag_ms["p50"] <= res.client_lag_ms["p99"] <= res.client_lag_ms["max"]
    if lg.cpu_times() is not None:  # Linux: the steal of the run and of its worst 0.1 s
        assert 0.0 <= res.steal_pct <= 100.0
        assert res.steal_peak_pct is not None and 0.0 <= res.steal_peak_pct <= 100.0


def test_paced_lag_load_replays_exactly(server):
    spec = LoadSpec(
        streams=3, frame=50, denoise="lag", rate_hz=2000, duration_s=1.5, verify_streams=2
    )
    res = run_load(server, spec)
    assert res.ok, res.errors + res.mismatches
    # every sample answered, the last G at the stop's flush; paced: about 3 × 2000 × 1.5
    assert res.samples == res.samples_sent
    assert 0.5 * 9000 <= res.samples_sent <= 9000
    assert res.verified_streams == 2


def test_steal_is_the_share_of_stolen_time():
    # /proc/stat: user nice system idle iowait irq softirq steal guest guest_nice
    before = [100, 0, 50, 800, 0, 0, 0, 50, 30, 0]
    after = [150, 0, 70, 900, 0, 0, 0, 80, 40, 0]  # 200 ticks in all, 30 of them stolen
    assert lg.steal_between(before, after) == pytest.approx(15.0)
    assert lg.steal_between(None, after) is None
    assert lg.steal_between(before, before) is None  # no time passed


def test_a_wrong_number_is_reported(server):
    res = run_load(server, LoadSpec(streams=1, frame=16, duration_s=0.5, processes=1))
    assert res.ok
    results = [{"sid": 0, "kept": [(0, [0.0] * 16, [1.0] * 16)], "whole": None}]
    load._verify(server, res.spec, "LOAD-1", results, res)
    assert res.mismatches and "stream 0: sample 0" in res.mismatches[0]


@pytest.mark.parametrize("stack", ["starlette", "picows"])
def test_echo_ceiling_small_load(stack):
    with echo_server(["--stack", stack]) as echo:
        res = run_load(echo, LoadSpec(streams=2, frame=64, duration_s=0.5, echo=True))
    assert res.ok, res.errors
    assert res.frames == res.frames_sent > 0


def test_handler_benchmark_answers_every_frame():
    # bench/bench_handler.py drives StreamSession and the data plane's adapter without a
    # socket; it asserts that every frame was answered, and here that its rows are well
    # formed (what it judges, the tail against power-on, is the benchmark's, not a test's)
    from bench.bench_handler import START_S, rows

    out = rows(quick=True)
    kinds = [r["benchmark"].split(",")[0] for r in out]
    assert kinds == (
        ["stream handler"] * 3 * len(START_S)
        + ["stream handler with uncertainty"] * 4
        + ["data plane adapter"] * 2
    )
    assert all(r["measured"] > 0 and r["unit"] == "µs per frame" for r in out)
    judged = [r for r in out if r["ok"] is not None]
    # each tail row against its power-on row; each uncertainty row against the same frames
    assert len(judged) == 3 * (len(START_S) - 1) + 4


def test_full_gcs_between_two_readings():
    before = {"0.01": 1.0, "0.1": 2.0, "1.0": 2.0, "+Inf": 2.0, "count": 2.0, "sum": 0.05}
    after = {"0.01": 1.0, "0.1": 3.0, "1.0": 4.0, "+Inf": 4.0, "count": 4.0, "sum": 0.65}
    n, seconds, longest = lg.gc_full_between(before, after)
    assert (n, longest) == (2, 1.0) and seconds == pytest.approx(0.6)  # one ≤ 0.1, one ≤ 1
    assert lg.gc_full_between(after, after) == (0, 0.0, 0.0)
    assert lg.gc_full_between(None, after) is None


def test_a_client_process_that_dies_is_reported():
    """A client process that ends without a report (killed, or failed before it could
    catch its error) is an error naming its exit code, not an EOFError of the pipe."""
    import multiprocessing as mp
    import os

    ctx = mp.get_context("spawn")
    reader, writer = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=os._exit, args=(3,), daemon=True)
    proc.start()
    writer.close()
    kind, why = load._report(reader, proc, 30, "connected")
    proc.join(5)
    assert kind == "failed"
    assert "exited with code 3" in why


def test_a_client_process_that_is_silent_is_reported():
    import multiprocessing as mp

    reader, writer = mp.Pipe(duplex=False)
    proc = mp.get_context("spawn").Process(target=sum, args=([],))  # never started
    assert load._report(reader, proc, 0.05, "finished")[0] == "failed"
    writer.close()


def test_echo_ceiling_runs_with_the_servers_options():
    """The echo is the ceiling of the same server settings as `drift serve`."""
    from bench.echo_server import server_options
    from service.cli.main import UVICORN_OPTIONS

    options = server_options(["--port", "8100"])
    assert {k: options[k] for k in UVICORN_OPTIONS} == UVICORN_OPTIONS
    assert server_options(["--port", "1", "--deflate"])["ws_per_message_deflate"] is True
