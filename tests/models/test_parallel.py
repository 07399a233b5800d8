"""Tests of models.parallel: the axes of a fit on threads, taken in order."""

from __future__ import annotations

import json
import threading
import time

import pytest

import models.parallel as parallel
from models.drift import DriftModel
from models.evaluation import fit_and_evaluate
from models.parallel import AxisProgress, in_order
from models.simulate import simulate_runs


def test_results_come_in_order_and_the_work_overlaps():
    inside = threading.Barrier(2, timeout=10)  # both threads must be in `work` at once

    def work(i: int, delay: float) -> int:
        if i < 2:
            inside.wait()
        time.sleep(delay)
        return i

    assert list(in_order(work, [0.2, 0.0, 0.05, 0.0], threads=2)) == [0, 1, 2, 3]


def test_one_thread_runs_in_the_callers_thread():
    me = threading.get_ident()
    assert list(in_order(lambda i, x: threading.get_ident() == me, "abc", threads=1)) == [True] * 3


def test_an_exception_is_raised_in_order():
    done = []

    def work(i: int, x: str) -> str:
        if x == "bad":
            raise ValueError("axis bad")
        done.append(x)
        return x

    out = []
    with pytest.raises(ValueError, match="axis bad"):
        for x in in_order(work, ["a", "bad", "c"], threads=2):
            out.append(x)
    assert out == ["a"]  # the items before the failing one were handed out first


def test_progress_is_the_mean_over_the_axes():
    seen = []
    meter = AxisProgress(lambda stage, f: seen.append((stage, f)), ["x", "y"])
    meter.of(0)("σ search (t)", 0.5)
    meter.of(1)("denoising", 0.1)
    meter.of(0)("evaluating", 1.0)
    assert seen == [("σ search (t) [x]", 0.25), ("denoising [y]", 0.3), ("evaluating [x]", 0.55)]
    AxisProgress(None, ["x"]).of(0)("denoising", 0.5)  # no callback: nothing to do


def test_a_fit_on_threads_is_the_fit_one_axis_after_the_other(monkeypatch):
    # Same choices, evaluation and artifact bytes, whatever the number of threads.
    runs = simulate_runs(4, seed=5, n_samples=600, axes=("x", "y", "z"), A_jitter=0.2)
    monkeypatch.setattr(parallel, "MIN_PARALLEL_SAMPLES", 0)  # threads for a fit this small
    out = {}
    for threads in (1, 2):
        monkeypatch.setattr(parallel, "THREADS", threads)
        model = DriftModel(anchor_s=30.0, axes=["x", "y", "z"])
        metrics = fit_and_evaluate(model, runs)
        out[threads] = (json.dumps(metrics), model.to_bytes())
    assert out[1] == out[2]


def test_threads_only_for_fits_long_enough_to_gain(monkeypatch):
    monkeypatch.setattr(parallel, "THREADS", 2)
    assert parallel.threads_for(parallel.MIN_PARALLEL_SAMPLES - 1) == 1  # GIL-bound: 1
    assert parallel.threads_for(parallel.MIN_PARALLEL_SAMPLES) == 2
    assert parallel.threads_for(parallel.MAX_PARALLEL_SAMPLES) == 2
    assert parallel.threads_for(parallel.MAX_PARALLEL_SAMPLES + 1) == 1  # memory: 1
