"""StreamSession, the stream's sans-IO unit: frames in, answers out, faults as Close."""

from __future__ import annotations

import json

import numpy as np
import pytest

from models.drift import DriftModel
from models.simulate import simulate_runs
from service.schemas.stream import CloseCode, StartMessage
from service.serving.cache import LoadedModel
from service.streaming import wire
from service.streaming.session import Close, StreamSession


@pytest.fixture(scope="module")
def loaded():
    model = DriftModel(method="paper", sigma=120.0).fit(simulate_runs(n_runs=3, seed=2))
    return LoadedModel("S-1", 1, model.prepare(), "")


def _session(loaded, **start) -> StreamSession:
    message = StartMessage.model_validate({"type": "start", "axes": ["x"], **start})
    return StreamSession(message, loaded, max_frame_bytes=1 << 16)


def _data(n=50, t0=10.0):
    t = t0 + np.arange(n) / 10.0
    return t, np.linspace(-4.0, 4.0, n)


@pytest.mark.parametrize("unit", ["mg", "g"])
def test_binary_and_json_answers_equal_compensate(loaded, unit):
    t, x = _data()
    scale = 1000.0 if unit == "g" else 1.0
    batch = loaded.model.compensate(t, {"x": x})["x"] / scale
    binary = _session(loaded, format="binary", unit=unit)
    got = [
        binary.handle(wire.encode_columns(seq, [t[a:b], x[a:b] / scale]))
        for seq, (a, b) in enumerate([(0, 7), (7, 7), (7, 50)])
    ]
    rows = np.concatenate([wire.decode(answer.frames[0], 2)[1] for answer in got])
    assert [wire.decode_seq(answer.frames[0]) for answer in got] == [0, 1, 2]
    assert np.array_equal(rows[:, 0], t) and np.array_equal(rows[:, 1], batch)
    text = _session(loaded, unit=unit)
    frame = {"type": "samples", "seq": 3, "t_s": t.tolist(), "x": (x / scale).tolist()}
    answer = json.loads(text.handle(json.dumps(frame)).frames[0])
    assert answer["seq"] == 3 and answer["model_version"] == 1
    assert answer["x"] == batch.tolist()
    assert text.tally.samples == len(t) and binary.frames == 3


def test_stop_flushes_and_closes_normally(loaded):
    session = _session(loaded, denoise="lag")
    t, x = _data(n=800)
    held = session.handle(
        json.dumps({"type": "samples", "seq": 0, "t_s": t.tolist(), "x": x.tolist()})
    )
    assert len(json.loads(held.frames[0])["t_s"]) == 800 - session.sc.lag
    stop = session.handle(json.dumps({"type": "stop"}))
    assert stop.close == CloseCode.NORMAL
    assert json.loads(stop.frames[0])["seq"] == 0  # the last data frame's seq
    assert len(json.loads(stop.frames[0])["t_s"]) == session.sc.lag


@pytest.mark.parametrize(
    ("start", "frame", "code", "detail"),
    [
        ({"format": "binary"}, b"\x00" * 12, CloseCode.INVALID, "says 0 columns a row, expected 2"),
        ({"format": "binary"}, '{"type": "samples"}', CloseCode.UNSUPPORTED, "binary"),
        ({}, b"\x00" * 8, CloseCode.UNSUPPORTED, "JSON text"),
        ({}, "[1, 2]", CloseCode.INVALID, "JSON object"),
        ({}, "{", CloseCode.INVALID, "invalid JSON"),
        ({}, '{"type": "hello"}', CloseCode.UNSUPPORTED, "unexpected message type"),
        ({}, '{"type": "samples", "seq": -1}', CloseCode.INVALID, "seq"),
        (
            {},
            '{"type": "samples", "seq": 0, "t_s": [2, 1], "x": [0, 0]}',
            CloseCode.INVALID,
            "strictly increasing",
        ),
        ({}, "x" * (1 << 17), CloseCode.TOO_BIG, "larger than"),
    ],
)
def test_a_bad_frame_closes_with_its_code(loaded, start, frame, code, detail):
    with pytest.raises(Close) as closed:
        _session(loaded, **start).handle(frame)
    assert closed.value.code == code and detail in closed.value.detail


def test_a_binary_frame_after_a_bad_one_is_not_taken_as_continuing(loaded):
    session = _session(loaded, format="binary")
    t, x = _data(n=4)
    session.handle(wire.encode_columns(0, [t, x]))
    with pytest.raises(Close, match="strictly increasing"):
        session.handle(wire.encode_columns(1, [t, x]))  # the same times again
    answer = session.handle(wire.encode_columns(2, [t + 1.0, x]))  # nothing was kept
    assert np.array_equal(wire.decode(answer.frames[0], 2)[1][:, 0], t + 1.0)
