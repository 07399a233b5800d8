"""WS /v1/devices/{serial}/stream: protocol, equality with /compensate, switches, faults."""

from __future__ import annotations

import itertools
import json
import struct
import time

import numpy as np
import pytest
from starlette.websockets import WebSocketDisconnect

from models.fast_predictor import SMALL_CALL
from service.streaming import wire
from tests.frames import binary_frame, json_frame, parse_binary
from tests.service.helpers import (
    ADMIN,
    add_legacy_version,
    make_client,
    seed_device,
    sim_runs,
    store_runs,
    train,
)

URL = "/v1/devices/S-1/stream"


@pytest.fixture
def trained(client):
    seed_device(client, "S-1", axes=("x", "y"))
    assert train(client, "S-1").status_code == 201
    return client


def samples(n=300, t0=3.0):
    run = sim_runs(1, n_samples=n, axes=("x", "y"), seed=11)[0]
    return t0 + np.asarray(run.t_s), {a: np.asarray(v) for a, v in run.axes.items()}


def batch(client, t, axes, **extra):
    body = {"t_s": t.tolist(), "axes": {a: v.tolist() for a, v in axes.items()}, **extra}
    r = client.post("/v1/devices/S-1/compensate", json=body, headers=ADMIN)
    assert r.status_code == 200, r.text
    return r.json()


def start(ws, **fields):
    ws.send_json({"type": "start", "axes": ["x", "y"], **fields})
    return ws.receive_json()


def expect_close(ws, code, status=None):
    if status is not None:
        message = ws.receive_json()
        assert message["type"] == "error" and message["status"] == status, message
        assert message["detail"]
    else:
        message = None
    with pytest.raises(WebSocketDisconnect) as closed:
        ws.receive_json()
    assert closed.value.code == code
    return message


@pytest.mark.parametrize("anchor_s", [None, 20.0])
def test_json_frames_equal_compensate(open_ws, trained, anchor_s):
    t, axes = samples()
    expected = batch(trained, t, axes, anchor_s=anchor_s)
    got = {"t_s": [], "x": [], "y": []}
    with open_ws(trained, URL, headers=ADMIN) as ws:
        ready = start(ws, anchor_s=anchor_s)
        assert ready == {
            "type": "ready",
            "model_version": 1,
            "axes": ["x", "y"],
            "unit": "mg",
            "lag_samples": 0,
            "temperature": False,
            "columns_in": ["t_s", "x", "y"],
            "columns_out": ["t_s", "x", "y"],
            "binary_layout": 2,
        }
        for seq, lo in enumerate(range(0, len(t), 64)):
            sl = slice(lo, lo + 64)
            ws.send_json(json_frame(seq, t[sl], {a: v[sl] for a, v in axes.items()}))
            out = ws.receive_json()
            assert out["type"] == "compensated" and out["seq"] == seq
            assert out["model_version"] == 1
            for k in got:
                got[k] += out[k]
        ws.send_json({"type": "stop"})
        expect_close(ws, 1000)
    assert got["t_s"] == expected["t_s"]
    assert got["x"] == expected["axes"]["x"] and got["y"] == expected["axes"]["y"]


@pytest.mark.parametrize("anchor_s", [None, 20.0])
def test_binary_frames_equal_compensate(open_ws, trained, anchor_s):
    t, axes = samples()
    expected = batch(trained, t, axes, anchor_s=anchor_s)
    rows = []
    # small frames (≤ SMALL_CALL rows) take the plain-Python path; the same bits
    sizes = itertools.cycle([10, 0, 1, SMALL_CALL, SMALL_CALL + 1, 100])
    with open_ws(trained, URL, headers=ADMIN) as ws:
        assert start(ws, format="binary", anchor_s=anchor_s)["type"] == "ready"
        lo, seq = 0, 1000
        while lo < len(t):
            sl = slice(lo, lo + next(sizes))
            ws.send_bytes(binary_frame(seq, t[sl], {a: v[sl] for a, v in axes.items()}))
            got_seq, block = parse_binary(ws.receive_bytes())
            assert got_seq == seq and len(block) == len(t[sl])
            rows.append(block)
            lo, seq = sl.stop, seq + 1
        ws.send_json({"type": "stop"})
        expect_close(ws, 1000)
    rows = np.concatenate(rows)
    assert np.array_equal(rows[:, 0], expected["t_s"])
    assert np.array_equal(rows[:, 1], expected["axes"]["x"])
    assert np.array_equal(rows[:, 2], expected["axes"]["y"])


def test_units_and_token_in_the_start_message(open_ws, trained, make_key):
    t, axes = samples(50)
    expected = batch(trained, t, axes)
    token = make_key(["stream"])
    with open_ws(trained, URL) as ws:
        assert start(ws, unit="g", token=token)["unit"] == "g"
        ws.send_json(json_frame(0, t, {a: v / 1000 for a, v in axes.items()}))
        out = ws.receive_json()
    assert np.allclose(np.asarray(out["x"]) * 1000, expected["axes"]["x"], atol=1e-9)


def test_activation_switches_at_the_next_frame(open_ws, trained):
    t, axes = samples(40)
    assert train(trained, "S-1", {"activate": False, "params": {"sigma": 3.0}}).status_code == 201

    def frame(seq):
        sl = slice(seq * 10, seq * 10 + 10)
        return json_frame(seq, t[sl], {a: v[sl] for a, v in axes.items()})

    with (
        open_ws(trained, URL, headers=ADMIN) as ws,
        open_ws(trained, URL, headers=ADMIN) as pinned,
    ):
        assert start(ws)["model_version"] == 1
        assert start(pinned, version=1)["model_version"] == 1
        ws.send_json(frame(0))
        assert ws.receive_json()["model_version"] == 1
        r = trained.post("/v1/devices/S-1/models/2/activate", headers=ADMIN)
        assert r.status_code == 200
        ws.send_json(frame(1))
        assert ws.receive_json() == {"type": "model", "model_version": 2}
        out = ws.receive_json()
        assert out["type"] == "compensated" and out["seq"] == 1 and out["model_version"] == 2
        expected = batch(trained, t[10:20], {a: v[10:20] for a, v in axes.items()}, version=2)
        assert out["x"] == expected["axes"]["x"]
        ws.send_json(frame(2))
        assert ws.receive_json()["type"] == "compensated"  # one notice only
        pinned.send_json(frame(0))
        assert pinned.receive_json()["model_version"] == 1  # pinned: no switch


def test_a_switch_that_fails_in_an_outage_is_retried_not_refused(open_ws, trained, monkeypatch):
    from sqlalchemy.exc import OperationalError

    import service.streaming.session as stream_module

    t, axes = samples(40)
    assert train(trained, "S-1", {"activate": False, "params": {"sigma": 3.0}}).status_code == 201
    cache = trained.app.state.model_cache
    real_get = cache.get
    calls = {"n": 0}

    async def get_failing_once(serial, version):
        calls["n"] += 1
        if version == 2 and calls["n"] == 1:
            raise OperationalError("SELECT artifact", {}, Exception("connection refused"))
        return await real_get(serial, version)

    monkeypatch.setattr(cache, "get", get_failing_once)
    monkeypatch.setattr(stream_module, "RETRY_SWITCH_S", 0.0)

    def frame(seq):
        sl = slice(seq * 10, seq * 10 + 10)
        return json_frame(seq, t[sl], {a: v[sl] for a, v in axes.items()})

    with open_ws(trained, URL, headers=ADMIN) as ws:
        assert start(ws)["model_version"] == 1
        assert trained.post("/v1/devices/S-1/models/2/activate", headers=ADMIN).status_code == 200
        ws.send_json(frame(0))
        assert ws.receive_json()["model_version"] == 1  # the load failed: old model kept
        ws.send_json(frame(1))
        assert ws.receive_json() == {"type": "model", "model_version": 2}  # retried
        assert ws.receive_json()["model_version"] == 2


def test_lag_mode_holds_back_and_flushes(open_ws, trained):
    t, axes = samples(900)
    n_out = 0
    with open_ws(trained, URL, headers=ADMIN) as ws:
        ready = start(ws, denoise="lag")
        assert ready["lag_samples"] >= 694
        for seq, lo in enumerate(range(0, 800, 200)):
            sl = slice(lo, lo + 200)
            ws.send_json(json_frame(seq, t[sl], {a: v[sl] for a, v in axes.items()}))
            out = ws.receive_json()
            assert out["seq"] == seq
            n_out += len(out["t_s"])
        assert n_out == 800 - ready["lag_samples"]
        ws.send_json({"type": "flush", "seq": 99})
        out = ws.receive_json()
        assert out["seq"] == 99 and len(out["t_s"]) == ready["lag_samples"]
        sl = slice(800, 900)
        ws.send_json(json_frame(4, t[sl], {a: v[sl] for a, v in axes.items()}))
        assert ws.receive_json()["seq"] == 4
        ws.send_json({"type": "stop"})
        tail = ws.receive_json()
        assert tail["type"] == "compensated" and len(tail["t_s"]) > 0
        expect_close(ws, 1000)


# ------------------------------------------------------------------ faults


def test_auth_faults_close_1008(open_ws, trained, make_key):
    with open_ws(trained, URL) as ws:
        ws.send_json({"type": "start", "axes": ["x"]})
        expect_close(ws, 1008, 401)
    with open_ws(trained, URL, headers={"Authorization": "Bearer nope"}) as ws:
        ws.send_json({"type": "start", "axes": ["x"]})
        expect_close(ws, 1008, 401)
    read_key = make_key(["read"])
    with open_ws(trained, URL) as ws:
        ws.send_json({"type": "start", "axes": ["x"], "token": read_key})
        expect_close(ws, 1008, 403)
    other = make_key(["stream"], "OTHER-*")
    with open_ws(trained, URL, headers={"Authorization": f"Bearer {other}"}) as ws:
        ws.send_json({"type": "start", "axes": ["x"]})
        expect_close(ws, 1008, 403)


def test_unknown_device_no_model_and_axes_close_1008(open_ws, trained):
    with open_ws(trained, "/v1/devices/NOPE/stream", headers=ADMIN) as ws:
        ws.send_json({"type": "start", "axes": ["x"]})
        expect_close(ws, 1008, 404)
    store_runs(trained.app, "S-2", sim_runs(1))
    with open_ws(trained, "/v1/devices/S-2/stream", headers=ADMIN) as ws:
        ws.send_json({"type": "start", "axes": ["x"]})
        expect_close(ws, 1008, 409)
    with open_ws(trained, URL, headers=ADMIN) as ws:
        ws.send_json({"type": "start", "axes": ["z"]})
        expect_close(ws, 1008, 422)
    with open_ws(trained, URL, headers=ADMIN) as ws:
        ws.send_json({"type": "start", "axes": ["x"], "version": 5})
        expect_close(ws, 1008, 404)


def test_wrong_frame_kinds_close_1003(open_ws, trained):
    with open_ws(trained, URL, headers=ADMIN) as ws:
        start(ws)
        ws.send_bytes(b"\x00" * 32)
        expect_close(ws, 1003, 400)
    with open_ws(trained, URL, headers=ADMIN) as ws:
        start(ws, format="binary")
        ws.send_json({"type": "samples", "seq": 0, "t_s": [1.0], "x": [0.0], "y": [0.0]})
        expect_close(ws, 1003, 400)
    with open_ws(trained, URL, headers=ADMIN) as ws:
        start(ws)
        ws.send_json({"type": "dance"})
        expect_close(ws, 1003, 400)
    with open_ws(trained, URL, headers=ADMIN) as ws:
        ws.send_bytes(b"\x00" * 8)  # the start must be text
        expect_close(ws, 1003, 400)


@pytest.mark.parametrize(
    "frame",
    [
        '{"type": "samples", "seq": 0, "t_s": [1, 2], "x": [0, NaN], "y": [0, 0]}',
        '{"type": "samples", "seq": 0, "t_s": [2, 1], "x": [0, 0], "y": [0, 0]}',
        '{"type": "samples", "seq": 0, "t_s": [1, 2], "x": [0], "y": [0, 0]}',
        '{"type": "samples", "seq": 0, "t_s": [1, 2], "x": [0, 0]}',
        '{"type": "samples", "seq": -1, "t_s": [1], "x": [0], "y": [0]}',
        '{"type": "samples", "seq": 0, "t_s": [[1]], "x": [[0]], "y": [[0]]}',
        '{"type": "samples", "seq": 0, "t_s": ["a"], "x": [0], "y": [0]}',
        "not json",
    ],
)
def test_invalid_data_closes_1007(open_ws, trained, frame):
    with open_ws(trained, URL, headers=ADMIN) as ws:
        start(ws)
        ws.send_text(frame)
        expect_close(ws, 1007, 422)


def test_time_must_increase_across_frames_and_binary_shapes(open_ws, trained):
    with open_ws(trained, URL, headers=ADMIN) as ws:
        start(ws)
        ws.send_json({"type": "samples", "seq": 0, "t_s": [5.0], "x": [0.0], "y": [0.0]})
        ws.receive_json()
        ws.send_json({"type": "samples", "seq": 1, "t_s": [5.0], "x": [0.0], "y": [0.0]})
        expect_close(ws, 1007, 422)
    with open_ws(trained, URL, headers=ADMIN) as ws:
        start(ws, format="binary")
        ws.send_bytes(b"\x00" * 8 + b"\x00" * 20)
        expect_close(ws, 1007, 422)
    with open_ws(trained, URL, headers=ADMIN) as ws:
        start(ws, format="binary")
        ws.send_bytes(binary_frame(0, np.array([1.0]), {"x": [np.inf], "y": [0.0]}))
        expect_close(ws, 1007, 422)
    # frames above SMALL_CALL rows take push_rows, which leaves a bad frame to push()
    t20 = np.arange(1.0, 21.0)
    for t, x, detail in (
        (t20, np.r_[np.zeros(19), np.nan], "x row 19 is nan"),
        (t20[::-1].copy(), np.zeros(20), "strictly increasing"),
    ):
        with open_ws(trained, URL, headers=ADMIN) as ws:
            start(ws, format="binary")
            ws.send_bytes(binary_frame(0, t, {"x": x, "y": np.zeros(20)}))
            assert detail in expect_close(ws, 1007, 422)["detail"]
    with open_ws(trained, URL, headers=ADMIN) as ws:
        ws.send_json({"type": "start", "axes": ["x"], "denoise": "sideways"})
        expect_close(ws, 1007, 422)


# (start, the width it declares, the width sent, rows sent): each frame's byte count is whole
# rows of the declared width as well, so only its column count tells the two apart
DIVIDING_WIDTHS = [
    ({"axes": ["x"]}, 2, 3, 2),
    ({"axes": ["x"]}, 2, 4, 1),
    ({"axes": ["x"]}, 2, 4, SMALL_CALL + 4),  # the numpy path's size
    ({"axes": ["x"]}, 2, 6, 1),
    ({"axes": ["x", "y"]}, 3, 2, 3),
    ({"axes": ["x", "y"]}, 3, 6, 1),
    ({"axes": ["x", "y"]}, 3, 4, 3),
    ({"axes": ["x", "y"]}, 3, 2, 3 * SMALL_CALL),
    ({"axes": ["x", "y"], "temperature": True}, 4, 2, 2),
    ({"axes": ["x", "y"], "temperature": True}, 4, 3, 4),
    ({"axes": ["x", "y"], "temperature": True}, 4, 8, 1),
]


@pytest.mark.parametrize(("fields", "declared", "sent", "n_rows"), DIVIDING_WIDTHS)
def test_a_frame_of_another_width_closes_1007_naming_both(
    open_ws, trained, fields, declared, sent, n_rows
):
    rows = np.column_stack([1.0 + np.arange(n_rows), np.full((n_rows, sent - 1), 14.0)])
    frame = wire.encode(0, rows)
    assert (len(frame) - wire.HEADER_BYTES) % (8 * declared) == 0
    with open_ws(trained, URL, headers=ADMIN) as ws:
        ws.send_json({"type": "start", "format": "binary", **fields})
        ready = ws.receive_json()
        assert ready["binary_layout"] == 2 and len(ready["columns_in"]) == declared
        ws.send_bytes(frame)
        detail = expect_close(ws, 1007, 422)["detail"]
    assert f"says {sent} columns a row, expected {declared}" in detail
    assert f"[{', '.join(ready['columns_in'])}]" in detail


def test_a_frame_without_the_header_or_with_a_reserved_field_closes_1007(open_ws, trained):
    # two rows of [t_s, x, temp_c] after a bare seq (the layout without a count): six values,
    # which would read as three rows of [t_s, x]
    bare = struct.pack("<Q6d", 0, 0.0, 13.9, 5.0, 1.0, 14.2, 5.0)
    reserved = struct.pack("<QHH4d", 0, 2, 1, 1.0, 13.9, 2.0, 14.2)
    for frame, says in ((bare, "says 0 columns a row, expected 2"), (reserved, "is 1, not 0")):
        with open_ws(trained, URL, headers=ADMIN) as ws:
            start(ws, axes=["x"], format="binary")
            ws.send_bytes(frame)
            detail = expect_close(ws, 1007, 422)["detail"]
        assert says in detail and "[t_s, x]" in detail


def test_too_big_frames_close_1009(open_ws, settings):
    with make_client(settings, max_ws_frame_bytes=512) as c:
        seed_device(c, "S-1", axes=("x", "y"))
        assert train(c, "S-1").status_code == 201
        with open_ws(c, URL, headers=ADMIN) as ws:
            start(ws)
            ws.send_text(
                json.dumps(
                    {
                        "type": "samples",
                        "seq": 0,
                        "t_s": list(range(200)),
                        "x": [0.0] * 200,
                        "y": [0.0] * 200,
                    }
                )
            )
            expect_close(ws, 1009, 413)
        with open_ws(c, URL, headers=ADMIN) as ws:
            start(ws, format="binary")
            ws.send_bytes(b"\x00" * 1024)
            expect_close(ws, 1009, 413)


def test_small_binary_frames_obey_the_frame_size_limit(open_ws, settings):
    # small frames take an inline path; the limit still applies to them
    with make_client(settings, max_ws_frame_bytes=200) as c:
        seed_device(c, "S-1", axes=("x", "y"))
        assert train(c, "S-1").status_code == 201
        t, axes = samples(10)
        with open_ws(c, URL, headers=ADMIN) as ws:
            start(ws, format="binary")
            ws.send_bytes(binary_frame(0, t[:5], {a: v[:5] for a, v in axes.items()}))
            assert parse_binary(ws.receive_bytes())[0] == 0  # 132 bytes: answered
            ws.send_bytes(binary_frame(1, t[5:], {a: v[5:] for a, v in axes.items()}))
            ws.send_bytes(binary_frame(2, t + 100, axes))  # 252 bytes
            assert parse_binary(ws.receive_bytes())[0] == 1
            expect_close(ws, 1009, 413)


def test_too_many_streams_close_1013(open_ws, settings, make_key):
    with make_client(settings, max_streams_per_key=1, max_streams=2) as c:
        seed_device(c, "S-1", axes=("x", "y"))
        assert train(c, "S-1").status_code == 201
        with open_ws(c, URL, headers=ADMIN) as first:
            assert start(first)["type"] == "ready"
            with open_ws(c, URL, headers=ADMIN) as second:
                second.send_json({"type": "start", "axes": ["x"]})
                expect_close(second, 1013, 503)
            from service.platform.db import session_scope
            from service.queries.keys import create_key

            tokens = []
            for name in ("k1", "k2"):
                with session_scope(c.app.state.session_factory) as s:
                    tokens.append(create_key(s, name, ["stream"], None)[1])
            with open_ws(c, URL, headers={"Authorization": f"Bearer {tokens[0]}"}) as ws:
                assert start(ws)["type"] == "ready"  # total 2 of 2
                with open_ws(c, URL, headers={"Authorization": f"Bearer {tokens[1]}"}) as third:
                    third.send_json({"type": "start", "axes": ["x"]})
                    expect_close(third, 1013, 503)
        assert c.app.state.streams.total == 0


def test_a_client_that_disconnects_leaves_nothing_behind(open_ws, trained):
    app = trained.app
    t, axes = samples(50)
    for _ in range(3):
        with open_ws(trained, URL, headers=ADMIN) as ws:
            start(ws)
            ws.send_json(json_frame(0, t, axes))
            ws.receive_json()
            assert app.state.streams.total == 1
        # leaving the block closes the socket without a stop message
    pool = app.state.engine.pool
    deadline = time.monotonic() + 5
    # (a refresh of the model cache may hold a connection for a moment: it must end)
    while (app.state.streams.total or pool.checkedout()) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert app.state.streams.total == 0 and not app.state.streams.per_key
    assert app.state.model_cache.watched() == []
    assert pool.checkedout() == 0
    metrics = trained.get("/metrics").text
    assert "drift_streams_open 0.0" in metrics
    assert "drift_stream_frames_total 3.0" in metrics
    assert "drift_stream_samples_total 150.0" in metrics
    assert "drift_compensation_seconds_count" in metrics


METHODS = {
    "identity": {"method": "identity"},
    "offset_only_anchor": {"method": "offset", "anchor_s": 20.0},
    "paper": {"method": "paper"},
    "anchored": {"method": "paper", "anchor_s": 20.0},
    "cubic_temperature": {"method": "cubic"},
    "anchored_cubic_temperature": {"method": "cubic", "anchor_s": 20.0},
    "temperature_only": {"method": "paper", "features": ["temperature"]},
    "temperature": {"method": "paper", "features": ["t", "temperature"]},
}


@pytest.mark.parametrize("name", list(METHODS))
def test_every_candidate_streams_the_bits_of_compensate(open_ws, client, name):
    # each model a version can serve: binary frames of mixed sizes, anchored or not, give
    # exactly /compensate's numbers
    serial = f"CAND-{name.replace('_', '-')}"
    store_runs(client.app, serial, sim_runs(3, axes=("x", "y"), temperature=True), temperature=True)
    r = train(client, serial, {"params": METHODS[name]})
    assert r.status_code == 201, r.text
    assert r.json()["params"]["choice_per_axis"] == {"x": name, "y": name}
    run = sim_runs(1, n_samples=200, axes=("x", "y"), seed=12, temperature=True)[0]
    t, temp = 3.0 + run.t_s, run.temperature_c
    axes = {a: np.asarray(v) for a, v in run.axes.items()}
    for anchor_s in (None, 20.0):
        body = {"t_s": t.tolist(), "axes": {a: v.tolist() for a, v in axes.items()}}
        body.update(temperature_c=temp.tolist(), anchor_s=anchor_s)
        comp = client.post(f"/v1/devices/{serial}/compensate", json=body, headers=ADMIN)
        assert comp.status_code == 200, comp.text
        expected = comp.json()["axes"]
        with open_ws(client, f"/v1/devices/{serial}/stream", headers=ADMIN) as ws:
            ready = start(ws, format="binary", anchor_s=anchor_s)
            uses_temperature = ready["temperature"]
            assert uses_temperature == ("temperature" in name)
            rows, lo = [], 0
            for seq, size in enumerate(itertools.cycle([10, 1, SMALL_CALL + 1, 64])):
                if lo >= len(t):
                    break
                sl = slice(lo, lo + size)
                cols = [t[sl], axes["x"][sl], axes["y"][sl]] + (
                    [temp[sl]] if uses_temperature else []
                )
                ws.send_bytes(wire.encode(seq, np.column_stack(cols)))
                rows.append(parse_binary(ws.receive_bytes())[1])
                lo = sl.stop
            ws.send_json({"type": "stop"})
            expect_close(ws, 1000)
        rows = np.concatenate(rows)
        assert np.array_equal(rows[:, 1], expected["x"]) and np.array_equal(
            rows[:, 2], expected["y"]
        )


# ------------------------------------------------------------ declared columns


@pytest.fixture
def thermal(client):
    """Device T-1 with temperature in its runs: v1 a GRNN on time (active), v2 a cubic in
    temperature (not active)."""
    runs = sim_runs(3, axes=("x", "y"), temperature=True)
    store_runs(client.app, "T-1", runs, temperature=True)
    assert train(client, "T-1", {"params": {"method": "paper"}}).status_code == 201
    r = train(client, "T-1", {"activate": False, "params": {"method": "cubic"}})
    assert r.status_code == 201, r.text
    return client


def thermal_samples(n=120):
    run = sim_runs(1, n_samples=n, axes=("x", "y"), seed=12, temperature=True)[0]
    return 3.0 + run.t_s, {a: np.asarray(v) for a, v in run.axes.items()}, run.temperature_c


def test_a_start_declaring_no_temperature_for_a_temperature_model_is_refused_at_once(
    open_ws, thermal
):
    # rows [t, x, y] of 12 samples are 36 values, whole rows of [t, x, y, temp_c] too: only
    # the frame's column count would tell. The declaration refuses the start instead, before
    # any frame is read.
    assert thermal.post("/v1/devices/T-1/models/2/activate", headers=ADMIN).status_code == 200
    t, axes, _ = thermal_samples(12)
    frame = binary_frame(0, t, axes)
    assert (len(frame) - wire.HEADER_BYTES) % (8 * 4) == 0  # the byte count would divide
    url = "/v1/devices/T-1/stream"
    with open_ws(thermal, url, headers=ADMIN) as ws:
        ws.send_json(
            {"type": "start", "axes": ["x", "y"], "format": "binary", "temperature": False}
        )
        error = expect_close(ws, 1008, 422)
    assert "uses temperature" in error["detail"] and "version 2" in error["detail"]
    # without a declaration the ready message says what a row is
    with open_ws(thermal, url, headers=ADMIN) as ws:
        ready = start(ws, format="binary")
        assert ready["columns_in"] == ["t_s", "x", "y", "temp_c"] and ready["temperature"]
        assert ready["columns_out"] == ["t_s", "x", "y"]


def test_a_stream_that_sends_temperature_to_a_model_without_it(open_ws, thermal):
    t, axes, temp = thermal_samples()
    body = {"t_s": t.tolist(), "axes": {a: v.tolist() for a, v in axes.items()}}
    r = thermal.post("/v1/devices/T-1/compensate", json=body, headers=ADMIN)
    expected = r.json()["axes"]
    with open_ws(thermal, "/v1/devices/T-1/stream", headers=ADMIN) as ws:
        ready = start(ws, format="binary", temperature=True)
        assert ready["model_version"] == 1 and ready["temperature"] is True
        assert ready["columns_in"] == ["t_s", "x", "y", "temp_c"]
        rows = np.column_stack([t, axes["x"], axes["y"], temp])
        ws.send_bytes(wire.encode(0, rows))
        out = parse_binary(ws.receive_bytes())[1]
    assert out[:, 1].tolist() == expected["x"] and out[:, 2].tolist() == expected["y"]


def test_an_activation_that_needs_columns_the_stream_does_not_send(open_ws, thermal):
    # v2 uses temperature: the stream without it stays on v1 and is told why, once; the
    # stream that declared temperature switches to v2, and back to v1 when v1 is active
    t, axes, temp = thermal_samples(60)
    url = "/v1/devices/T-1/stream"

    def json_rows(seq, with_temperature):
        sl = slice(10 * seq, 10 * seq + 10)
        frame = json_frame(seq, t[sl], {a: v[sl] for a, v in axes.items()})
        if with_temperature:
            frame["temperature_c"] = temp[sl].tolist()
        return frame

    with open_ws(thermal, url, headers=ADMIN) as plain, open_ws(thermal, url, headers=ADMIN) as hot:
        assert start(plain)["columns_in"] == ["t_s", "x", "y"]
        assert start(hot, temperature=True)["columns_in"] == ["t_s", "x", "y", "temp_c"]
        for ws, warm in ((plain, False), (hot, True)):
            ws.send_json(json_rows(0, warm))
            assert ws.receive_json()["model_version"] == 1
        assert thermal.post("/v1/devices/T-1/models/2/activate", headers=ADMIN).status_code == 200
        plain.send_json(json_rows(1, False))
        notice = plain.receive_json()
        assert notice["type"] == "model" and notice["model_version"] == 1
        assert "uses temperature" in notice["detail"] and "version 2" in notice["detail"]
        out = plain.receive_json()
        assert out["type"] == "compensated" and out["seq"] == 1 and out["model_version"] == 1
        plain.send_json(json_rows(2, False))
        assert plain.receive_json()["type"] == "compensated"  # told once
        hot.send_json(json_rows(1, True))
        assert hot.receive_json() == {"type": "model", "model_version": 2}
        out = hot.receive_json()
        assert out["model_version"] == 2
        sl = slice(10, 20)
        body = {"t_s": t[sl].tolist(), "axes": {a: v[sl].tolist() for a, v in axes.items()}}
        body |= {"temperature_c": temp[sl].tolist(), "version": 2}
        r = thermal.post("/v1/devices/T-1/compensate", json=body, headers=ADMIN)
        assert out["x"] == r.json()["axes"]["x"]
        assert thermal.post("/v1/devices/T-1/models/1/activate", headers=ADMIN).status_code == 200
        hot.send_json(json_rows(2, True))
        assert hot.receive_json() == {"type": "model", "model_version": 1}
        assert hot.receive_json()["model_version"] == 1


@pytest.mark.parametrize("anchor_s", [None, 20.0])
def test_uncertainty_rides_with_every_answer_as_in_compensate(open_ws, trained, anchor_s):
    # JSON: an `uncertainty` map like the axes; binary: σ columns after the compensated
    # axes, named by ready.columns_out; the numbers of /compensate, in the stream's unit
    t, axes = samples()
    in_g = {a: v / 1000 for a, v in axes.items()}
    expected = batch(trained, t, in_g, anchor_s=anchor_s, unit="g", uncertainty=True)
    got = {"x": [], "y": []}
    with open_ws(trained, URL, headers=ADMIN) as ws:
        ready = start(ws, anchor_s=anchor_s, unit="g", uncertainty=True)
        assert ready["columns_out"] == ["t_s", "x", "y", "sigma_x", "sigma_y"]
        assert ready["columns_in"] == ["t_s", "x", "y"]
        for seq, lo in enumerate(range(0, len(t), 64)):
            sl = slice(lo, lo + 64)
            ws.send_json(json_frame(seq, t[sl], {a: v[sl] for a, v in in_g.items()}))
            out = ws.receive_json()
            assert set(out["uncertainty"]) == {"x", "y"}
            for a in got:
                got[a] += out["uncertainty"][a]
                assert len(out["uncertainty"][a]) == len(out[a])
    assert got == expected["uncertainty"]
    rows = []
    with open_ws(trained, URL, headers=ADMIN) as ws:
        ready = start(ws, anchor_s=anchor_s, unit="g", format="binary", uncertainty=True)
        assert ready["columns_out"] == ["t_s", "x", "y", "sigma_x", "sigma_y"]
        for seq, size in enumerate(itertools.cycle([10, 1, 100])):
            lo = sum(len(r) for r in rows)
            if lo >= len(t):
                break
            sl = slice(lo, lo + size)
            ws.send_bytes(binary_frame(seq, t[sl], {a: v[sl] for a, v in in_g.items()}))
            got_seq, block = wire.decode(ws.receive_bytes(), 5)
            assert got_seq == seq
            rows.append(block)
    rows = np.concatenate(rows)
    assert rows[:, 1].tolist() == expected["axes"]["x"]
    assert rows[:, 3].tolist() == expected["uncertainty"]["x"]
    assert rows[:, 4].tolist() == expected["uncertainty"]["y"]


def test_uncertainty_of_a_version_without_an_error_model(open_ws, trained):
    # asked at the start of a version that has none: 409, close 1008; a stream that asks
    # for it never switches to such a version (a `model` message says why), one that does
    # not switches as before
    old = add_legacy_version(trained, "S-1", activate=False)
    t, axes = samples(40)
    with open_ws(trained, URL, headers=ADMIN) as ws:
        ws.send_json({"type": "start", "axes": ["x"], "version": old, "uncertainty": True})
        message = expect_close(ws, 1008, 409)
    assert "no error model" in message["detail"]

    def frame(seq):
        sl = slice(10 * seq, 10 * seq + 10)
        return json_frame(seq, t[sl], {"x": axes["x"][sl]}, names=("x",))

    with open_ws(trained, URL, headers=ADMIN) as sure, open_ws(trained, URL, headers=ADMIN) as ws:
        for socket, asks in ((sure, True), (ws, False)):
            socket.send_json({"type": "start", "axes": ["x"], "uncertainty": asks})
            assert socket.receive_json()["model_version"] == 1
            socket.send_json(frame(0))
            assert socket.receive_json()["model_version"] == 1
        activated = trained.post(f"/v1/devices/S-1/models/{old}/activate", headers=ADMIN)
        assert activated.status_code == 200, activated.text
        sure.send_json(frame(1))
        notice = sure.receive_json()
        assert notice["type"] == "model" and notice["model_version"] == 1
        assert "no error model" in notice["detail"] and f"version {old}" in notice["detail"]
        out = sure.receive_json()
        assert out["model_version"] == 1 and len(out["uncertainty"]["x"]) == 10
        ws.send_json(frame(1))
        assert ws.receive_json() == {"type": "model", "model_version": old}
        assert ws.receive_json()["model_version"] == old
