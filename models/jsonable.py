"""Plain JSON values (dict, list, int, float, bool, str, None) from numpy scalars, arrays,
tuples and nested containers: what the artifact header and the evaluation store."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np


def jsonable(value: Any, *, finite_only: bool = False) -> Any:
    """`value` as plain JSON values; with `finite_only`, NaN and ±inf become None (strict
    JSON has no number for them)."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v, finite_only=finite_only) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, list | tuple):
        return [jsonable(v, finite_only=finite_only) for v in value]
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        value = float(value)
        return None if finite_only and not math.isfinite(value) else value
    return value
