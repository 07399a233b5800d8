"""Stream frames for tests, through service.streaming.wire (the one codec)."""

from __future__ import annotations

import numpy as np

from service.streaming import wire


def json_frame(seq, t, axes, names=("x", "y")) -> dict:
    return {
        "type": "samples",
        "seq": seq,
        "t_s": np.asarray(t).tolist(),
        **{a: np.asarray(axes[a]).tolist() for a in names},
    }


def binary_frame(seq, t, axes, names=("x", "y")) -> bytes:
    return wire.encode_columns(int(seq), [np.asarray(t)] + [np.asarray(axes[a]) for a in names])


def parse_binary(data: bytes, n_axes: int = 2) -> tuple[int, np.ndarray]:
    return wire.decode(data, 1 + n_axes)
