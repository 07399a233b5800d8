"""Units of acceleration. Everything inside the engine is in mg (docs/method.md §0)."""

from __future__ import annotations

import numpy as np

STANDARD_GRAVITY = 9.80665  # m/s² per g, exactly (CGPM 1901)
UNITS = ("g", "mg", "m/s2", "lsb")


def _mg_per_unit(unit: str, lsb_per_g: float | None) -> float:
    if unit == "mg":
        return 1.0
    if unit == "g":
        return 1000.0
    if unit == "m/s2":
        return 1000.0 / STANDARD_GRAVITY
    if unit == "lsb":
        if lsb_per_g is None or not np.isfinite(lsb_per_g) or lsb_per_g <= 0:
            raise ValueError("unit 'lsb' needs a positive, finite lsb_per_g")
        return 1000.0 / float(lsb_per_g)
    raise ValueError(f"unknown unit {unit!r}; expected one of {', '.join(UNITS)}")


def to_mg(values, unit: str, lsb_per_g: float | None = None) -> np.ndarray:
    """Convert `values` given in `unit` to mg (float64)."""
    factor = _mg_per_unit(unit, lsb_per_g)
    out = np.asarray(values, dtype=np.float64)
    return out if factor == 1.0 else out * factor


def from_mg(values_mg, unit: str, lsb_per_g: float | None = None) -> np.ndarray:
    """Convert `values_mg` (mg) back to `unit` (float64)."""
    factor = _mg_per_unit(unit, lsb_per_g)
    out = np.asarray(values_mg, dtype=np.float64)
    return out if factor == 1.0 else out / factor
