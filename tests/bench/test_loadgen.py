"""The load generator's bookkeeping (issue 5), on a small load: no figures are asserted,
only that every frame is answered once, in order, with the numbers of /compensate, and
that the checks catch a lost, reordered or altered answer."""

from __future__ import annotations

import numpy as np
import pytest

import bench.loadgen as lg
from bench.loadgen import FS_HZ, LoadSpec, _Stream, drift_server, echo_server, run_load

pytestmark = pytest.mark.slow


def _stream(**kw) -> _Stream:
    pool = np.linspace(-5.0, 5.0, 1 << 16)
    return _Stream(LoadSpec(frame=4, **kw), sid=3, pool=pool)


def test_answers_in_order_pass():
    s = _stream()
    for seq in range(3):
        t, x = s.frame_samples(seq)
        s.check_answer(seq, t, x, final=False)
    assert (s.r.frames_answered, s.r.samples_answered) == (3, 12)
    assert [k[0] for k in s.r.kept] == [0]  # verify_every=16: frame 0 is kept


@pytest.mark.parametrize(
    "answers, message",
    [
        ([0, 2], "answer seq 2, expected 1"),  # a frame lost
        ([1], "answer seq 1, expected 0"),  # reordered
        ([0, 0], "answer seq 0, expected 1"),  # duplicated
    ],
)
def test_seq_faults_are_caught(answers, message):
    s = _stream()
    with pytest.raises(RuntimeError, match=message):
        for seq in answers:
            t, x = s.frame_samples(seq)
            s.check_answer(seq, t, x, final=False)


def test_lost_samples_are_caught():
    s = _stream(denoise="lag")
    t, x = s.frame_samples(0)
    s.check_answer(0, t[:2], x[:2], final=False)  # lag mode: part of a frame is fine
    with pytest.raises(RuntimeError, match="lost, duplicated or reordered"):
        s.check_answer(1, t[3:], x[3:], final=False)  # sample 2 skipped


def test_frames_are_deterministic():
    s = _stream(fmt="binary")
    data = s.encode(5)
    assert int.from_bytes(data[:8], "little") == 5
    rows = np.frombuffer(data, dtype="<f8", offset=8).reshape(-1, 2)
    assert np.array_equal(rows[:, 0], np.arange(20, 24) / FS_HZ)
    assert s.decode(data)[0] == 5


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with drift_server(tmp_path_factory.mktemp("load")) as srv:
        srv.train_device("LOAD-1")
        yield srv


@pytest.mark.parametrize("fmt", ["binary", "json"])
def test_small_load_is_answered_exactly(server, fmt):
    spec = LoadSpec(streams=4, frame=32, fmt=fmt, duration_s=1.0, processes=2, verify_every=4)
    res = run_load(server, spec)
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
    lg._verify(server, res.spec, "LOAD-1", results, res)
    assert res.mismatches and "stream 0: sample 0" in res.mismatches[0]


def test_echo_ceiling_small_load():
    with echo_server() as echo:
        res = run_load(echo, LoadSpec(streams=2, frame=64, duration_s=0.5, echo=True))
    assert res.ok, res.errors
    assert res.frames == res.frames_sent > 0


def test_handler_benchmark_answers_every_frame():
    # bench/bench_handler.py drives _Stream on a fake socket; it asserts that every frame
    # was answered, and here that its rows are well formed (no figure is judged).
    from bench.bench_handler import rows

    out = rows(quick=True)
    assert [r["benchmark"].split(",")[0] for r in out] == ["stream handler"] * 3
    assert all(r["measured"] > 0 and r["ok"] is None for r in out)


def test_full_gcs_between_two_readings():
    before = {"0.01": 1.0, "0.1": 2.0, "1.0": 2.0, "+Inf": 2.0, "count": 2.0, "sum": 0.05}
    after = {"0.01": 1.0, "0.1": 3.0, "1.0": 4.0, "+Inf": 4.0, "count": 4.0, "sum": 0.65}
    n, seconds, longest = lg.gc_full_between(before, after)
    assert (n, longest) == (2, 1.0) and seconds == pytest.approx(0.6)  # one ≤ 0.1, one ≤ 1
    assert lg.gc_full_between(after, after) == (0, 0.0, 0.0)
    assert lg.gc_full_between(None, after) is None
