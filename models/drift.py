"""The per-device drift model (docs/method.md §7).

`Run` is one static recording in mg. `DriftModel` fits, per axis, the candidate that
`models.selection` chooses from the device's runs (or the one a request names) on the BM
wavelet-packet-denoised drift of the training runs, and subtracts its shape, and for an
anchored axis the offset of `models.folds`' rule.
"""

from __future__ import annotations

import hashlib
import inspect
import io
import json
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pywt

from models import params as training_params
from models.candidates import CANDIDATES, method_candidate
from models.folds import own_offset, sample_offsets
from models.jsonable import jsonable
from models.parallel import AxisProgress, in_order, threads_for
from models.selection import AxisEngine, Choice, SelectionConfig
from models.shapes import (
    Evaluator,
    FittedShape,
    ListEvaluator,
    from_state,
)
from models.uncertainty import ErrorModel, StreamSigma
from models.wavelet import wp_denoise

AXES = training_params.AXES
FEATURES = training_params.FEATURES
METHODS = training_params.METHODS

#: How an anchored axis takes a device's own offset from its window (`models.folds`):
#: "window_mean", the mean drift there (a shape of time, learnt relative to it);
#: "after_shape", what the shape leaves there (a shape of temperature).
OFFSET_RULES = ("after_shape", "window_mean")


@dataclass(frozen=True)
class Run:
    """One recording of a device lying still with a known input, in mg.

    t_s: seconds since the device's power-on, one per sample, strictly increasing.
    axes: axis name ("x", "y", "z") -> measured values in mg, same length as t_s.
    reference_mg: the true input per axis in mg (missing axes mean 0).
    temperature_c: one temperature per sample (°C), or None.
    run_id: an identifier kept for lineage (the service's run id), or None.
    """

    t_s: np.ndarray
    axes: Mapping[str, np.ndarray]
    reference_mg: Mapping[str, float] = field(default_factory=dict)
    temperature_c: np.ndarray | None = None
    run_id: str | None = None

    def drift(self, axis: str) -> np.ndarray:
        """measured − reference for `axis`, in mg."""
        return np.asarray(self.axes[axis], dtype=np.float64) - float(
            self.reference_mg.get(axis, 0.0)
        )

    @property
    def n_samples(self) -> int:
        return int(len(self.t_s))

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])


#: `evaluate(axis, engine)` of `DriftModel.fit`: returns the choice to serve instead of the
#: engine's, or None.
Evaluate = Callable[[str, AxisEngine], Choice | None]


class DriftModel:
    """Per-device zero-drift model: one chosen candidate per axis (`models.selection`).

    Parameters are stored unchanged and validated in `fit` (scikit-learn style;
    `models.params` holds their defaults and rules):

    method
        "auto" (default): per axis, the candidate that generalises best across the runs
        (one-standard-error rule over nested leave-one-run-out errors, on a ladder of
        nested candidates, `models.candidates`). "paper": a GRNN on `features`;
        "constant": the training runs' mean offset; "cubic": the polynomial of degree 3 in
        temperature; "offset": offset-only anchoring; "identity": no compensation.
        Anchored variants with `anchor_s`.
    wavelet, level, alpha, mode, best_basis, threshold
        The denoiser applied to each training run's drift (`models.wavelet.wp_denoise`).
    sigma
        GRNN spread in scaled units (1 s, 1 °C), or "auto": one-standard-error selection
        by leave-one-run-out (contiguous blocks in time with a single run), §6.
    features
        For method "paper": a non-empty subset of ("t", "temperature"), the GRNN's inputs.
    anchor_s
        None, or W > 0, shorter than every training run: anchored candidates take each
        run's offset from its first W seconds (turn-on anchoring, §7); compensation then
        takes the device's own offset from the first W seconds of a stream or body when it
        is given `anchor_s`.
    axes
        Axes to model; None: every axis that all training runs carry.
    denoise
        False trains on the raw drift (the evaluation's "GRNN only" row).
    min_temperature_span_c
        Temperature candidates need the runs to span at least this much (°C).

    Fitted attributes (trailing underscore), per axis unless said:
    axes_, choice_ (candidate name), shape_ ("none" | "constant" | "polynomial" | "grnn"),
    shapes_ {axis: `models.shapes.FittedShape`}, anchored_, axis_features_, features_ (all
    axes' inputs), has_temperature_ (compensation needs temperature), sigma_ (float, list
    per feature, or None), selection_ (the evidence of the choice), cv_curve_ (the σ search
    of a GRNN on one feature: {"sigma": [...], "rms_mg": [...]}), threshold_ (frozen for
    streams), noise_sigma_, reference_mg_ (training input, mean over runs),
    anchor_offset_mg_ (training runs' mean turn-on offset; 0 when not anchored),
    offset_rule_ (`OFFSET_RULES`), level_ (wavelet level used), notes_, training_runs_,
    t_range_ (min, max of training times).
    """

    def __init__(
        self,
        method: str = "auto",
        wavelet: str = "sym6",
        level: int = 6,
        alpha: float = 2.0,
        mode: str = "soft",
        best_basis: str | None = "shannon",
        threshold: str = "bm",
        sigma: float | str = "auto",
        features: Sequence[str] = ("t",),
        anchor_s: float | None = None,
        axes: Sequence[str] | None = None,
        denoise: bool = True,
        min_temperature_span_c: float = training_params.MIN_TEMPERATURE_SPAN_C,
    ) -> None:
        self.method = method
        self.wavelet = wavelet
        self.level = level
        self.alpha = alpha
        self.mode = mode
        self.best_basis = best_basis
        self.threshold = threshold
        self.sigma = sigma
        self.features = features
        self.anchor_s = anchor_s
        self.axes = axes
        self.denoise = denoise
        self.min_temperature_span_c = min_temperature_span_c

    # ------------------------------------------------------------------ fit

    def selection_config(self) -> SelectionConfig:
        """How the candidates are trained and chosen (validates the parameters)."""
        p = training_params.check(self.get_params())
        named = None
        if p["method"] != "auto":
            named = method_candidate(p["method"], p["features"], p["anchor_s"] is not None)
        return SelectionConfig(
            denoiser=self._denoiser_params(),
            denoise=bool(self.denoise),
            sigma=p["sigma"],
            anchor_s=p["anchor_s"],
            candidate=named,
            min_temperature_span_c=float(self.min_temperature_span_c),
        )

    def fit(
        self,
        runs: Sequence[Run],
        validation_run: Run | None = None,
        evaluate: Evaluate | None = None,
        progress: Callable[[str, float], None] | None = None,
    ) -> DriftModel:
        """Fit each axis's candidate on the (denoised) drift of `runs`; returns self.

        Each axis's `models.selection.AxisEngine` denoises, searches and chooses once.
        With `evaluate`, the engine also chooses inside every leave-one-run-out fold
        (nested, and scores `validation_run`, never trained on) and is handed to
        `evaluate(axis, engine)` before the axis is fitted (it may return the choice to
        serve instead: `models.evaluation` serves identity where the choice's own
        evaluation shows it worse than raw), in axis order
        (`models.evaluation.fit_and_evaluate`). The engines are built on threads
        (`models.parallel.threads_for`).
        progress: called with (stage, fraction of the whole fit).
        """
        runs = list(runs)
        if not runs:
            raise ValueError("fit needs at least one training run")
        config = self.selection_config()
        named = CANDIDATES[config.candidate] if config.candidate else None
        for i, run in enumerate(runs):
            _check_run(run, i, need_temperature=named is not None and named.uses_temperature)
        used = runs + ([validation_run] if validation_run is not None else [])
        training_params.check_anchor(config.anchor_s, [r.duration_s for r in used])
        axes = self._resolve_axes(runs)

        self.axes_ = axes
        self.training_runs_ = [run.run_id for run in runs]
        t_all = np.concatenate([np.asarray(r.t_s, dtype=np.float64) for r in runs])
        self.t_range_ = (float(t_all.min()), float(t_all.max()))
        self.notes_ = []
        for name in ("choice_", "shape_", "shapes_", "anchored_", "axis_features_", "sigma_"):
            setattr(self, name, {})
        self.error_models_ = {}
        self.selection_, self.cv_curve_ = {}, {}
        self.threshold_, self.noise_sigma_ = {}, {}
        self.reference_mg_, self.anchor_offset_mg_, self.offset_rule_ = {}, {}, {}
        levels: list[int] = []
        nested = evaluate is not None
        meter = AxisProgress(progress, axes)

        def build(i: int, axis: str) -> AxisEngine:
            return AxisEngine(runs, axis, config, validation_run, nested, meter.of(i))

        # The engines are built on threads and taken here in axis order (models.parallel);
        # a plain loop, so that no iterator holds the last engine while the next is built.
        n_samples = sum(r.n_samples for r in used)
        for engine in in_order(build, axes, threads_for(n_samples)):
            axis = engine.axis
            choice = engine.choose(None)
            if evaluate is not None:
                choice = evaluate(axis, engine) or choice
            self._fit_axis(axis, runs, engine, choice)
            for j, res in enumerate(engine.denoised[: len(runs)]):
                if res is not None:
                    levels.append(int(res.level))
                    if res.note:
                        self.notes_.append(f"run {runs[j].run_id or j}, axis {axis}: {res.note}")
            self.notes_.extend(f"axis {axis}: {note}" for note in engine.notes)
            del engine
        self.features_ = [f for f in FEATURES if any(f in v for v in self.axis_features_.values())]
        self.has_temperature_ = "temperature" in self.features_
        self.level_ = int(min(levels)) if levels else int(self.level)
        return self

    def _fit_axis(self, axis: str, runs: Sequence[Run], engine: AxisEngine, choice) -> None:
        candidate = CANDIDATES[choice.name]
        shape, offset = engine.fit(candidate.name)
        self.choice_[axis] = candidate.name
        self.shape_[axis] = shape.kind
        self.shapes_[axis] = shape
        self.anchored_[axis] = candidate.anchored
        self.axis_features_[axis] = list(shape.features)
        self.selection_[axis] = choice.evidence
        self.sigma_[axis] = shape.sigma
        self.anchor_offset_mg_[axis] = offset
        self.offset_rule_[axis] = "after_shape" if candidate.offset_after_shape else "window_mean"
        self.error_models_[axis] = engine.error_model(candidate.name)
        self.reference_mg_[axis] = float(
            np.mean([float(r.reference_mg.get(axis, 0.0)) for r in runs])
        )
        if candidate.shape == "grnn":
            self.cv_curve_[axis] = engine.sigma_curve(candidate.name, None)
        done = [res for res in engine.denoised[: len(runs)] if res is not None]
        if done:
            # Streams reuse one threshold per axis (§8): the median over training runs.
            thresholds = [np.asarray(res.threshold, dtype=np.float64) for res in done]
            median = np.median(np.stack(_pad_levels(thresholds)), axis=0)
            self.threshold_[axis] = median.tolist() if median.ndim else float(median)
            self.noise_sigma_[axis] = float(np.median([float(res.sigma) for res in done]))
        else:
            self.threshold_[axis] = 0.0
            self.noise_sigma_[axis] = 0.0

    def _resolve_axes(self, runs: Sequence[Run]) -> list[str]:
        common = set(runs[0].axes)
        for run in runs[1:]:
            common &= set(run.axes)
        if self.axes is None:
            axes = [a for a in AXES if a in common]
            if not axes:
                raise ValueError("the training runs share no axis")
            return axes
        axes = list(self.axes)
        unknown = [a for a in axes if a not in AXES]
        if unknown or not axes or len(set(axes)) != len(axes):
            raise ValueError(f"axes must be distinct names among {list(AXES)}, got {axes}")
        missing = [a for a in axes if a not in common]
        if missing:
            raise ValueError(f"axis {missing[0]!r} is missing from at least one training run")
        return axes

    # ------------------------------------------------------------ predict

    def _check_fitted(self) -> None:
        if not hasattr(self, "choice_"):
            raise ValueError("this DriftModel is not fitted yet: call fit(runs) first")

    def _shape(self, axis: str) -> FittedShape:
        self._check_fitted()
        if axis not in self.shapes_:
            raise ValueError(f"the model has no axis {axis!r}; it has {self.axes_}")
        return self.shapes_[axis]

    def drift_shape(self, axis: str, t_s, temperature_c=None, exact: bool = False) -> np.ndarray:
        """The shape s (mg) of an axis: what it subtracts besides an anchored axis's
        offset (0 for identity and offset-only). Elementwise, so a stream cut into frames
        gets bit-identical values to the batch.

        A GRNN on time alone is evaluated by its tabulated fast predictor (within 1e-6 mg
        of the exact sum); `exact=True` computes the GRNN sum itself.
        """
        shape = self._shape(axis)
        t = np.asarray(t_s, dtype=np.float64)
        self._need_temperature(shape, temperature_c)
        return shape.exact(t, temperature_c) if exact else shape.predict(t, temperature_c)

    def shape_function(self, axis: str, exact: bool = False, increasing: bool = False) -> Evaluator:
        """`drift_shape` of one axis as a function of (t, temperature_c), resolved once: a
        stream calls it per frame. `increasing=True`: the caller passes finite, strictly
        increasing float64 times (a validated stream frame), so a table reads the range
        from the two ends."""
        shape = self._shape(axis)
        evaluate = shape.exact if exact else shape.evaluator(increasing)
        if not shape.uses_temperature:
            return evaluate

        def with_temperature(t: np.ndarray, temperature_c=None) -> np.ndarray:
            self._need_temperature(shape, temperature_c)
            return evaluate(t, temperature_c)

        return with_temperature

    @staticmethod
    def _need_temperature(shape: FittedShape, temperature_c) -> None:
        if shape.uses_temperature and temperature_c is None:
            raise ValueError("this model uses temperature: give temperature_c")

    def shape_list_function(self, axis: str) -> ListEvaluator | None:
        """`shape_function(axis, increasing=True)` for a stream's small frame of Python
        floats, with the same bits (`FittedShape.list_evaluator`); None when the axis's
        shape has no such path."""
        return self._shape(axis).list_evaluator()

    def prepare(self) -> DriftModel:
        """Build the per-axis streaming tables now (they are otherwise built on first use,
        which can take a second for a long, flat model); returns self."""
        self._check_fitted()
        for shape in self.shapes_.values():
            shape.prepare()
        return self

    def predict_drift(self, axis: str, t_s, temperature_c=None) -> np.ndarray:
        """The modelled drift (mg) of `axis` at `t_s`: its shape plus the training runs'
        mean turn-on offset."""
        return self.drift_shape(axis, t_s, temperature_c) + self.anchor_offset_mg_[axis]

    def compensate(
        self,
        t_s,
        axes: Mapping[str, np.ndarray],
        temperature_c=None,
        anchor_s: float | None = None,
        denoise: str = "off",
        exact: bool = False,
    ) -> dict[str, np.ndarray]:
        """Compensated samples (mg) per axis: x − s(t[, T]) − offset, optionally denoised
        ("batch").

        With `anchor_s`, the body's first `anchor_s` seconds (t − t[0] < anchor_s) are
        declared static at the training input: on an anchored axis they are compensated
        with the training runs' mean offset, and every later sample with the device's own
        offset measured there (`device_offset`). An axis that is not anchored has no offset
        to take from it. A stream gives the same numbers (with the default `exact=False`;
        see `drift_shape`).
        """
        self._check_fitted()
        t = _check_times(t_s)
        temperature = _check_temperature(temperature_c, len(t), self.has_temperature_)
        if denoise not in ("off", "batch"):
            raise ValueError(f"denoise must be 'off' or 'batch', got {denoise!r}")
        if anchor_s is not None and not (np.isfinite(anchor_s) and anchor_s > 0):
            raise ValueError(f"anchor_s must be a positive number of seconds, got {anchor_s!r}")
        window = _anchor_window(t, anchor_s) if anchor_s is not None else None
        out: dict[str, np.ndarray] = {}
        for axis, values in axes.items():
            x = _check_values(axis, values, len(t))
            shape = self.drift_shape(axis, t, temperature, exact=exact)
            offsets = self.offsets(axis, x, shape, window)
            signal = self.denoise_window(axis, x) if denoise == "batch" else x
            out[axis] = signal - shape - offsets
        return out

    def uncertainty(
        self,
        axis: str,
        t_s,
        temperature_c=None,
        anchor_s: float | None = None,
        first_t_s: float | None = None,
    ) -> np.ndarray:
        """The predicted 1-σ (mg) of the slow error each compensated sample of `axis` still
        holds (the error of its 60 s mean, `models.uncertainty`), at samples `t_s` of one
        body or stream; `anchor_s` as given to `compensate`, its window starting at
        `first_t_s` (default: `t_s[0]`; a stream's frames give the stream's first sample).
        Elementwise in the samples, so frames and batch agree bit for bit. ValueError for
        a version with no error model (trained before there was one)."""
        t = np.asarray(t_s, dtype=np.float64)
        first = float(t[0]) if first_t_s is None else float(first_t_s)
        return self.uncertainty_function(axis, anchor_s, first)(t, temperature_c)

    def uncertainty_function(
        self, axis: str, anchor_s: float | None, first_t_s: float
    ) -> Callable[..., np.ndarray]:
        """`uncertainty` of `axis` resolved once for a stream (with `anchor_s`, from its
        first sample `first_t_s`): f(t, temperature_c=None, out=None), `out` where to write
        it (a column of the stream's rows)."""
        self._check_fitted()
        model = self.error_models_.get(axis)
        if model is None:
            raise ValueError(
                f"axis {axis!r} of this version has no error model: train a new version"
            )
        t0 = first_t_s if anchor_s is not None and self.anchored_[axis] else None
        reads_temperature = self._shape(axis).uses_temperature
        sigma = model.sigma

        def evaluate(t: np.ndarray, temperature_c=None, out: np.ndarray | None = None):
            temp = temperature_c if reads_temperature else None
            return sigma(t, temp, t0=t0, first=first_t_s, out=out)

        return evaluate

    def uncertainty_tables(
        self, axes: Sequence[str], anchor_s: float | None, first_t_s: float
    ) -> list[tuple[list[int], StreamSigma]]:
        """`uncertainty` for one stream's frames, with `anchor_s`, whose first sample is
        `first_t_s`, of the axes among `axes` whose model reads no temperature: (their
        positions in `axes`, one `StreamSigma` for them) for each group of axes whose τ
        counts from the same origin (the same bits, read from one table of their seconds).
        The other axes' σ is per sample (`uncertainty_function`)."""
        self._check_fitted()
        first = float(first_t_s)
        t0 = first if anchor_s is not None else None  # the window's start (anchored axes')
        groups: dict[bool, list[int]] = {}  # anchored or not: τ from the window or power-on
        for k, axis in enumerate(axes):
            model = self.error_models_.get(axis)
            if model is None or self._shape(axis).uses_temperature:
                continue
            groups.setdefault(model.anchored, []).append(k)
        return [
            (ks, StreamSigma([self.error_models_[axes[k]] for k in ks], t0, first))
            for ks in groups.values()
        ]

    @property
    def has_error_model_(self) -> bool:
        """True when every axis has an error model (versions trained before it have none)."""
        return bool(self.error_models_) and all(
            self.error_models_.get(a) is not None for a in self.axes_
        )

    def offsets(self, axis, x, shape, window) -> np.ndarray | float:
        """The offset subtracted from each sample besides the shape (see `compensate`):
        the device's own, measured in the anchor `window`, after it."""
        own = None
        if window is not None and window.any() and self.anchored_[axis]:
            own = self.device_offset(axis, x[window], shape[window])
        return self.sample_offsets(axis, window, own)

    def sample_offsets(
        self, axis: str, inside: np.ndarray | None, own: float | None
    ) -> np.ndarray | float:
        """The one offset rule, of the batch and of a stream (`models.folds`): the training
        runs' mean turn-on offset inside the anchor window (`inside`, per sample) and
        wherever the device's own (`own`) is not known; the device's own after it."""
        return sample_offsets(inside, self.anchor_offset_mg_[axis], own)

    def device_offset(self, axis: str, x_window: np.ndarray, shape_window: np.ndarray) -> float:
        """A device's own turn-on offset from its static anchor window, as each training
        run's was taken (`models.folds.own_offset`)."""
        drift = x_window - self.reference_mg_[axis]
        return own_offset(drift, shape_window, self.offset_rule_[axis] == "after_shape")

    def denoise_window(self, axis: str, x: np.ndarray) -> np.ndarray:
        """BM wavelet-packet denoise `x` with the threshold frozen at training (§8).

        Windows shorter than one filter cannot be denoised and are returned unchanged.
        """
        x = np.asarray(x, dtype=np.float64)
        if not self.denoise or len(x) < _filter_length(self.wavelet):
            return x
        threshold = self.threshold_[axis]
        if isinstance(threshold, list):
            threshold = np.asarray(threshold, dtype=np.float64)
        return wp_denoise(x, **self._denoiser_params(), threshold_value=threshold).signal

    def _denoiser_params(self) -> dict:
        """The parameters of `wp_denoise` that this model was configured with."""
        return {
            "wavelet": self.wavelet,
            "level": self.level,
            "alpha": self.alpha,
            "mode": self.mode,
            "best_basis": self.best_basis,
            "threshold": self.threshold,
        }

    def extrapolating(self, axis: str, t_s, temperature_c=None) -> np.ndarray:
        """True where a query lies outside the training range of the axis's inputs (a
        GRNN tends to the nearest patterns' value there, a polynomial is held at its
        ends)."""
        return self._shape(axis).extrapolating(np.asarray(t_s, dtype=np.float64), temperature_c)

    # ----------------------------------------------------------- artifact

    def get_params(self) -> dict:
        """The constructor's parameters, as given (read from its signature, as
        scikit-learn's estimators do)."""
        names = inspect.signature(type(self).__init__).parameters
        return {name: getattr(self, name) for name in names if name != "self"}

    def summary(self) -> dict:
        """JSON-serialisable parameters as used, the choice and σ per axis included."""
        self._check_fitted()
        params = jsonable(self.get_params())
        params["axes"] = list(self.axes_)
        return {
            "params": params,
            "level_used": self.level_,
            "choice_per_axis": dict(self.choice_),
            "features_per_axis": {a: list(f) for a, f in self.axis_features_.items()},
            "anchored_per_axis": dict(self.anchored_),
            "sigma_per_axis": dict(self.sigma_),
            "shape_per_axis": {a: s.summary() for a, s in self.shapes_.items()},
            "threshold_per_axis": dict(self.threshold_),
            "noise_sigma_per_axis": dict(self.noise_sigma_),
            "reference_mg": dict(self.reference_mg_),
            "anchor_offset_mg": dict(self.anchor_offset_mg_),
            "uncertainty_per_axis": {
                a: None if m is None else m.to_state() for a, m in self.error_models_.items()
            },
            "t_range_s": list(self.t_range_),
            "notes": list(self.notes_),
        }

    _HEADER_FIELDS = (
        "axes_",
        "choice_",
        "shape_",
        "anchored_",
        "axis_features_",
        "features_",
        "has_temperature_",
        "level_",
        "notes_",
        "sigma_",
        "selection_",
        "threshold_",
        "noise_sigma_",
        "reference_mg_",
        "anchor_offset_mg_",
        "offset_rule_",
        "cv_curve_",
        "training_runs_",
    )

    def to_bytes(self) -> bytes:
        """The artifact: an npz of arrays plus a JSON header (schema version, a sha256 of the
        arrays); loaded with allow_pickle=False, so it never runs code."""
        self._check_fitted()
        arrays: dict[str, np.ndarray] = {}
        shapes: dict[str, dict] = {}
        for axis, shape in self.shapes_.items():
            state, shape_arrays = shape.to_state()
            shapes[axis] = state
            arrays.update({f"{axis}.{name}": value for name, value in shape_arrays.items()})
        fitted = {name: jsonable(getattr(self, name)) for name in self._HEADER_FIELDS}
        fitted["t_range_"] = list(self.t_range_)
        fitted["error_models_"] = {
            a: None if m is None else m.to_state() for a, m in self.error_models_.items()
        }
        header = {
            "schema": ARTIFACT_SCHEMA,
            "schema_version": ARTIFACT_SCHEMA_VERSION,
            "params": jsonable(self.get_params()),
            "fitted": fitted,
            "shapes": shapes,
            "arrays_sha256": _arrays_digest(arrays),
        }
        buffer = io.BytesIO()
        header_bytes = json.dumps(header, sort_keys=True, allow_nan=False).encode()
        np.savez_compressed(buffer, header=np.frombuffer(header_bytes, dtype=np.uint8), **arrays)
        return buffer.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> DriftModel:
        """Load an artifact written by `to_bytes` (this schema version or an earlier one);
        checks its schema and array digest."""
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as npz:
                header = json.loads(npz["header"].tobytes().decode())
                arrays = {name: npz[name] for name in npz.files if name != "header"}
        except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
            raise ValueError(f"not a drift-model artifact: {exc}") from exc
        if header.get("schema") != ARTIFACT_SCHEMA:
            raise ValueError(f"not a drift-model artifact (schema {header.get('schema')!r})")
        version = header.get("schema_version")
        if version not in (1, 2, ARTIFACT_SCHEMA_VERSION):
            raise ValueError(
                f"artifact schema version {version} is not supported "
                f"(this build reads 1 to {ARTIFACT_SCHEMA_VERSION})"
            )
        if _arrays_digest(arrays) != header["arrays_sha256"]:
            raise ValueError("artifact arrays do not match their sha256: the artifact is corrupt")
        if version == 1:
            header = _upgrade_v1(header)
        if version in (1, 2):
            header = _upgrade_v2(header)
        model = cls(**header["params"])
        fitted = dict(header["fitted"])
        states = fitted.pop("error_models_", {})  # none before the third schema
        for name, value in fitted.items():
            setattr(model, name, value)
        model.t_range_ = tuple(model.t_range_)
        model.error_models_ = {
            a: None if state is None else ErrorModel.from_state(state)
            for a, state in states.items()
        }
        model.shapes_ = {}
        for axis, state in header["shapes"].items():
            prefix = f"{axis}."
            own = {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}
            model.shapes_[axis] = from_state(state, own)
        return model


ARTIFACT_SCHEMA = "driftcomp.drift-model"
ARTIFACT_SCHEMA_VERSION = 3


def _upgrade_v1(header: dict) -> dict:
    """A first-schema artifact (one GRNN per axis, the paper's method) in this schema."""
    params = {**header["params"], "method": "paper"}
    fitted = dict(header["fitted"])
    anchored = params.get("anchor_s") is not None
    features = list(fitted["features_"])
    name = method_candidate("paper", features, anchored)
    axes = fitted["axes_"]
    fitted.update(
        choice_={a: name for a in axes},
        shape_={a: "grnn" for a in axes},
        anchored_={a: anchored for a in axes},
        axis_features_={a: features for a in axes},
        selection_={
            a: {"chosen": name, "reason": "the paper's method (first schema)"} for a in axes
        },
        cubic_={},
    )
    # its σ curve held the mean of the folds' MSE: shown as its root
    fitted["cv_curve_"] = {
        a: {"sigma": c.get("sigma", []), "rms_mg": [float(np.sqrt(e)) for e in c.get("mse", [])]}
        for a, c in fitted.get("cv_curve_", {}).items()
    }
    grnn = {
        axis: {**state, "params": {k: v for k, v in state["params"].items() if k != "refine"}}
        for axis, state in header["grnn"].items()
    }
    return {**header, "params": params, "fitted": fitted, "grnn": grnn}


def _upgrade_v2(header: dict) -> dict:
    """A second-schema artifact (a GRNN per axis as `grnn`, cubics as `fitted.cubic_`) in
    this schema: each axis's shape by its kind, and the offset rule it was trained with (a
    GRNN on time took a device's own offset as its window's mean drift)."""
    fitted = dict(header["fitted"])
    cubics = fitted.pop("cubic_", {})
    shapes: dict[str, dict] = {}
    rules: dict[str, str] = {}
    for axis in fitted["axes_"]:
        kind = fitted["shape_"][axis]
        if kind == "grnn":
            state = header["grnn"][axis]
            shapes[axis] = {
                "kind": "grnn",
                "features": list(fitted["axis_features_"][axis]),
                "params": state["params"],
                "fitted": state["fitted"],
            }
        elif kind == "cubic":
            shapes[axis] = {"kind": "polynomial", **cubics[axis]}
        else:
            shapes[axis] = {"kind": "none"}
        rules[axis] = "window_mean" if kind in ("grnn", "none") else "after_shape"
    fitted["shape_"] = {axis: state["kind"] for axis, state in shapes.items()}
    fitted["offset_rule_"] = rules
    out = {k: v for k, v in header.items() if k != "grnn"}
    return {**out, "fitted": fitted, "shapes": shapes}


def _arrays_digest(arrays: Mapping[str, np.ndarray]) -> str:
    digest = hashlib.sha256()
    for name in sorted(arrays):
        value = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}:{value.dtype.str}:{value.shape}".encode())
        digest.update(value.tobytes())
    return digest.hexdigest()


def _pad_levels(thresholds: list[np.ndarray]) -> list[np.ndarray]:
    """Per-level thresholds of runs whose level was reduced have fewer entries: pad with
    the run's coarsest value so the median over runs is defined for every level."""
    if thresholds[0].ndim == 0:
        return thresholds
    width = max(len(t) for t in thresholds)
    return [np.pad(t, (0, width - len(t)), mode="edge") for t in thresholds]


def _filter_length(wavelet: str) -> int:
    return pywt.Wavelet(wavelet).dec_len


def _anchor_window(t_s, anchor_s: float) -> np.ndarray:
    """Samples within the first `anchor_s` seconds of a run or body."""
    t = np.asarray(t_s, dtype=np.float64)
    return (t - t[0]) < anchor_s


def _check_times(t_s) -> np.ndarray:
    t = np.asarray(t_s, dtype=np.float64)
    if t.ndim != 1 or len(t) == 0:
        raise ValueError("t_s must be a non-empty 1-D sequence of seconds since power-on")
    if not np.all(np.isfinite(t)):
        raise ValueError("t_s contains NaN or infinite values")
    if len(t) > 1 and not np.all(np.diff(t) > 0):
        raise ValueError("t_s must be strictly increasing")
    return t


def _check_values(axis: str, values, n: int) -> np.ndarray:
    x = np.asarray(values, dtype=np.float64)
    if x.ndim != 1 or len(x) != n:
        raise ValueError(f"axis {axis!r} has {x.size} values for {n} timestamps")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"axis {axis!r} contains NaN or infinite values")
    return x


def _check_temperature(temperature_c, n: int, required: bool) -> np.ndarray | None:
    if temperature_c is None:
        if required:
            raise ValueError("this model uses temperature: give temperature_c")
        return None
    temp = np.asarray(temperature_c, dtype=np.float64)
    if temp.ndim == 0:
        temp = np.full(n, float(temp))
    if temp.ndim != 1 or len(temp) != n:
        raise ValueError(f"temperature_c has {temp.size} values for {n} timestamps")
    if not np.all(np.isfinite(temp)):
        raise ValueError("temperature_c contains NaN or infinite values")
    return temp


def _check_run(run: Run, index: int, need_temperature: bool) -> None:
    name = run.run_id or f"#{index}"
    try:
        t = _check_times(run.t_s)
        if not run.axes:
            raise ValueError("it has no axis")
        for axis, values in run.axes.items():
            if axis not in AXES:
                raise ValueError(f"unknown axis {axis!r}; axes are {list(AXES)}")
            _check_values(axis, values, len(t))
        for axis, ref in run.reference_mg.items():
            if not np.isfinite(ref):
                raise ValueError(f"reference of axis {axis!r} is not finite")
        if need_temperature and run.temperature_c is None:
            raise ValueError("the features include temperature but the run carries none")
        if run.temperature_c is not None:
            _check_temperature(run.temperature_c, len(t), required=False)
    except ValueError as exc:
        raise ValueError(f"training run {name}: {exc}") from exc
