"""What is left (models.uncertainty): σ(t) of the compensated output's 60 s means, from the
held-out residuals of the served candidate; calibrated on power-ons it never saw."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from models.drift import DriftModel
from models.evaluation import fit_and_evaluate
from models.simulate import DeviceSpec, simulate_runs
from models.uncertainty import (
    AVERAGING_S,
    STEP_BITS,
    ErrorModel,
    Residual,
    StreamSigma,
    block_means,
    fit_error_model,
    step_start,
)

#: A bias that wanders as a random walk of known rate beside offsets that do not repeat.
Q = 0.05  # mg/√s
WANDER = DeviceSpec(b0_mg=0.0, sigma_b0_mg=2.0, warmup_mg=0.0, gm_sigma_mg=0.0,
                    rw_mg_per_sqrt_s=Q, white_mg=0.5, spike_rate=0.0,
                    temp_coeff_mg_per_c=0.0)  # fmt: skip


@pytest.fixture(scope="module")
def wander_model() -> DriftModel:
    runs = simulate_runs(10, seed=3, spec=WANDER, n_samples=2400, with_temperature=False)
    return DriftModel(method="offset", anchor_s=60.0).fit(runs)


def test_block_means_are_whole_blocks_of_60_s():
    t = np.arange(0.0, 200.0, 0.5)
    tau, means = block_means(t, t.copy(), start=10.0)
    assert means.size == 3  # [10, 70), [70, 130), [130, 190); the rest is not whole
    np.testing.assert_allclose(tau, [39.75, 99.75, 159.75])
    np.testing.assert_allclose(means, tau)
    short = block_means(np.arange(30.0), np.ones(30), start=0.0)
    assert short[1].tolist() == [1.0]  # a unit shorter than a block gives its one mean


def test_sigma_grows_as_the_random_walk_does(wander_model):
    """After the anchor the error of a 60 s mean is the walk since the window,
    σ ≈ q·√(τ − W/2): the model follows its √τ growth, within 30 %, and past the longest
    run it goes on growing as a random walk."""
    model = wander_model.error_models_["x"]
    tau = np.array([300.0, 900.0, 1800.0, 2300.0])
    sigma = model.sigma(tau, t0=0.0)
    theory = Q * np.sqrt(tau - 30.0)
    assert np.all(np.abs(sigma / theory - 1.0) < 0.3), sigma / theory
    later = model.sigma(np.array([2300.0, 9000.0, 36000.0]), t0=0.0)
    assert later[0] < later[1] < later[2]
    assert later[2] / later[1] == pytest.approx(2.0, rel=0.3)  # √(4×): a random walk's tail


def test_held_out_power_ons_are_covered(wander_model):
    """Forty power-ons the model never saw: ±2σ holds between 90 and 99 % of their 60 s
    means, batch and stream alike."""
    inside = total = 0
    for run in simulate_runs(40, seed=99, spec=WANDER, n_samples=2400, with_temperature=False):
        out = wander_model.compensate(run.t_s, run.axes, anchor_s=60.0)["x"]
        sigma = wander_model.uncertainty("x", run.t_s, anchor_s=60.0)
        tau, means = block_means(run.t_s, out, start=60.0)
        inside += int(np.sum(np.abs(means) <= 2 * np.interp(tau, run.t_s, sigma)))
        total += means.size
    assert 0.90 <= inside / total <= 0.99, inside / total


def test_the_nested_calibration_of_the_evaluation():
    """Every outer fold's error model comes from its training runs alone and is scored on
    the held-out run: coverage within [0.90, 0.99] and sharpness at most 1.5 on a device
    whose warm-up repeats beside offsets that do not."""
    spec = DeviceSpec(sigma_b0_mg=2.0, rw_mg_per_sqrt_s=0.01, white_mg=0.5, spike_rate=0.0)
    runs = simulate_runs(6, seed=5, spec=spec, n_samples=3000, with_temperature=False)
    metrics = fit_and_evaluate(DriftModel(anchor_s=60.0), runs)
    cal = metrics["axes"]["x"]["calibration"]
    assert cal["n_means"] > 200 and len(cal["folds"]) == 6
    assert 0.90 <= cal["coverage_2sigma"] <= 0.99, cal
    assert cal["sharpness"] <= 1.5, cal


def test_never_below_the_white_noise_floor():
    rng = np.random.default_rng(0)
    residuals = [Residual(np.arange(600.0), rng.normal(0, 1e-6, 600)) for _ in range(4)]
    model = fit_error_model(residuals, anchored=False, floor_mg=0.2)
    assert np.all(model.sigma(np.linspace(1, 1e5, 50)) >= 0.2)
    assert model.sigma(np.array([300.0]))[0] == pytest.approx(0.2)


def test_with_one_run_its_blocks_give_the_error_model():
    run = simulate_runs(1, seed=2, n_samples=3000)[0]
    model = DriftModel().fit([run])
    em = model.error_models_["x"]
    assert em is not None and em.n_means > 10 and not em.anchored
    sigma = model.uncertainty("x", run.t_s)
    assert np.all(np.isfinite(sigma)) and np.all(sigma >= em.floor_mg)


def test_a_temperature_beyond_the_training_range_adds_to_sigma():
    model = ErrorModel(
        anchored=False, tau_s=np.array([100.0]), sigma_mg=np.array([0.5]), tail_q=0.0,
        floor_mg=0.1,
        temperature={"t_min": 10.0, "t_max": 30.0, "slope_low": 0.2, "slope_high": -0.3},
    )  # fmt: skip
    sigma = model.sigma(np.full(3, 100.0), np.array([20.0, 5.0, 40.0]))
    np.testing.assert_allclose(sigma, [0.5, np.hypot(0.5, 1.0), np.hypot(0.5, 3.0)])
    state = model.to_state()
    np.testing.assert_array_equal(ErrorModel.from_state(state).sigma(np.full(3, 100.0)), 0.5)


def test_the_artifact_keeps_the_error_model(wander_model):
    again = DriftModel.from_bytes(wander_model.to_bytes())
    t = np.arange(0.0, 5000.0, 10.0)
    np.testing.assert_array_equal(
        again.uncertainty("x", t, anchor_s=60.0), wander_model.uncertainty("x", t, anchor_s=60.0)
    )
    assert AVERAGING_S == 60.0


@pytest.mark.parametrize("t0", [None, 0.4])
def test_sigma_is_that_of_each_whole_second_however_the_samples_come(wander_model, t0):
    # σ at the second each sample lies in: the same value in a dense body, in a sparse
    # one spread over a day (each sample on its own), alone, and in plain Python
    model = wander_model.error_models_["x"]
    dense = np.arange(0.0, 3000.0, 0.25) + 0.4
    sigma = model.sigma(dense, t0=t0)
    seconds = np.floor(dense - (0.4 if model.anchored else 0.0))
    assert np.array_equal(sigma, model.at_seconds(seconds, model.anchored and t0 is None))
    same_second = np.diff(seconds) == 0
    assert same_second.sum() > 2000 and np.all(np.diff(sigma)[same_second] == 0)
    sparse = np.array([0.9, 700.3, 86400.2, 2e6])
    alone = [model.sigma(np.array([v]), t0=t0, first=0.4)[0] for v in sparse]
    assert model.sigma(sparse, t0=t0, first=0.4).tolist() == alone
    # a stream's frames, in order, from its table of seconds (frames of Python floats and
    # arrays alike), from power-on through the steps of τ, and a day after it
    stream = StreamSigma([model, model], t0, 0.4)  # one table, two columns
    late = np.concatenate([dense, dense + 86400.0])
    whole = model.sigma(late, t0=t0, first=0.4)
    got, lo = [], 0
    # frames within one second, over a few seconds, over many
    for k, size in enumerate(itertools.cycle([37, 3, 1, 12, 300])):
        if lo >= len(late):
            break
        frame = late[lo : lo + size]
        if k % 2:
            flat = [0.0] * (3 * len(frame))  # rows [t, σ, σ]
            stream.put(frame.tolist(), flat, [1, 2], 3)
            first, second = flat[1::3], flat[2::3]
        else:
            rows = np.broadcast_to(stream.at(frame), (len(frame), 2))
            first, second = rows.T.tolist()
        assert first == second
        got += first
        lo += size
    assert got == whole.tolist()
    out = np.zeros((len(dense), 2))
    assert model.sigma(dense, t0=t0, out=out[:, 1]) is not None
    assert np.array_equal(out[:, 1], sigma)


def test_sigma_steps_keep_the_first_bits_of_tau(wander_model):
    # whole seconds below 256 s, then steps of at most 1/128 of τ, exact (a Python
    # integer's bits as reference); σ is that of the step's first second, and moves by
    # under 1 % over a step (this σ grows no faster than τ past the window's first minute)
    seconds = np.concatenate(
        [np.arange(0.0, 3000.0), 2.0 ** np.arange(7, 40), 86400.0 + np.arange(5000.0), [2e6]]
    )
    steps = step_start(seconds)

    def reference(n: int) -> int:
        shift = max(n.bit_length() - STEP_BITS, 0)
        return n >> shift << shift

    assert steps.tolist() == [float(reference(int(n))) for n in seconds]
    assert np.all(steps <= seconds)
    assert np.all(seconds - steps < np.maximum(1.0, seconds / 2 ** (STEP_BITS - 1)))
    assert np.array_equal(step_start(steps), steps)
    assert np.array_equal(seconds[seconds < 256], steps[seconds < 256])
    day = (seconds >= 86400.0) & (seconds < 86400.0 + 5000.0)
    assert set(np.diff(np.unique(steps[day]))) == {512.0}  # a day after power-on
    model = wander_model.error_models_["x"]
    stepped = model.at_seconds(seconds)
    assert np.array_equal(stepped, model.at_seconds(steps))
    exact = np.maximum(model._of_tau(seconds), model.floor_mg)
    after = seconds >= (model.window_s or 0.0) + 60.0
    assert np.all(np.abs(stepped[after] / exact[after] - 1.0) < 0.01)
    # a stream's frame within one step takes one value, broadcast (one axis: a scalar)
    stream = StreamSigma([model], None, 0.4)
    frame = 86400.0 + np.arange(4096) / 100.0
    assert np.shape(stream.at(frame)) == ()
    assert np.shape(StreamSigma([model, model], None, 0.4).at(frame)) == (2,)
