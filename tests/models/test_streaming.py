"""StreamCompensator: streamed output against batch output, lag/causal windows, validation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from models.drift import DriftModel
from models.simulate import simulate_runs
from models.streaming import MIN_LAG, StreamCompensator
from models.wavelet import wp_denoise


@pytest.fixture(scope="module")
def runs():
    return simulate_runs(n_runs=4, seed=7, n_samples=3000, axes=("x", "y"))


@pytest.fixture(scope="module")
def model(runs):
    # anchored: a stream with anchor_s takes its own offset, one without the training mean
    return DriftModel(method="paper", sigma=120.0, anchor_s=45.0).fit(runs[:3])


def _frames(n, rng, max_frame=300):
    """Random frame boundaries covering 0..n, including empty and one-sample frames."""
    cuts, pos = [], 0
    while pos < n:
        size = int(rng.choice([0, 1, rng.integers(2, max_frame)]))
        cuts.append((pos, min(n, pos + size)))
        pos += size
    return cuts


def _stream(sc, run, cuts, temperature=False):
    t_out, x_out = [], {a: [] for a in sc.axes}
    for a, b in cuts:
        temp = run.temperature_c[a:b] if temperature else None
        out = sc.push(run.t_s[a:b], {ax: run.axes[ax][a:b] for ax in sc.axes}, temp)
        t_out.append(out.t_s)
        for ax in sc.axes:
            x_out[ax].append(out.axes[ax])
    out = sc.flush()
    t_out.append(out.t_s)
    for ax in sc.axes:
        x_out[ax].append(out.axes[ax])
    return np.concatenate(t_out), {ax: np.concatenate(v) for ax, v in x_out.items()}


CANDIDATE_PARAMS = {
    "identity": {"method": "identity"},
    "offset_only_anchor": {"method": "offset", "anchor_s": 45.0},
    "paper": {"method": "paper"},
    "anchored": {"method": "paper", "anchor_s": 45.0},
    "cubic_temperature": {"method": "cubic"},
    "anchored_cubic_temperature": {"method": "cubic", "anchor_s": 45.0},
    "temperature_only": {"method": "paper", "features": ["temperature"]},
    "temperature": {"method": "paper", "features": ["t", "temperature"]},
}


@pytest.mark.parametrize("name", list(CANDIDATE_PARAMS))
def test_every_candidate_streams_the_batch_bits(runs, name):
    model = DriftModel(**CANDIDATE_PARAMS[name]).fit(runs[:3])
    assert model.choice_ == {"x": name, "y": name}
    run = runs[3]
    temp = run.temperature_c if model.has_temperature_ else None
    for anchor_s in (None, 45.0):
        batch = model.compensate(run.t_s, run.axes, temperature_c=temp, anchor_s=anchor_s)
        sc = StreamCompensator(model, denoise="off", anchor_s=anchor_s)
        cuts = _frames(run.n_samples, np.random.default_rng(4))
        t, out = _stream(sc, run, cuts, temperature=temp is not None)
        assert np.array_equal(t, run.t_s)
        for axis in ("x", "y"):
            assert np.array_equal(out[axis], batch[axis])
        # frames as rows [t, x, y, (temperature)], small ones (the predictor's
        # plain-Python calls) and larger ones
        sc = StreamCompensator(model, denoise="off", anchor_s=anchor_s)
        columns = [run.t_s, run.axes["x"], run.axes["y"]] + ([temp] if temp is not None else [])
        rows = np.column_stack(columns)
        got = [
            sc.push_rows(rows[a:b])
            for a, b in _frames(run.n_samples, np.random.default_rng(5), max_frame=24)
        ]
        assert np.array_equal(
            np.concatenate(got), np.column_stack([run.t_s, batch["x"], batch["y"]])
        )


@pytest.mark.parametrize("name", ["offset_only_anchor", "anchored", "temperature"])
@pytest.mark.parametrize("denoise", ["off", "lag"])
def test_streamed_uncertainty_is_the_batch_sigma(runs, name, denoise):
    # σ rides after the compensated axes, whatever the frames; the same bits as the batch
    # σ of the same samples (the stream's first sample starting the anchor window)
    model = DriftModel(**CANDIDATE_PARAMS[name]).fit(runs[:3])
    assert model.has_error_model_
    run = runs[3]
    temp = run.temperature_c if model.has_temperature_ else None
    for anchor_s in (None, 45.0):
        sc = StreamCompensator(model, denoise=denoise, anchor_s=anchor_s, uncertainty=True)
        columns = [run.t_s, run.axes["x"], run.axes["y"]] + ([temp] if temp is not None else [])
        rows = np.column_stack(columns)
        cuts = _frames(run.n_samples, np.random.default_rng(6), max_frame=400)
        got = np.concatenate([sc.push_rows(rows[a:b]) for a, b in cuts] + [sc.flush().rows])
        assert got.shape == (run.n_samples, 5)
        assert np.array_equal(got[:, 0], run.t_s)
        for k, axis in enumerate(("x", "y")):
            sigma = model.uncertainty(axis, run.t_s, temp, anchor_s=anchor_s)
            assert np.array_equal(got[:, 3 + k], sigma)
            assert (sigma > 0).all()
        plain = StreamCompensator(model, denoise=denoise, anchor_s=anchor_s)
        same = np.concatenate([plain.push_rows(rows[a:b]) for a, b in cuts] + [plain.flush().rows])
        assert np.array_equal(got[:, :3], same)  # asking for σ changes no compensated value
        out = sc.flush()
        assert out.uncertainty is not None and out.rows.shape == (0, 5)


def test_uncertainty_needs_an_error_model(model):
    # a version trained before versions had an error model (an artifact of that schema)
    blob = (Path(__file__).parents[1] / "fixtures" / "artifacts-v2" / "paper.npz").read_bytes()
    old = DriftModel.from_bytes(blob)
    assert not old.has_error_model_
    with pytest.raises(ValueError, match="no error model"):
        StreamCompensator(old, uncertainty=True)
    sc = StreamCompensator(model, axes=["x"], uncertainty=True)
    with pytest.raises(ValueError, match="no error model"):
        sc.set_model(old)
    assert StreamCompensator(old).push_rows(np.array([[1.0, 0.0]])).shape == (1, 2)


@pytest.mark.parametrize("anchor_s", [None, 45.0])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_off_mode_equals_batch_exactly(model, runs, anchor_s, seed):
    run = runs[3]
    batch = model.compensate(run.t_s, run.axes, anchor_s=anchor_s)
    sc = StreamCompensator(model, denoise="off", anchor_s=anchor_s)
    t, out = _stream(sc, run, _frames(run.n_samples, np.random.default_rng(seed)))
    assert np.array_equal(t, run.t_s)
    for axis in ("x", "y"):
        assert np.array_equal(out[axis], batch[axis])


@pytest.mark.parametrize("anchor_s", [None, 45.0])
@pytest.mark.parametrize("offset_s", [0.0, 5e4, 1e9])  # in the table, its tail, far past
def test_push_rows_equals_batch_exactly(model, runs, anchor_s, offset_s):
    # Frames as one array of rows [t, x, y] (the service's binary frames viewed in place),
    # of up to 24 rows: the predictor's plain-Python calls and its array calls; the
    # batch's bits either way.
    run = runs[3]
    t_s = run.t_s + offset_s
    batch = model.compensate(t_s, run.axes, anchor_s=anchor_s)
    sc = StreamCompensator(model, denoise="off", anchor_s=anchor_s)
    rows = np.column_stack([t_s, run.axes["x"], run.axes["y"]])
    out = [sc.push_rows(rows[a:b]) for a, b in _frames(run.n_samples, np.random.default_rng(3), 24)]
    assert np.array_equal(np.concatenate(out), np.column_stack([t_s, batch["x"], batch["y"]]))


@pytest.mark.parametrize(
    ("rows", "match"),
    [
        ([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]], "strictly increasing"),
        ([[1.0, 0.0, 0.0], [np.nan, 0.0, 0.0]], "t_s contains NaN"),
        ([[1.0, 0.0, 0.0], [2.0, 0.0, -np.inf]], "axis 'y' contains NaN"),
        ([[1.0, np.inf, 0.0], [2.0, 0.0, 0.0]], "axis 'x' contains NaN"),
        ([[1.0, 0.0], [2.0, 0.0]], "3 columns"),
        (np.empty((2, 3, 1)), "3 columns"),
    ],
)
def test_push_rows_rejects_a_bad_frame_and_keeps_nothing(model, rows, match):
    sc = StreamCompensator(model)
    with pytest.raises(ValueError, match=match):
        sc.push_rows(np.asarray(rows, dtype=np.float64))
    assert sc.push_rows(np.array([[1.0, 0.0, 0.0]]))[0, 0] == 1.0  # nothing was kept


@pytest.mark.filterwarnings("ignore:overflow encountered")
def test_finite_values_whose_sum_overflows_are_accepted(model):
    sc = StreamCompensator(model)
    out = sc.push_rows(np.array([[1.0, 1e308, 1e308], [2.0, 1e308, 1e308]]))
    assert np.isfinite(out).all()


@pytest.mark.parametrize(
    ("t", "values", "match"),
    [
        ([1.0, 1.0], {"x": [0.0, 0.0], "y": [0.0, 0.0]}, "strictly increasing"),
        ([1.0, float("nan")], {"x": [0.0, 0.0], "y": [0.0, 0.0]}, "NaN or infinite"),
        ([1.0, 2.0], {"x": [0.0, float("inf")], "y": [0.0, 0.0]}, "axis 'x' contains NaN"),
        ([1.0, 2.0], {"x": [0.0, 0.0]}, "no values for axis 'y'"),
        ([1.0, 2.0], {"x": [0.0], "y": [0.0, 0.0]}, "axis 'x' has 1 values"),
        ([1.0, 2.0], {"x": [0.0, 0.0], "y": [0.0, 0.0], "z": [0.0, 0.0]}, "axis 'z'"),
        ([[1.0, 2.0]], {"x": [0.0, 0.0], "y": [0.0, 0.0]}, "1-D"),
    ],
)
def test_push_rejects_a_bad_frame_and_keeps_nothing(model, t, values, match):
    sc = StreamCompensator(model)
    with pytest.raises(ValueError, match=match):
        sc.push(t, values)
    assert sc.push([1.0], {"x": [0.0], "y": [0.0]}).t_s.tolist() == [1.0]  # nothing was kept


def test_off_mode_with_a_temperature_model_equals_batch(runs):
    model = DriftModel(method="paper", sigma=30.0, features=["t", "temperature"]).fit(runs[:2])
    run = runs[3]
    batch = model.compensate(run.t_s, run.axes, temperature_c=run.temperature_c, anchor_s=20.0)
    sc = StreamCompensator(model, anchor_s=20.0)
    _, out = _stream(sc, run, _frames(run.n_samples, np.random.default_rng(5)), temperature=True)
    assert np.array_equal(out["x"], batch["x"])


def test_lag_mode_emits_each_sample_once_in_order_after_g_samples(model, runs):
    run = runs[3]
    sc = StreamCompensator(model, denoise="lag")
    assert sc.lag_samples == MIN_LAG
    received = 0
    emitted = 0
    for a in range(0, run.n_samples, 256):
        b = min(a + 256, run.n_samples)
        out = sc.push(run.t_s[a:b], {ax: run.axes[ax][a:b] for ax in sc.axes})
        received = b
        emitted += out.n_samples
        assert emitted == max(0, received - MIN_LAG)
        assert sc.held_samples <= MIN_LAG
    tail = sc.flush()
    assert emitted + tail.n_samples == run.n_samples
    assert sc.held_samples == 0


def test_lag_output_equals_offline_denoise_of_its_window(model, runs):
    run = runs[3]
    sc = StreamCompensator(model, denoise="lag")
    frame = 400
    for a in range(0, 2400, frame):
        sl = slice(a, a + frame)
        out = sc.push(run.t_s[sl], {ax: run.axes[ax][sl] for ax in sc.axes})
        if out.n_samples == 0:
            continue
        t_win, x_win = sc.last_window
        start = int(np.searchsorted(t_win, out.t_s[0]))
        for axis in sc.axes:
            offline = wp_denoise(x_win[axis], threshold_value=model.threshold_[axis]).signal[
                start : start + out.n_samples
            ]
            expected = offline - model.drift_shape(axis, out.t_s) - model.anchor_offset_mg_[axis]
            assert np.array_equal(out.axes[axis], expected)


def test_lag_mode_is_close_to_offline_quality(model, runs):
    run = runs[3]
    _, out = _stream(
        StreamCompensator(model, denoise="lag"), run, [(a, a + 256) for a in range(0, 3000, 256)]
    )
    batch = model.compensate(run.t_s, run.axes, denoise="batch")
    plain = model.compensate(run.t_s, run.axes)
    inner = slice(MIN_LAG, -MIN_LAG)
    # Far from the stream's ends the lag output is near the offline denoise, and far less
    # noisy than the undenoised output.
    assert np.std(out["x"][inner] - batch["x"][inner]) < 0.3 * np.std(plain["x"][inner])


def test_causal_mode_answers_every_sample_at_once_and_equals_its_window(model, runs):
    run = runs[3]
    sc = StreamCompensator(model, denoise="causal", window=1024)
    for a in range(0, 2000, 200):
        sl = slice(a, a + 200)
        out = sc.push(run.t_s[sl], {ax: run.axes[ax][sl] for ax in sc.axes})
        assert out.n_samples == 200
        t_win, x_win = sc.last_window
        assert len(t_win) == min(1024, a + 200)
        offline = wp_denoise(x_win["x"], threshold_value=model.threshold_["x"]).signal[-200:]
        shape = model.drift_shape("x", out.t_s)
        assert np.array_equal(out.axes["x"], offline - shape - model.anchor_offset_mg_["x"])


def test_model_switch_applies_from_the_next_frame(model, runs):
    run = runs[3]
    other = DriftModel(method="paper", sigma=10.0).fit(runs[1:3])
    sc = StreamCompensator(model)
    first = sc.push(run.t_s[:100], {ax: run.axes[ax][:100] for ax in sc.axes})
    sc.set_model(other)
    second = sc.push(run.t_s[100:200], {ax: run.axes[ax][100:200] for ax in sc.axes})
    assert np.array_equal(
        first.axes["x"], model.compensate(run.t_s[:100], {"x": run.axes["x"][:100]})["x"]
    )
    expected = other.compensate(run.t_s[100:200], {"x": run.axes["x"][100:200]})["x"]
    assert np.array_equal(second.axes["x"], expected)


def test_a_stream_that_carries_temperature_switches_either_way(model, runs):
    # declared temperature: rows [t, x, y, temperature] whatever the model, so a switch to
    # and from a temperature model keeps the layout; without it, no temperature model
    run = runs[3]
    thermal = DriftModel(method="paper", sigma=30.0, features=["t", "temperature"]).fit(runs[:2])
    sc = StreamCompensator(model, temperature=True)
    assert sc.n_columns == 4 and sc.temperature

    def rows(a, b):
        columns = [run.t_s[a:b], run.axes["x"][a:b], run.axes["y"][a:b], run.temperature_c[a:b]]
        return np.column_stack(columns)

    def batch(m, a, b):
        temp = run.temperature_c[a:b] if m.has_temperature_ else None
        axes = {ax: run.axes[ax][a:b] for ax in ("x", "y")}
        out = m.compensate(run.t_s[a:b], axes, temperature_c=temp)
        return np.column_stack([run.t_s[a:b], out["x"], out["y"]])

    assert np.array_equal(sc.push_rows(rows(0, 100)), batch(model, 0, 100))
    sc.set_model(thermal)
    assert np.array_equal(sc.push_rows(rows(100, 110)), batch(thermal, 100, 110))
    sc.set_model(model)
    assert np.array_equal(sc.push_rows(rows(110, 300)), batch(model, 110, 300))
    plain = StreamCompensator(model, temperature=False)
    assert plain.n_columns == 3
    with pytest.raises(ValueError, match="uses temperature"):
        plain.set_model(thermal)
    assert plain.model is model  # refused: the stream keeps its model
    with pytest.raises(ValueError, match="uses temperature"):
        StreamCompensator(thermal, temperature=False)
    assert StreamCompensator(thermal).temperature  # None: as the model needs


@pytest.mark.parametrize(
    ("frame", "match"),
    [
        (lambda t, x: (t[::-1], {"x": x, "y": x}), "strictly increasing"),
        (lambda t, x: (t, {"x": x}), "no values for axis 'y'"),
        (lambda t, x: (t, {"x": x, "y": x, "z": x}), "not one of this stream's axes"),
        (lambda t, x: (t, {"x": x[:-1], "y": x}), "values for"),
        (lambda t, x: (t, {"x": np.r_[x[:-1], np.nan], "y": x}), "NaN"),
        (lambda t, x: (np.r_[t[:-1], np.inf], {"x": x, "y": x}), "NaN or infinite"),
    ],
)
def test_invalid_frames_are_value_errors(model, frame, match):
    sc = StreamCompensator(model)
    t, x = np.arange(10.0), np.zeros(10)
    with pytest.raises(ValueError, match=match):
        sc.push(*frame(t, x))


def test_time_must_increase_across_frames(model):
    sc = StreamCompensator(model)
    sc.push([0.0, 1.0], {"x": [0.0, 0.0], "y": [0.0, 0.0]})
    with pytest.raises(ValueError, match="across frames"):
        sc.push([1.0, 2.0], {"x": [0.0, 0.0], "y": [0.0, 0.0]})


def test_bad_stream_options(model):
    with pytest.raises(ValueError, match="denoise"):
        StreamCompensator(model, denoise="fancy")
    with pytest.raises(ValueError, match="at least 694"):
        StreamCompensator(model, denoise="lag", lag=100)
    with pytest.raises(ValueError, match="no axis 'z'"):
        StreamCompensator(model, axes=["z"])


def _by_values_and_rows(by_values, by_rows, rows, size=10) -> int:
    """Push frames of `size` rows through both compensators, push_values first (push_rows
    when it declines), and hold every answer to push_rows's bits; the frames push_values
    took."""
    taken = 0
    for lo in range(0, len(rows), size):
        frame = rows[lo : lo + size]
        expected = by_rows.push_rows(frame)
        assert expected.shape == (len(frame), by_rows._out_columns)
        out = by_values.push_values(frame.ravel().tolist())
        if out is None:
            out = by_values.push_rows(frame).ravel().tolist()
        else:
            taken += 1
        assert out == expected.ravel().tolist()
    return taken


@pytest.mark.parametrize("anchor_s", [None, 45.0])
def test_push_values_gives_the_bits_of_push_rows(model, runs, anchor_s):
    # small frames as Python floats (the service's frames of ten rows): the same answers as
    # push_rows, once the anchor window is behind; before it, and on a bad frame, None with
    # nothing changed, so that push_rows answers (or says what is wrong)
    run = runs[3]
    rows = np.column_stack([run.t_s, run.axes["x"], run.axes["y"]])
    by_values = StreamCompensator(model, anchor_s=anchor_s)
    taken = _by_values_and_rows(by_values, StreamCompensator(model, anchor_s=anchor_s), rows[:1200])
    assert taken >= 1200 // 10 - (5 if anchor_s else 0)  # all but the anchor window's
    last = by_values._last_t
    bad = rows[1200:1210].copy()
    bad[3, 1] = np.nan
    assert by_values.push_values(bad.ravel().tolist()) is None
    assert by_values.push_values(rows[:10].ravel().tolist()) is None  # time goes back
    assert by_values._last_t == last
    lag = StreamCompensator(model, denoise="lag")
    assert lag.push_values(rows[:10].ravel().tolist()) is None  # a window: push_rows


@pytest.mark.parametrize("anchor_s", [None, 45.0])
@pytest.mark.parametrize("offset_s", [0.0, 5e4])  # from power-on; in the random-walk tail
@pytest.mark.parametrize("anchored", [True, False])
def test_push_values_with_uncertainty_gives_the_bits_of_push_rows(
    model, runs, anchor_s, offset_s, anchored
):
    # σ of small frames in plain Python (one value a second of τ), the bits of the array
    # path
    if not anchored:
        model = DriftModel(method="paper", sigma=120.0).fit(runs[:3])
    run = runs[3]
    rows = np.column_stack([run.t_s + offset_s, run.axes["x"], run.axes["y"]])
    by_rows = StreamCompensator(model, anchor_s=anchor_s, uncertainty=True)
    by_values = StreamCompensator(model, anchor_s=anchor_s, uncertainty=True)
    taken = _by_values_and_rows(by_values, by_rows, rows)
    assert model.anchored_["x"] == model.error_models_["x"].anchored == anchored
    # every frame in plain Python but the first (σ counts from the stream's first sample)
    # and the anchor window's, power-on or a day after, anchored or not
    frames = range(0, run.n_samples, 10)
    window = sum(1 for lo in frames if anchor_s and rows[lo, 0] - rows[0, 0] < anchor_s)
    assert taken == len(frames) - max(window, 1)


def _with_axis_of(model: DriftModel, other: DriftModel, axis: str) -> DriftModel:
    """A copy of `model` whose `axis` is `other`'s (its candidate, shape, error model…): a
    version whose axes chose unlike candidates, as selection may leave them."""
    mixed = DriftModel.from_bytes(model.to_bytes())
    for name, value in vars(other).items():
        if name.endswith("_") and isinstance(value, dict) and axis in value:
            getattr(mixed, name)[axis] = value[axis]
    mixed.features_ = sorted(set(model.features_) | set(other.features_))
    mixed.has_temperature_ = "temperature" in mixed.features_
    return mixed


@pytest.mark.parametrize("z_from", ["anchored", "temperature"])
def test_streamed_uncertainty_of_axes_with_unlike_candidates(z_from):
    # σ of axes anchored and not, and of a model of temperature, side by side: the axes
    # whose τ counts from one origin share a table (x and z, not consecutive, when both are
    # anchored), the others have their own; the bits of the batch σ
    runs = simulate_runs(n_runs=4, seed=8, n_samples=2000, axes=("x", "y", "z"))
    anchored = DriftModel(**CANDIDATE_PARAMS["anchored"]).fit(runs[:3])
    mixed = _with_axis_of(anchored, DriftModel(method="paper").fit(runs[:3]), "y")
    if z_from == "temperature":
        mixed = _with_axis_of(mixed, DriftModel(**CANDIDATE_PARAMS[z_from]).fit(runs[:3]), "z")
    assert [mixed.anchored_[a] for a in "xyz"] == [True, False, z_from == "anchored"]
    run = runs[3]
    temp = run.temperature_c if mixed.has_temperature_ else None
    rows = np.column_stack(
        [run.t_s + 5e4, run.axes["x"], run.axes["y"], run.axes["z"]]
        + ([temp] if temp is not None else [])
    )
    for anchor_s in (None, 45.0):
        sc = StreamCompensator(mixed, denoise="off", anchor_s=anchor_s, uncertainty=True)
        cuts = _frames(run.n_samples, np.random.default_rng(9), max_frame=400)
        got = np.concatenate([sc.push_rows(rows[a:b]) for a, b in cuts])
        for k, axis in enumerate("xyz"):
            sigma = mixed.uncertainty(axis, rows[:, 0], temp, anchor_s=anchor_s)
            assert np.array_equal(got[:, 4 + k], sigma)
        batch = mixed.compensate(
            rows[:, 0],
            {a: rows[:, 1 + k] for k, a in enumerate("xyz")},
            temperature_c=temp,
            anchor_s=anchor_s,
        )
        assert np.array_equal(got[:, 1:4], np.column_stack([batch[a] for a in "xyz"]))
        tables = mixed.uncertainty_tables(list("xyz"), anchor_s, float(rows[0, 0]))
        expected = [[0, 2], [1]] if z_from == "anchored" else [[0], [1]]
        assert sorted(ks for ks, _ in tables) == expected
