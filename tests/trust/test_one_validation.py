"""One validation for both doors: a number out of its bound (service.samples.bounds) is
refused by `/compensate` and by CSV uploads (422, nothing written) and by a stream (close
1007 naming the column and row), JSON and binary frames, few rows and many, on both ports;
the bound itself is accepted by every door, and the stream answers it as `/compensate`
does. Every door is tried with the same values, from one list."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np
import pytest
from starlette.websockets import WebSocketDisconnect

from models.fast_predictor import SMALL_CALL
from service.samples.bounds import CELSIUS, READING, SECONDS, Bound
from service.streaming import wire
from tests.service.helpers import ADMIN, seed_device, train

SERIAL = "S-1"
URL = f"/v1/devices/{SERIAL}/stream"
AXES = ("x", "y")
#: rows of a batch body and of a JSON frame; binary frames of few rows take the session's
#: plain-Python path, of many its numpy path
ROWS = {"json": 8, "binary, few rows": min(8, SMALL_CALL), "binary, many rows": SMALL_CALL + 8}
BOUNDS: dict[str, Bound] = {"t_s": SECONDS, "x": READING, "y": READING, "temperature_c": CELSIUS}


@dataclass(frozen=True)
class Case:
    """A number out of its column's bound, at a row (-1: the last) of a body or a frame."""

    column: str
    row: int
    value: float
    unit: str = "mg"

    def at(self, n: int) -> int:
        return self.row % n

    @property
    def edge(self) -> float:
        """The bound the value is beyond: the last number accepted."""
        bound = BOUNDS[self.column]
        return bound.high if self.value > bound.high else bound.low


CASES = [
    pytest.param(Case("t_s", -1, 1e300), id="t_s 1e300"),
    pytest.param(Case("t_s", 0, -1e300), id="t_s -1e300"),
    pytest.param(Case("t_s", -1, math.nextafter(1e9, math.inf)), id="t_s just above 1e9"),
    pytest.param(Case("x", 2, 1e308), id="x 1e308"),
    pytest.param(Case("x", 0, -1e308), id="x -1e308"),
    pytest.param(Case("y", 3, math.nextafter(-1e9, -math.inf)), id="y just below -1e9"),
    pytest.param(Case("x", 1, 1.5e9, unit="g"), id="x 1.5e9 g"),
    pytest.param(Case("temperature_c", 1, 5000.0), id="temperature 5000 C"),
    pytest.param(Case("temperature_c", 2, -500.0), id="temperature -500 C"),
    pytest.param(
        Case("temperature_c", 0, math.nextafter(-273.15, -math.inf)), id="temperature below 0 K"
    ),
    pytest.param(
        Case("temperature_c", -1, math.nextafter(1000.0, math.inf)), id="temperature above 1000 C"
    ),
]


def _columns(case: Case, n: int, value: float, t0: float = 3.0) -> dict[str, np.ndarray]:
    """n samples [t_s, x, y, temperature_c] with `value` at the case's column and row."""
    columns = {
        "t_s": t0 + np.arange(n) / 10.0,
        "x": np.linspace(-0.5, 0.5, n),
        "y": np.full(n, 0.25),
        "temperature_c": np.full(n, 24.5),
    }
    columns[case.column][case.at(n)] = value
    return columns


def _body(case: Case, columns: dict[str, np.ndarray]) -> dict:
    return {
        "t_s": columns["t_s"].tolist(),
        "axes": {a: columns[a].tolist() for a in AXES},
        "temperature_c": columns["temperature_c"].tolist(),
        "unit": case.unit,
    }


def _csv(columns: dict[str, np.ndarray]) -> bytes:
    names = ["t_s", *AXES, "temperature_c"]
    lines = ["t_s,x,y,temp_c"]
    lines += [
        ",".join(repr(float(columns[c][k])) for c in names) for k in range(len(columns["t_s"]))
    ]
    return ("\n".join(lines) + "\n").encode()


@pytest.fixture
def trained(client):
    seed_device(client, SERIAL, axes=AXES)
    assert train(client, SERIAL).status_code == 201
    return client


def _compensate(client, case: Case, columns: dict[str, np.ndarray]):
    return client.post(f"/v1/devices/{SERIAL}/compensate", json=_body(case, columns), headers=ADMIN)


def _names_row(errors: list[dict], case: Case, n: int) -> bool:
    """Whether a 422's errors point at the case's column and row."""
    return any(case.column in e["loc"] and case.at(n) in e["loc"] for e in errors)


def _batch_refuses(client, row_counts, tally, case: Case) -> None:
    """The batch door: `/compensate` and a CSV upload accept the bound and refuse the value
    (422 naming the column and row, nothing written)."""
    n = ROWS["json"]
    at_edge = _compensate(client, case, _columns(case, n, case.edge))
    assert at_edge.status_code == 200, at_edge.text
    r = _compensate(client, case, _columns(case, n, case.value))
    assert r.status_code == 422, r.text
    assert r.headers["content-type"] == "application/problem+json"
    assert _names_row(r.json()["errors"], case, n), r.json()
    url = f"/v1/devices/{SERIAL}/runs?unit={case.unit}"
    headers = {**ADMIN, "Content-Type": "text/csv"}
    edge = client.post(url, content=_csv(_columns(case, n, case.edge)), headers=headers)
    assert edge.status_code in (200, 201), edge.text
    before = row_counts()
    r = client.post(url, content=_csv(_columns(case, n, case.value)), headers=headers)
    assert r.status_code == 422, r.text
    assert _names_row(r.json()["errors"], case, n), r.json()
    assert row_counts() == before
    tally("one validation: batch, out of bounds", str(r.status_code))


def _frame(kind: str, seq: int, columns: dict[str, np.ndarray]) -> str | bytes:
    if kind == "json":
        return json.dumps(
            {"type": "samples", "seq": seq, **{k: v.tolist() for k, v in columns.items()}}
        )
    names = ["t_s", *AXES, "temperature_c"]
    return wire.encode_columns(seq, [columns[c] for c in names])


def _send(ws, frame: str | bytes) -> None:
    if isinstance(frame, bytes):
        ws.send_bytes(frame)
    else:
        ws.send_text(frame)


def _answered(kind: str, ws) -> dict[str, list[float]]:
    if kind == "json":
        message = ws.receive_json()
        assert message["type"] == "compensated", message
        return {a: message[a] for a in AXES}
    _seq, rows = wire.decode(ws.receive_bytes(), 1 + len(AXES))
    return {a: rows[:, k].tolist() for k, a in enumerate(AXES, 1)}


@pytest.mark.parametrize("kind", list(ROWS))
@pytest.mark.parametrize("case", CASES)
def test_both_doors_refuse_the_same_numbers(open_ws, trained, row_counts, tally, case, kind):
    n = ROWS[kind]
    edge = _columns(case, n, case.edge)
    _batch_refuses(trained, row_counts, tally, case)
    expected = _compensate(trained, case, edge).json()["axes"]
    with open_ws(trained, URL, headers=ADMIN) as ws:
        start = {"type": "start", "axes": list(AXES), "unit": case.unit, "temperature": True}
        start["format"] = "json" if kind == "json" else "binary"
        ws.send_json(start)
        assert ws.receive_json()["type"] == "ready"
        _send(ws, _frame(kind, 0, edge))
        assert _answered(kind, ws) == expected
        # a frame that is otherwise valid (later times) but for the number out of bounds
        _send(ws, _frame(kind, 1, _columns(case, n, case.value, t0=100.0)))
        error = ws.receive_json()
        assert error["type"] == "error" and error["status"] == 422, error
        column = "temp_c" if case.column == "temperature_c" and kind != "json" else case.column
        assert f"{column} row {case.at(n)} is " in error["detail"], error
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_json()
        assert closed.value.code == 1007
    tally("one validation: stream, out of bounds", f"closed {closed.value.code}")


@pytest.mark.parametrize("door", ["runs", "compensate"])
def test_times_built_from_a_rate_are_held_to_the_bound(trained, row_counts, door):
    """A body given by `sample_rate_hz` builds its times from `t0_s`: the last one is held
    to the bound a stream holds a sent time to, so no door takes a time another refuses."""
    client = trained
    before = row_counts()
    body = {"sample_rate_hz": 1e-3, "t0_s": 1e9 - 1.0, "axes": {"x": [1.0, 2.0], "y": [0.0, 0.0]}}
    r = client.post(f"/v1/devices/{SERIAL}/{door}", json=body, headers=ADMIN)
    assert r.status_code == 422, r.text
    assert r.json()["errors"][0]["loc"] == ["body", "sample_rate_hz"]
    assert row_counts() == before
    inside = {**body, "sample_rate_hz": 1.0}  # the last time 1e9: the bound, accepted
    assert client.post(f"/v1/devices/{SERIAL}/{door}", json=inside, headers=ADMIN).is_success
