"""The recordings the benchmarks and the tests read.

The repository ships small sample data (`examples/`): one real MPU6050 recording and a
simulated device. The larger set of real recordings (the other MPU6050 power-ons, converted
the same way; see examples/mpu6050/README.md) is optional: it is read from the folder that
`DRIFT_RECORDINGS_DIR` names, and whatever needs it says so when it is not there.
"""

from __future__ import annotations

import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
#: The shipped real recording: 63.6 s of an MPU6050 lying still, X forward, Z up.
MPU6050_SAMPLE = EXAMPLES / "mpu6050" / "set1-unmoved-x-pointing-forward.csv"
#: The shipped simulated device: nine power-ons, written by `drift simulate --csv`.
SIMULATED_DEVICE = EXAMPLES / "simulated" / "SIM-0001"
#: The environment variable naming the optional larger set of recordings.
RECORDINGS_ENV = "DRIFT_RECORDINGS_DIR"


def recordings_dir() -> Path | None:
    """The folder of the larger set, or None when `DRIFT_RECORDINGS_DIR` is unset."""
    value = os.environ.get(RECORDINGS_ENV)
    return Path(value) if value else None


def larger_set(pattern: str) -> tuple[list[Path], str | None]:
    """(files matching `pattern` in the larger set, why there are none or None)."""
    folder = recordings_dir()
    if folder is None:
        return [], f"{RECORDINGS_ENV} is not set (the larger set of recordings is optional)"
    files = sorted(folder.glob(pattern))
    if not files:
        return [], f"{RECORDINGS_ENV}={folder} holds no file matching {pattern!r}"
    return files, None
