"""Reading recordings from CSV files on disk, for the command line (`drift evaluate`,
`drift stream`).

A recording has a time column (`t_s`, `t`, `time_s` or `time`), one to three axis columns
named `x,y,z` (their unit given by the caller) or with a unit suffix such as the MPU6050
files' `ax_g,ay_g,az_g` (also `x_mg`, `acc_y_ms2`, `z_lsb`, …), and optionally a
temperature column (`temp_c`, `temperature_c`, …). Samples whose time does not increase are
dropped and counted. (The API's own CSV upload is parsed in `service/upload/ingest.py`, with the
API's stricter rules.)
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

AXES = ("x", "y", "z")
_SUFFIX_UNITS = {"g": "g", "mg": "mg", "ms2": "m/s2", "mps2": "m/s2", "m/s2": "m/s2", "lsb": "lsb"}
_TIME_COLUMNS = ("t_s", "t", "time_s", "time")
_TEMP_COLUMNS = ("temp_c", "temperature_c", "temp", "temperature", "t_c")


@dataclass(frozen=True)
class Recording:
    """A recording's samples: times (s), values per axis in `units[axis]`, temperature."""

    path: Path
    t_s: np.ndarray
    axes: dict[str, np.ndarray]
    units: dict[str, str]
    temperature_c: np.ndarray | None
    dropped: int  # samples dropped because their time did not increase

    def single_unit(self) -> str:
        """The one unit of every axis (ValueError when the columns mix units)."""
        units = set(self.units.values())
        if len(units) != 1:
            raise ValueError(f"{self.path.name}: axis columns mix units {sorted(units)}")
        return units.pop()


def axis_columns(
    header: list[str], unit: str | None, default_unit: str | None = None
) -> dict[str, tuple[str, str]]:
    """axis -> (column, unit) for the axis columns present in `header`.

    `unit` overrides every column's unit; a column without a suffix takes `default_unit`,
    and without one either is an error (its unit would be a guess).
    """
    out = {}
    for axis in AXES:
        for col in header:
            name = col.strip().lower()
            if name == axis:
                chosen = unit or default_unit
                if chosen is None:
                    raise ValueError(f"column {col!r} has no unit suffix: give --unit")
                out[axis] = (col, chosen)
                break
            for prefix in (f"{axis}_", f"a{axis}_", f"acc_{axis}_", f"accel_{axis}_"):
                if name.startswith(prefix) and name[len(prefix) :] in _SUFFIX_UNITS:
                    out[axis] = (col, unit or _SUFFIX_UNITS[name[len(prefix) :]])
                    break
            if axis in out:
                break
    return out


def read_recording(
    path: str | Path, unit: str | None = None, default_unit: str | None = None
) -> Recording:
    """Read one recording (see the module docstring)."""
    path = Path(path)
    with path.open(newline="") as fh:
        header = [h.strip() for h in next(csv.reader(fh))]
    data = np.loadtxt(path, delimiter=",", skiprows=1, dtype=np.float64, ndmin=2)
    if data.shape[1] != len(header):
        raise ValueError(f"{path.name}: {data.shape[1]} columns for a header of {len(header)}")
    lower = [h.lower() for h in header]
    tcol = next((lower.index(c) for c in _TIME_COLUMNS if c in lower), None)
    if tcol is None:
        raise ValueError(f"{path.name}: no time column ({', '.join(_TIME_COLUMNS)})")
    axcols = axis_columns(header, unit, default_unit)
    if not axcols:
        raise ValueError(f"{path.name}: no axis columns (x, y, z or ax_g, ay_g, az_g)")
    t = data[:, tcol]
    keep = np.concatenate([[True], np.diff(t) > 0])
    temp_col = next((lower.index(c) for c in _TEMP_COLUMNS if c in lower), None)
    return Recording(
        path=path,
        t_s=t[keep],
        axes={axis: data[keep, header.index(col)] for axis, (col, _) in axcols.items()},
        units={axis: u for axis, (_, u) in axcols.items()},
        temperature_c=None if temp_col is None else data[keep, temp_col],
        dropped=int((~keep).sum()),
    )


def nominal_input_mg(values_mg: np.ndarray) -> float:
    """The input a level rig applies to an axis, when a recording does not say: the mean
    rounded to the nearest whole g (0 or ±1 g), in mg."""
    return float(np.round(np.mean(values_mg) / 1000.0) * 1000.0) + 0.0
