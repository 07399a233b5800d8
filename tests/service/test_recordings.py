"""The command line's recording reader (service/cli/recordings.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bench.data import MPU6050_SAMPLE
from service.cli.recordings import read_recording


def _write(tmp_path, text: str) -> Path:
    path = tmp_path / "rec.csv"
    path.write_text(text)
    return path


def test_unit_suffixes_and_temperature(tmp_path):
    rec = read_recording(_write(tmp_path, "t_s,ax_g,y_mg,temp_c\n0,0.001,2,25\n1,0.002,3,25.5\n"))
    assert rec.units == {"x": "g", "y": "mg"}
    assert np.array_equal(rec.axes["x"], [0.001, 0.002])
    assert np.array_equal(rec.temperature_c, [25.0, 25.5])
    with pytest.raises(ValueError, match="mix units"):
        rec.single_unit()


def test_plain_columns_need_a_unit(tmp_path):
    path = _write(tmp_path, "t_s,x\n0,1\n1,2\n")
    with pytest.raises(ValueError, match="give --unit"):
        read_recording(path)
    assert read_recording(path, unit="mg").units == {"x": "mg"}
    assert read_recording(path, default_unit="mg").single_unit() == "mg"
    assert read_recording(_write(tmp_path, "t_s,ax_g\n0,1\n"), unit="mg").units == {"x": "mg"}


def test_non_increasing_times_are_dropped_and_counted(tmp_path):
    rec = read_recording(_write(tmp_path, "t_s,x\n0,1\n1,2\n1,3\n0.5,4\n2,5\n"), unit="mg")
    assert np.array_equal(rec.t_s, [0.0, 1.0, 2.0])
    assert np.array_equal(rec.axes["x"], [1.0, 2.0, 5.0])
    assert rec.dropped == 2


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("time_of_day,x\n0,1\n", "no time column"),
        ("t_s,w\n0,1\n", "no axis columns"),
        ("t_s,x\n0,1,2\n", "columns for a header"),
    ],
)
def test_bad_recordings_are_value_errors(tmp_path, text, match):
    with pytest.raises(ValueError, match=match):
        read_recording(_write(tmp_path, text), unit="mg")


def test_reads_a_real_mpu6050_file():
    rec = read_recording(MPU6050_SAMPLE)
    assert rec.units == {"x": "g", "y": "g", "z": "g"}
    assert len(rec.t_s) + rec.dropped == 6383  # the README's sample count
    assert 1.0 < float(np.mean(rec.axes["z"])) < 1.1  # Z up, +1.0374 g
    assert rec.temperature_c is not None
