"""A validated run in memory (`CanonicalRun`), its stored encoding, and its engine form."""

from __future__ import annotations

import io
import zipfile
import zlib
from dataclasses import dataclass, field
from datetime import datetime

import numpy as np

from models.drift import Run
from models.units import to_mg

ENCODING = "npz-deflate-v1"
AXES = ("x", "y", "z")


@dataclass
class CanonicalRun:
    """A validated run: float64 arrays, values both in the upload's unit and in mg."""

    t_s: np.ndarray
    values: dict[str, np.ndarray]
    axes_mg: dict[str, np.ndarray]
    reference: dict[str, float]
    reference_mg: dict[str, float]
    temperature_c: np.ndarray | None
    unit: str
    lsb_per_g: float | None
    sample_rate_hz: float | None
    t0_s: float | None
    label: str | None
    recorded_at: datetime | None
    sha256: str = ""
    stats: dict[str, dict[str, float]] = field(default_factory=dict)

    @property
    def axes(self) -> list[str]:
        """The axes present, in x, y, z order."""
        return [a for a in AXES if a in self.values]

    @property
    def n_samples(self) -> int:
        """Samples per axis."""
        return int(self.t_s.shape[0])

    @property
    def duration_s(self) -> float:
        """t_s[-1] − t_s[0]."""
        return float(self.t_s[-1] - self.t_s[0]) if self.n_samples else 0.0


#: Bytes of an array deflated to decide whether deflating it pays. 64 KiB decides like
#: 1 MiB did on measured data (sample-size ratios agree within 0.03; the bar is 0.9) for a
#: sixteenth of the cost: the trial was a fifth of the upload's CPU (profiled).
DEFLATE_SAMPLE_BYTES = 1 << 16


def _deflate_pays(raw: bytes) -> bool:
    """True when deflate shrinks a sample of `raw` by more than 10 % (noise-like floats
    barely compress, and deflating them would dominate the upload time)."""
    sample = raw[:DEFLATE_SAMPLE_BYTES]
    return len(zlib.compress(sample, 1)) < 0.9 * len(sample)


def encode_run_data(run: CanonicalRun) -> bytes:
    """The samples as an npz (a zip of .npy, deflated where that pays): t_s, one array per
    axis in the upload's unit, temperature_c when present. Lossless float64."""
    arrays: dict[str, np.ndarray] = {"t_s": run.t_s}
    for a in run.axes:
        arrays[a] = run.values[a]
    if run.temperature_c is not None:
        arrays["temperature_c"] = run.temperature_c
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", allowZip64=True) as zf:
        for name, arr in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(arr, dtype="<f8"))
            raw = member.getvalue()
            info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            if _deflate_pays(raw[128:]):
                info.compress_type = zipfile.ZIP_DEFLATED
                zf.writestr(info, raw, compresslevel=1)
            else:
                info.compress_type = zipfile.ZIP_STORED
                zf.writestr(info, raw)
    return out.getvalue()


def decode_run_data(blob: bytes) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray | None]:
    """(t_s, {axis: values in the upload's unit}, temperature or None) from `encode_run_data`."""
    with np.load(io.BytesIO(blob), allow_pickle=False) as npz:
        t_s = npz["t_s"]
        values = {a: npz[a] for a in AXES if a in npz.files}
        temperature = npz["temperature_c"] if "temperature_c" in npz.files else None
    return t_s, values, temperature


def decode_temperature(blob: bytes) -> np.ndarray | None:
    """The per-sample temperature of `encode_run_data`'s blob alone (its other arrays are
    not read), or None."""
    with np.load(io.BytesIO(blob), allow_pickle=False) as npz:
        return npz["temperature_c"] if "temperature_c" in npz.files else None


def to_engine_run(record, data) -> Run:
    """A stored run (`RunRecord` + `RunData`) as the engine's `models.drift.Run` in mg."""
    t_s, values, temperature = decode_run_data(data.data)
    axes_mg = {a: to_mg(v, record.unit, record.lsb_per_g) for a, v in values.items()}
    reference_mg = {
        a: float(to_mg(np.float64(record.reference.get(a, 0.0)), record.unit, record.lsb_per_g))
        for a in values
    }
    return Run(
        t_s=t_s,
        axes=axes_mg,
        reference_mg=reference_mg,
        temperature_c=temperature,
        run_id=record.id,
    )
