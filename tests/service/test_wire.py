"""service.streaming.wire against an independent packing with struct, both ways: layout 2,
a uint64 seq, a uint16 column count and a uint16 0, then the float64 rows."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from service.streaming import wire


def _by_struct(seq: int, rows: np.ndarray, count: int | None = None, reserved: int = 0) -> bytes:
    """The frame of `rows`, its header saying `count` columns (default: the rows' own)."""
    flat = [float(v) for v in rows.ravel()]
    count = rows.shape[1] if count is None else count
    return struct.pack(f"<QHH{len(flat)}d", seq, count, reserved, *flat)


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


def test_the_header_is_twelve_bytes():
    assert wire.HEADER_BYTES == 12 and wire.HEADER.format == "<QHH" and wire.LAYOUT == 2
    assert [code for _, code in wire.HEADER_FIELDS] == ["<Q", "<H", "<H"]
    assert wire.encode(7, ROWS)[:12] == struct.pack("<QHH", 7, 3, 0)


def test_decode_returns_the_rows_bit_for_bit():
    data = _by_struct(9, ROWS)
    seq, rows = wire.decode(data, 3)
    assert seq == 9 and wire.decode_seq(data) == 9
    assert rows.tobytes() == ROWS.tobytes() and rows.shape == (2, 3)
    # the rows start 12 bytes in: decode copies them to an aligned buffer (numpy's loops are
    # slower on unaligned values), read-only like the frame
    assert rows.flags.aligned and not rows.flags.writeable
    assert not np.shares_memory(rows, np.frombuffer(data, np.uint8))
    assert wire.decode_values(data, 3) == (9, tuple(ROWS.ravel().tolist()))
    seq, (t, x, y) = wire.column_views(data, 3)
    assert seq == 9 and t.tobytes() == ROWS[:, 0].tobytes() and y.tobytes() == ROWS[:, 2].tobytes()


def test_an_empty_frame_is_a_header_alone():
    assert wire.encode(4, np.empty((0, 2))) == struct.pack("<QHH", 4, 2, 0)
    seq, rows = wire.decode(struct.pack("<QHH", 4, 2, 0), 2)
    assert seq == 4 and rows.shape == (0, 2)
    assert wire.frame_bytes(0, 2) == 12 and wire.frame_bytes(3, 2) == 60


def _refused(data: bytes, n_columns: int, match: str) -> None:
    """Every decoder refuses `data` for rows of n_columns, saying `match`."""
    assert not wire.is_frame(data, n_columns)
    for decoder in (wire.decode, wire.decode_values, wire.column_views):
        with pytest.raises(wire.FrameError, match=match):
            decoder(data, n_columns)


@pytest.mark.parametrize("n_bytes", [0, 5, 8, 11])
def test_a_short_header_is_refused(n_bytes):
    _refused(bytes(n_bytes), 3, f"12-byte header .*got {n_bytes} bytes")
    with pytest.raises(wire.FrameError, match="12-byte header"):
        wire.decode_seq(bytes(n_bytes))


@pytest.mark.parametrize("extra", [8, 16, 24 + 8, -4])
def test_a_frame_that_is_not_whole_rows_is_refused(extra):
    data = _by_struct(1, ROWS)
    data = data + bytes(extra) if extra > 0 else data[:extra]
    _refused(data, 3, "after the header are not whole rows of 3 float64")


# (declared columns, columns sent, rows sent): the byte count is whole rows of the declared
# width too, so only the count tells the frame apart
DIVIDING = [(2, 3, 2), (3, 2, 3), (2, 4, 1), (4, 2, 2), (3, 6, 1), (2, 1, 2), (4, 3, 4)]


@pytest.mark.parametrize(("declared", "sent", "n_rows"), DIVIDING)
def test_a_count_that_is_not_the_streams_is_refused_even_when_the_bytes_divide(
    declared, sent, n_rows
):
    rows = np.arange(float(sent * n_rows)).reshape(n_rows, sent)
    data = wire.encode(0, rows)
    assert (len(data) - wire.HEADER_BYTES) % (8 * declared) == 0
    _refused(data, declared, f"the frame says {sent} columns a row, expected {declared}")
    assert wire.decode(data, sent)[1].tolist() == rows.tolist()  # its own count reads it


def test_a_header_that_lies_about_the_count_is_refused():
    # 6 values, the header saying 4: a stream of 4 columns finds no whole rows in them
    _refused(_by_struct(0, ROWS, count=4), 4, "after the header are not whole rows of 4")
    _refused(_by_struct(0, ROWS, count=4), 3, "says 4 columns a row, expected 3")


def test_no_frame_of_the_layout_without_a_count_is_read():
    # a bare seq then float64s is a multiple of 8 bytes, a frame with the header 4 more than
    # one: even when the first value's low bytes happen to spell a valid header, the byte
    # count refuses the frame
    rng = np.random.default_rng(1)
    for n_columns in range(1, 9):
        for n_values in range(1, 40):
            bare = bytearray(struct.pack(f"<Q{n_values}d", 7, *rng.normal(size=n_values)))
            assert not wire.is_frame(bytes(bare), n_columns)
            struct.pack_into("<HH", bare, 8, n_columns, 0)
            assert not wire.is_frame(bytes(bare), n_columns)


@pytest.mark.parametrize("reserved", [1, 0x100, 0xFFFF])
def test_a_reserved_field_that_is_not_zero_is_refused(reserved):
    _refused(_by_struct(0, ROWS, reserved=reserved), 3, f"reserved uint16 .* is {reserved}, not 0")


def test_encode_values_is_encode_of_the_same_rows():
    flat = ROWS.ravel().tolist()
    assert wire.encode_values(5, flat, 3) == wire.encode(5, ROWS) == _by_struct(5, ROWS)
    with pytest.raises(wire.FrameError, match="not whole rows of 4"):
        wire.encode_values(5, flat, 4)


def test_encode_many_equals_frame_by_frame():
    rng = np.random.default_rng(0)
    block = rng.normal(size=(5, 4, 2))
    frames = wire.encode_many(100, block)
    assert frames == [wire.encode(100 + i, block[i]) for i in range(5)]
    assert frames[0] == _by_struct(100, block[0])
    assert wire.encode_many(0, block[:, :0]) == [wire.encode(i, block[i, :0]) for i in range(5)]
    with pytest.raises(wire.FrameError):
        wire.encode_many(0, block[0])
