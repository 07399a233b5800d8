"""The stream's binary frame, layout 2: a 12-byte header (little-endian uint64 `seq`, uint16
column count, uint16 0), then rows of little-endian float64, row after row.

Client → server rows are ready.columns_in ([t_s, each axis of start.axes, temp_c when
ready.temperature]); server → client rows are ready.columns_out ([t_s, each compensated
axis, each axis's σ with start.uncertainty]). The count states a row's width, so a frame is
read only with the width it says it has: one whose count is not the stream's is refused,
never split into rows of another width that its byte count happens to allow (and a frame of
layout 1, a bare seq then values, is a multiple of 8 bytes, never whole here). This module is
the only place that packs or unpacks frames: the service, `drift stream`, the load generator
and the tests all come through here. No I/O, numpy only.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np

#: What ready.binary_layout announces: the header below (a frame of a seq alone is refused).
LAYOUT = 2
#: The header's fields, name and struct code, in order: the frame's sequence number, its
#: column count, a reserved field (0).
HEADER_FIELDS = (("seq", "<Q"), ("columns", "<H"), ("reserved", "<H"))
HEADER = struct.Struct("<" + "".join(code.removeprefix("<") for _, code in HEADER_FIELDS))
HEADER_BYTES = HEADER.size
#: One value of a row, as numpy and as struct spell it.
VALUE = np.dtype("<f8")
ROW_STRUCT = "<d"
MAX_SEQ = 2**64 - 1
MAX_COLUMNS = 2**16 - 1


class FrameError(ValueError):
    """A byte string that is not a binary frame of the expected width."""


def frame_bytes(n_rows: int, n_columns: int) -> int:
    """The length of a frame of n_rows rows of n_columns values."""
    return HEADER_BYTES + VALUE.itemsize * n_rows * n_columns


def is_frame(data: bytes, n_columns: int) -> bool:
    """Whether `data` is a frame of whole rows of n_columns values that says so."""
    try:
        _read_header(data, n_columns)
    except FrameError:
        return False
    return True


def _short(data: bytes) -> FrameError:
    """The error of a frame shorter than the header (callers test the length themselves,
    so a whole frame costs no call)."""
    return FrameError(
        f"a binary frame starts with a {HEADER_BYTES}-byte header (uint64 seq, uint16 "
        f"column count, uint16 0); got {len(data)} bytes"
    )


def _read_header(data: bytes, n_columns: int) -> tuple[int, int]:
    """(seq, number of rows) of a frame of n_columns values per row; FrameError unless the
    header is whole, says n_columns, has 0 in its reserved field and whole rows follow."""
    if len(data) < HEADER_BYTES:
        raise _short(data)
    seq, count, reserved = HEADER.unpack_from(data)
    if count != n_columns:
        raise FrameError(f"the frame says {count} columns a row, expected {n_columns}")
    if reserved:
        raise FrameError(f"the frame's reserved uint16 (bytes 10-11) is {reserved}, not 0")
    n_rows, rest = divmod(len(data) - HEADER_BYTES, VALUE.itemsize * n_columns)
    if rest:
        raise FrameError(
            f"the {len(data) - HEADER_BYTES} bytes after the header are not whole rows of "
            f"{n_columns} float64"
        )
    return seq, n_rows


def decode(data: bytes, n_columns: int) -> tuple[int, np.ndarray]:
    """(seq, rows): the rows a read-only (n, n_columns) float64 array over a copy of the
    rows' bytes, 8-byte aligned."""
    seq, n_rows = _read_header(data, n_columns)
    # The rows start 12 bytes into `data`, off an 8-byte boundary: numpy reads a view of
    # them, but its loops take about twice as long on unaligned values. Handling a frame of
    # 256 rows over that view cost 5-13 % more than over aligned rows, over this copy 0-4 %
    # more (bench/bench_handler.py): the bytes slice is one memcpy into a new, aligned
    # buffer. np.ndarray over it: half frombuffer's cost plus reshape.
    return seq, np.ndarray((n_rows, n_columns), VALUE, data[HEADER_BYTES:])


def column_views(data: bytes, n_columns: int) -> tuple[int, list[memoryview]]:
    """(seq, columns) without numpy: each column a memoryview of 8-byte items over `data`,
    the float64 bits as sent (a client that compares bits, a load generator)."""
    seq, _ = _read_header(data, n_columns)
    items = memoryview(data)[HEADER_BYTES:].cast("Q")
    return seq, [items[k::n_columns] for k in range(n_columns)]


#: Structs of n values, by n, for the small frames of `decode_values` and `encode_values`.
_VALUES: dict[int, struct.Struct] = {}
_CACHED_VALUES = 256


def _values_struct(n: int) -> struct.Struct:
    packer = _VALUES.get(n)
    if packer is None:
        packer = struct.Struct(f"<{n}d")
        if n <= _CACHED_VALUES:
            _VALUES[n] = packer
    return packer


def decode_values(data: bytes, n_columns: int) -> tuple[int, tuple[float, ...]]:
    """(seq, values): the rows as Python floats, row after row (a small frame, read
    without numpy's per-call cost); FrameError as `decode`."""
    seq, n_rows = _read_header(data, n_columns)
    return seq, _values_struct(n_rows * n_columns).unpack_from(data, HEADER_BYTES)


def encode_values(seq: int, values: Sequence[float], n_columns: int) -> bytes:
    """The frame of `seq` and rows of n_columns values given as floats, row after row
    (`decode_values`'s inverse; the same bytes as `encode` of those rows)."""
    if len(values) % n_columns:
        raise FrameError(f"{len(values)} values are not whole rows of {n_columns}")
    return HEADER.pack(seq, n_columns, 0) + _values_struct(len(values)).pack(*values)


def decode_seq(data: bytes) -> int:
    """The seq of a frame, without reading the rest; FrameError when shorter than a header."""
    if len(data) < HEADER_BYTES:
        raise _short(data)
    return HEADER.unpack_from(data)[0]


#: Rows of at least this many bytes are joined to the header from their own buffer (below,
#: bytes + tobytes costs less than the join's setup: bench/bench_handler.py's frames).
_JOIN_BYTES = 16384


def encode(seq: int, rows: np.ndarray) -> bytes:
    """The frame of `seq` and a 2-D array of rows (any float dtype; sent as float64)."""
    rows = np.asarray(rows)
    if rows.ndim != 2:
        raise FrameError(f"rows must be 2-D, got shape {rows.shape}")
    if rows.dtype != VALUE:
        rows = rows.astype(VALUE)
    head = HEADER.pack(seq, rows.shape[1], 0)
    if rows.nbytes < _JOIN_BYTES:
        return head + rows.tobytes()  # row after row, whatever the strides
    # one copy instead of two (the rows' buffer joined in place)
    return b"".join((head, np.ascontiguousarray(rows).data))


def encode_columns(seq: int, columns: Sequence[np.ndarray]) -> bytes:
    """The frame of `seq` and equal-length columns (t_s first)."""
    rows = np.empty((len(columns[0]), len(columns)), dtype=VALUE)
    for k, column in enumerate(columns):
        rows[:, k] = column
    return HEADER.pack(seq, len(columns), 0) + rows.tobytes()


def encode_many(first_seq: int, rows: np.ndarray) -> list[bytes]:
    """Frames first_seq, first_seq + 1, … of a (frames, rows, columns) array, packed in one
    numpy pass (a load generator's batch of frames)."""
    rows = np.asarray(rows, dtype=VALUE)
    if rows.ndim != 3:
        raise FrameError(f"expected (frames, rows, columns), got shape {rows.shape}")
    n_frames, n_rows, n_columns = rows.shape
    if n_columns > MAX_COLUMNS:
        raise FrameError(f"a frame has at most {MAX_COLUMNS} columns, got {n_columns}")
    layout = np.dtype(
        [*((name, code) for name, code in HEADER_FIELDS), ("rows", VALUE, (n_rows, n_columns))]
    )
    packed = np.empty(n_frames, dtype=layout)
    packed["seq"] = np.arange(first_seq, first_seq + n_frames, dtype=np.uint64)
    packed["columns"] = n_columns
    packed["reserved"] = 0
    packed["rows"] = rows
    return [frame.tobytes() for frame in packed.view(np.uint8).reshape(n_frames, -1)]
