"""The per-device drift model (ALGORITHM.md §7).

`Run` is one static recording in mg; `DriftModel` fits one GRNN per axis on the BM
wavelet-packet-denoised drift of the training runs and subtracts its prediction.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pywt

from models.grnn import GRNN
from models.wavelet import wp_denoise

AXES = ("x", "y", "z")
FEATURES = ("t", "temperature")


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


class DriftModel:
    """Per-device zero-drift model: BM wavelet-packet denoising + one GRNN per axis.

    Parameters are stored unchanged and validated in `fit` (scikit-learn style):

    wavelet, level, alpha, mode, best_basis, threshold
        The denoiser applied to each training run's drift (`models.wavelet.wp_denoise`).
    sigma
        GRNN spread in seconds (per unit of feature scale), or "auto": leave-one-run-out
        selection (contiguous blocks in time with a single run), ALGORITHM.md §6.
    features
        Non-empty subset of ("t", "temperature"): the GRNN's inputs.
    anchor_s
        None, or W > 0: learn the drift relative to each run's mean over its first W seconds
        (turn-on anchoring, §7); compensation then takes the device's own offset from the
        first W seconds of a stream or body when it is given `anchor_s`.
    axes
        Axes to model; None: every axis that all training runs carry.
    denoise
        False trains on the raw drift (the evaluation's "GRNN only" row).

    Fitted attributes (trailing underscore):
    axes_, features_, level_ (wavelet level actually used), notes_ (list of str),
    sigma_ {axis: float}, threshold_ {axis: float | list[float]} (frozen for streams),
    noise_sigma_ {axis: float}, reference_mg_ {axis: float} (training input, mean over runs),
    anchor_offset_mg_ {axis: float} (training runs' mean turn-on offset; 0 without
    anchoring), grnn_ {axis: GRNN}, cv_curve_ {axis: {"sigma": [...], "mse": [...]}},
    training_runs_ [run_id], t_range_ (min, max) of the training times,
    has_temperature_ (the model needs temperature to compensate).
    """

    def __init__(
        self,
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
    ) -> None:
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

    # ------------------------------------------------------------------ fit

    def fit(self, runs: Sequence[Run]) -> DriftModel:
        """Fit one GRNN per axis on the (denoised) drift of `runs`; returns self."""
        runs = list(runs)
        if not runs:
            raise ValueError("fit needs at least one training run")
        features = self._check_params()
        for i, run in enumerate(runs):
            _check_run(run, i, need_temperature="temperature" in features)
        axes = self._resolve_axes(runs)

        self.features_ = list(features)
        self.axes_ = axes
        self.has_temperature_ = "temperature" in features
        self.training_runs_ = [run.run_id for run in runs]
        t_all = np.concatenate([np.asarray(r.t_s, dtype=np.float64) for r in runs])
        self.t_range_ = (float(t_all.min()), float(t_all.max()))
        self.notes_ = []
        self.sigma_, self.threshold_, self.noise_sigma_ = {}, {}, {}
        self.reference_mg_, self.anchor_offset_mg_ = {}, {}
        self.grnn_, self.cv_curve_ = {}, {}
        levels: list[int] = []

        X = np.concatenate([self._design(r.t_s, r.temperature_c) for r in runs])
        groups = np.concatenate([np.full(r.n_samples, i) for i, r in enumerate(runs)])
        for axis in axes:
            targets, offsets, thresholds, noise = [], [], [], []
            for i, run in enumerate(runs):
                drift = run.drift(axis)
                target = drift
                if self.denoise:
                    res = wp_denoise(drift, **self._denoiser_params())
                    target = res.signal
                    thresholds.append(np.asarray(res.threshold, dtype=np.float64))
                    noise.append(float(res.sigma))
                    levels.append(int(res.level))
                    if res.note:
                        self.notes_.append(f"run {run.run_id or i}, axis {axis}: {res.note}")
                if self.anchor_s is not None:
                    offset = float(np.mean(drift[_anchor_window(run.t_s, self.anchor_s)]))
                    offsets.append(offset)
                    target = target - offset
                targets.append(target)
            grnn = GRNN(sigma=self.sigma, feature_scales=[1.0] * len(features))
            grnn.fit(X, np.concatenate(targets), groups=groups)
            self.grnn_[axis] = grnn
            self.sigma_[axis] = float(grnn.sigma_)
            self.cv_curve_[axis] = {
                "sigma": [float(s) for s in getattr(grnn, "cv_sigmas_", [])],
                "mse": [float(e) for e in getattr(grnn, "cv_errors_", [])],
            }
            self.reference_mg_[axis] = float(
                np.mean([float(r.reference_mg.get(axis, 0.0)) for r in runs])
            )
            self.anchor_offset_mg_[axis] = float(np.mean(offsets)) if offsets else 0.0
            if thresholds:
                # Streams reuse one threshold per axis (§8): the median over training runs.
                median = np.median(np.stack(_pad_levels(thresholds)), axis=0)
                self.threshold_[axis] = median.tolist() if median.ndim else float(median)
                self.noise_sigma_[axis] = float(np.median(noise))
            else:
                self.threshold_[axis] = 0.0
                self.noise_sigma_[axis] = 0.0
        self.level_ = int(min(levels)) if levels else int(self.level)
        self._fast = {}
        return self

    def _check_params(self) -> tuple[str, ...]:
        features = tuple(self.features)
        if (
            not features
            or any(f not in FEATURES for f in features)
            or len(set(features)) != len(features)
        ):
            raise ValueError(
                f"features must be a non-empty subset of {list(FEATURES)}, got {list(features)}"
            )
        if isinstance(self.sigma, str):
            if self.sigma != "auto":
                raise ValueError(f"sigma must be a positive number or 'auto', got {self.sigma!r}")
        elif not (np.isfinite(self.sigma) and self.sigma > 0):
            raise ValueError(f"sigma must be a positive number or 'auto', got {self.sigma!r}")
        if self.anchor_s is not None and not (np.isfinite(self.anchor_s) and self.anchor_s > 0):
            raise ValueError(
                f"anchor_s must be a positive number of seconds, got {self.anchor_s!r}"
            )
        if not isinstance(self.level, int | np.integer) or self.level < 1:
            raise ValueError(f"level must be a positive integer, got {self.level!r}")
        return features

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

    def _design(self, t_s, temperature_c) -> np.ndarray:
        """The GRNN's input matrix for samples at `t_s` (and temperature)."""
        t = np.asarray(t_s, dtype=np.float64)
        columns = []
        for feature in self.features_:
            if feature == "t":
                columns.append(t)
            else:
                columns.append(
                    np.broadcast_to(np.asarray(temperature_c, dtype=np.float64), t.shape)
                )
        return np.column_stack(columns)

    # ------------------------------------------------------------ predict

    def _check_fitted(self) -> None:
        if not hasattr(self, "grnn_"):
            raise ValueError("this DriftModel is not fitted yet: call fit(runs) first")

    def drift_shape(
        self, axis: str, t_s, temperature_c=None, exact: bool = False, increasing: bool = False
    ) -> np.ndarray:
        """The GRNN's output ĝ_rel (mg): the drift relative to the turn-on offset when the
        model is anchored, the whole drift otherwise. Elementwise, so a stream cut into
        frames gets bit-identical values to the whole batch.

        A time-only model is evaluated by its tabulated fast predictor (within 1e-6 mg of
        the exact sum); `exact=True` computes the GRNN sum itself, which is cheaper for a
        single small offline batch (the evaluation) but not what streams use.
        `increasing=True` promises finite, strictly increasing times (a validated stream
        frame): the same values, fewer array passes.
        """
        self._check_fitted()
        if axis not in self.grnn_:
            raise ValueError(f"the model has no axis {axis!r}; it has {self.axes_}")
        t = np.asarray(t_s, dtype=np.float64)
        if self.features_ == ["t"] and not exact:
            fast = self._fast.get(axis)
            if fast is None:
                fast = self._fast[axis] = self.grnn_[axis].make_fast_predictor()
            return np.asarray(fast(t, increasing=increasing), dtype=np.float64)
        if self.has_temperature_ and temperature_c is None:
            raise ValueError("this model uses temperature: give temperature_c")
        return self.grnn_[axis].predict(self._design(t, temperature_c))

    def drift_shape_list(self, axis: str, t_s: Sequence[float]) -> list[float] | None:
        """drift_shape of a few times given as Python floats, in plain Python (a stream's
        small frames, where numpy's per-call cost dominates): the same bits. None when the
        array path is needed: a model with temperature, or a time beyond the fast table."""
        self._check_fitted()
        if self.features_ != ["t"] or axis not in self.grnn_:
            return None
        fast = self._fast.get(axis)
        if fast is None:
            fast = self._fast[axis] = self.grnn_[axis].make_fast_predictor()
        return fast.predict_list(t_s)

    def prepare(self) -> DriftModel:
        """Build the per-axis fast predictors now (they are otherwise built on first use,
        which takes up to a few seconds for a very flat model); returns self."""
        self._check_fitted()
        if self.features_ == ["t"]:
            for axis in self.axes_:
                self.drift_shape(axis, np.array([self.t_range_[0]]))
        return self

    def predict_drift(self, axis: str, t_s, temperature_c=None) -> np.ndarray:
        """The modelled drift ĝ (mg) of `axis` at `t_s`, including the mean turn-on offset."""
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
        """Compensated samples (mg) per axis: x − ĝ(t[, T]), optionally denoised ("batch").

        With `anchor_s`, the body's first `anchor_s` seconds (t − t[0] < anchor_s) are
        declared static at the training input: they are compensated with the training runs'
        mean offset, and every later sample with the device's own offset measured there,
        mean(x − reference − ĝ_rel) over the window. A stream gives the same numbers
        (with the default `exact=False`; see `drift_shape`).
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
            offsets = self.offsets(axis, t, x, shape, window)
            signal = self.denoise_window(axis, x) if denoise == "batch" else x
            out[axis] = signal - shape - offsets
        return out

    def offsets(self, axis, t, x, shape, window) -> np.ndarray | float:
        """The offset subtracted from each sample besides the shape (see `compensate`)."""
        if window is None or not window.any():
            return self.anchor_offset_mg_[axis]
        own = self.device_offset(axis, x[window], shape[window])
        return np.where(window, self.anchor_offset_mg_[axis], own)

    def device_offset(self, axis: str, x_window: np.ndarray, shape_window: np.ndarray) -> float:
        """A device's own turn-on offset from its static anchor window."""
        return float(np.mean(x_window - self.reference_mg_[axis] - shape_window))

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
        """True where a query lies outside the training range (prediction tends to the
        nearest patterns' value there, ALGORITHM.md §6)."""
        self._check_fitted()
        t = np.asarray(t_s, dtype=np.float64)
        return self.grnn_[axis].extrapolating(self._design(t, temperature_c))

    # ----------------------------------------------------------- artifact

    def get_params(self) -> dict:
        """The constructor's parameters, as given."""
        return {
            **self._denoiser_params(),
            "sigma": self.sigma,
            "features": list(self.features),
            "anchor_s": self.anchor_s,
            "axes": None if self.axes is None else list(self.axes),
            "denoise": self.denoise,
        }

    def summary(self) -> dict:
        """JSON-serialisable parameters as used, σ and threshold per axis included."""
        self._check_fitted()
        params = self.get_params()
        params["axes"] = list(self.axes_)
        params["features"] = list(self.features_)
        return {
            "params": params,
            "level_used": self.level_,
            "sigma_per_axis": dict(self.sigma_),
            "threshold_per_axis": dict(self.threshold_),
            "noise_sigma_per_axis": dict(self.noise_sigma_),
            "reference_mg": dict(self.reference_mg_),
            "anchor_offset_mg": dict(self.anchor_offset_mg_),
            "t_range_s": list(self.t_range_),
            "notes": list(self.notes_),
        }

    def to_bytes(self) -> bytes:
        """The artifact: an npz of arrays plus a JSON header (schema version, a sha256 of the
        arrays); loaded with allow_pickle=False, so it never runs code."""
        self._check_fitted()
        arrays: dict[str, np.ndarray] = {}
        grnn_state: dict[str, dict] = {}
        for axis, grnn in self.grnn_.items():
            scalars = {}
            for name, value in vars(grnn).items():
                if not name.endswith("_") or name.startswith("_"):
                    continue
                if isinstance(value, np.ndarray):
                    arrays[f"{axis}.{name}"] = value
                else:
                    scalars[name] = _jsonable(value)
            grnn_state[axis] = {"params": _jsonable(grnn.get_params()), "fitted": scalars}
        header = {
            "schema": ARTIFACT_SCHEMA,
            "schema_version": ARTIFACT_SCHEMA_VERSION,
            "params": self.get_params(),
            "fitted": {
                "axes_": self.axes_,
                "features_": self.features_,
                "level_": self.level_,
                "notes_": self.notes_,
                "sigma_": self.sigma_,
                "threshold_": self.threshold_,
                "noise_sigma_": self.noise_sigma_,
                "reference_mg_": self.reference_mg_,
                "anchor_offset_mg_": self.anchor_offset_mg_,
                "cv_curve_": self.cv_curve_,
                "training_runs_": self.training_runs_,
                "t_range_": list(self.t_range_),
                "has_temperature_": self.has_temperature_,
            },
            "grnn": grnn_state,
            "arrays_sha256": _arrays_digest(arrays),
        }
        buffer = io.BytesIO()
        header_bytes = json.dumps(header, sort_keys=True, allow_nan=False).encode()
        np.savez_compressed(buffer, header=np.frombuffer(header_bytes, dtype=np.uint8), **arrays)
        return buffer.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> DriftModel:
        """Load an artifact written by `to_bytes`; checks its schema and array digest."""
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as npz:
                header = json.loads(npz["header"].tobytes().decode())
                arrays = {name: npz[name] for name in npz.files if name != "header"}
        except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
            raise ValueError(f"not a drift-model artifact: {exc}") from exc
        if header.get("schema") != ARTIFACT_SCHEMA:
            raise ValueError(f"not a drift-model artifact (schema {header.get('schema')!r})")
        if header.get("schema_version") != ARTIFACT_SCHEMA_VERSION:
            raise ValueError(
                f"artifact schema version {header.get('schema_version')} is not supported "
                f"(this build reads {ARTIFACT_SCHEMA_VERSION})"
            )
        if _arrays_digest(arrays) != header["arrays_sha256"]:
            raise ValueError("artifact arrays do not match their sha256: the artifact is corrupt")
        model = cls(**header["params"])
        for name, value in header["fitted"].items():
            setattr(model, name, value)
        model.t_range_ = tuple(model.t_range_)
        model.grnn_ = {}
        for axis, state in header["grnn"].items():
            grnn = GRNN(**state["params"])
            for name, value in state["fitted"].items():
                setattr(grnn, name, value)
            prefix = f"{axis}."
            for name, value in arrays.items():
                if name.startswith(prefix):
                    setattr(grnn, name[len(prefix) :], value)
            model.grnn_[axis] = grnn
        model._fast = {}
        return model


ARTIFACT_SCHEMA = "driftcomp.drift-model"
ARTIFACT_SCHEMA_VERSION = 1


def _jsonable(value):
    """Plain JSON values for numpy scalars, tuples and nested containers."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    return value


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
