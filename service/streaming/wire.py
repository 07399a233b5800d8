"""The stream's binary frame: a little-endian uint64 `seq`, then rows of little-endian
float64, row after row.

Client → server rows are [t_s, each axis of start.axes, temp_c when ready.temperature];
server → client rows are [t_s, each compensated axis]. This module is the only place that
packs or unpacks them: the service, `drift stream`, the load generator and the tests all
come through here. No I/O, numpy only.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np

#: The header: one little-endian uint64, the frame's sequence number.
SEQ = struct.Struct("<Q")
SEQ_BYTES = SEQ.size
#: One value of a row, as numpy and as struct spell it.
VALUE = np.dtype("<f8")
ROW_STRUCT = "<d"
MAX_SEQ = 2**64 - 1


class FrameError(ValueError):
    """A byte string that is not a binary frame of the expected width."""


def frame_bytes(n_rows: int, n_columns: int) -> int:
    """The length of a frame of n_rows rows of n_columns values."""
    return SEQ_BYTES + VALUE.itemsize * n_rows * n_columns


def is_frame(data: bytes, n_columns: int) -> bool:
    """Whether `data` is a seq followed by whole rows of n_columns values."""
    try:
        _n_rows(data, n_columns)
    except FrameError:
        return False
    return True


def _n_rows(data: bytes, n_columns: int) -> int:
    """The rows of a frame of n_columns values per row; FrameError unless whole."""
    n_rows, rest = divmod(len(data) - SEQ_BYTES, VALUE.itemsize * n_columns)
    if rest or n_rows < 0:
        raise FrameError(
            f"a binary frame is a uint64 seq then rows of {n_columns} float64; "
            f"got {len(data)} bytes"
        )
    return n_rows


def decode(data: bytes, n_columns: int) -> tuple[int, np.ndarray]:
    """(seq, rows): the rows a read-only (n, n_columns) float64 view of `data`, not a copy."""
    # np.ndarray over the buffer: half frombuffer's cost plus reshape
    rows = np.ndarray((_n_rows(data, n_columns), n_columns), VALUE, data, SEQ_BYTES)
    return SEQ.unpack_from(data)[0], rows


def column_views(data: bytes, n_columns: int) -> tuple[int, list[memoryview]]:
    """(seq, columns) without numpy: each column a memoryview of 8-byte items over `data`,
    the float64 bits as sent (a client that compares bits, a load generator)."""
    _n_rows(data, n_columns)
    items = memoryview(data)[SEQ_BYTES:].cast("Q")
    return SEQ.unpack_from(data)[0], [items[k::n_columns] for k in range(n_columns)]


#: Structs of a seq and n values, by n, for the small frames of `decode_values`.
_VALUES: dict[int, struct.Struct] = {}
_CACHED_VALUES = 256


def _values_struct(n: int) -> struct.Struct:
    packer = _VALUES.get(n)
    if packer is None:
        packer = struct.Struct(f"<Q{n}d")
        if n <= _CACHED_VALUES:
            _VALUES[n] = packer
    return packer


def decode_values(data: bytes, n_columns: int) -> tuple[int, tuple[float, ...]]:
    """(seq, values): the rows as Python floats, row after row (a small frame, read
    without numpy's per-call cost); FrameError unless whole rows."""
    fields = _values_struct(_n_rows(data, n_columns) * n_columns).unpack_from(data)
    return fields[0], fields[1:]


def encode_values(seq: int, values: Sequence[float]) -> bytes:
    """The frame of `seq` and rows given as floats, row after row (`decode_values`'s
    inverse; the same bytes as `encode` of those rows)."""
    return _values_struct(len(values)).pack(seq, *values)


def decode_seq(data: bytes) -> int:
    """The seq of a frame (at least its header), without reading the rows."""
    return SEQ.unpack_from(data)[0]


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
    if rows.nbytes < _JOIN_BYTES:
        return SEQ.pack(seq) + rows.tobytes()  # row after row, whatever the strides
    # one copy instead of two (the rows' buffer joined in place)
    return b"".join((SEQ.pack(seq), np.ascontiguousarray(rows).data))


def encode_columns(seq: int, columns: Sequence[np.ndarray]) -> bytes:
    """The frame of `seq` and equal-length columns (t_s first)."""
    rows = np.empty((len(columns[0]), len(columns)), dtype=VALUE)
    for k, column in enumerate(columns):
        rows[:, k] = column
    return SEQ.pack(seq) + rows.tobytes()


def encode_many(first_seq: int, rows: np.ndarray) -> list[bytes]:
    """Frames first_seq, first_seq + 1, … of a (frames, rows, columns) array, packed in one
    numpy pass (a load generator's batch of frames)."""
    rows = np.ascontiguousarray(rows, dtype=VALUE)
    if rows.ndim != 3:
        raise FrameError(f"expected (frames, rows, columns), got shape {rows.shape}")
    n_frames = rows.shape[0]
    width = rows.shape[1] * rows.shape[2]
    packed = np.empty((n_frames, 1 + width), dtype=VALUE)
    packed.view("<u8")[:, 0] = np.arange(first_seq, first_seq + n_frames, dtype=np.uint64)
    packed[:, 1:] = rows.reshape(n_frames, width)
    return [frame.tobytes() for frame in packed]
