"""service.streaming.wire against an independent packing with struct, both ways."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from service.streaming import wire


def _by_struct(seq: int, rows: np.ndarray) -> bytes:
    flat = [float(v) for v in rows.ravel()]
    return struct.pack(f"<Q{len(flat)}d", seq, *flat)


ROWS = np.array([[0.5, -3.25, 1e-300], [1.5, np.pi, -0.0]])


@pytest.mark.parametrize("seq", [0, 1, 2**32 + 7, wire.MAX_SEQ])
def test_encode_is_the_documented_layout(seq):
    assert wire.encode(seq, ROWS) == _by_struct(seq, ROWS)
    assert wire.encode_columns(seq, [ROWS[:, 0], ROWS[:, 1], ROWS[:, 2]]) == _by_struct(seq, ROWS)


def test_large_and_strided_rows_are_the_documented_layout():
    # large frames take the joined path; a strided view (σ columns, a transpose) is
    # sent row after row either way
    rows = np.random.default_rng(0).normal(size=(4096, 5))
    for view in (rows, rows[:, ::2], rows[:8].T, rows[:, 1:4].astype(np.float32)):
        assert wire.encode(3, view) == _by_struct(3, np.asarray(view, dtype=np.float64))


def test_decode_returns_the_rows_bit_for_bit():
    data = _by_struct(9, ROWS)
    seq, rows = wire.decode(data, 3)
    assert seq == 9 and wire.decode_seq(data) == 9
    assert rows.tobytes() == ROWS.tobytes() and rows.shape == (2, 3)
    assert not rows.flags.writeable  # a view of the received bytes, not a copy
    seq, (t, x, y) = wire.column_views(data, 3)
    assert seq == 9 and t.tobytes() == ROWS[:, 0].tobytes() and y.tobytes() == ROWS[:, 2].tobytes()


def test_an_empty_frame_is_a_seq_alone():
    assert wire.encode(4, np.empty((0, 2))) == struct.pack("<Q", 4)
    seq, rows = wire.decode(struct.pack("<Q", 4), 2)
    assert seq == 4 and rows.shape == (0, 2)
    assert wire.frame_bytes(0, 2) == 8 and wire.frame_bytes(3, 2) == 56


@pytest.mark.parametrize("n_bytes", [0, 5, 8 + 8, 8 + 24 + 8])
def test_a_frame_that_is_not_whole_rows_is_refused(n_bytes):
    data = bytes(n_bytes)
    assert not wire.is_frame(data, 3)
    with pytest.raises(wire.FrameError, match="uint64 seq then rows of 3 float64"):
        wire.decode(data, 3)
    with pytest.raises(wire.FrameError):
        wire.column_views(data, 3)


def test_encode_many_equals_frame_by_frame():
    rng = np.random.default_rng(0)
    block = rng.normal(size=(5, 4, 2))
    frames = wire.encode_many(100, block)
    assert frames == [wire.encode(100 + i, block[i]) for i in range(5)]
    with pytest.raises(wire.FrameError):
        wire.encode_many(0, block[0])
