"""The data plane's socket (service.dataplane) where it does more than carry a
StreamSession's frames: routing, fragmented messages, control frames, bad UTF-8, the start's
time limit (on both ports), shutdown. The protocol itself is tests/service/test_stream.py,
run on both ports."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from bench.wsclient import OP_TEXT
from bench.wsclient import connect as raw_connect
from tests.frames import binary_frame, parse_binary
from tests.processes import wait_until
from tests.service.helpers import ADMIN, seed_device, train
from tests.streams import data_plane_base

URL = "/v1/devices/S-1/stream"
START = json.dumps({"type": "start", "axes": ["x"], "format": "binary"})


@pytest.fixture
def trained(client):
    seed_device(client, "S-1")
    assert train(client, "S-1").status_code == 201
    return client


def _open(client, **kwargs):
    return connect(data_plane_base(client.app) + URL, additional_headers=ADMIN, **kwargs)


def test_other_paths_are_404_before_the_upgrade(trained):
    base = data_plane_base(trained.app)
    for path in ("/", "/v1/devices/S-1", "/v1/devices/S-1/stream/x", "/healthz"):
        with pytest.raises(InvalidStatus) as refused:
            connect(base + path, additional_headers=ADMIN, open_timeout=5)
        assert refused.value.response.status_code == 404
    # a query string does not change the route
    with connect(base + URL + "?client=test", additional_headers=ADMIN) as ws:
        ws.send(START)
        assert json.loads(ws.recv(timeout=10))["type"] == "ready"


def test_fragmented_messages_are_one_message(trained):
    t = 5.0 + np.arange(40) / 100.0
    x = np.linspace(-1.0, 1.0, 40)
    frame = binary_frame(3, t, {"x": x}, names=("x",))
    with _open(trained) as ws:
        ws.send([START[:10], START[10:30], START[30:]])  # a text message in three frames
        assert json.loads(ws.recv(timeout=10))["columns_in"] == ["t_s", "x"]
        ws.send(frame)
        whole = ws.recv(timeout=10)
        ws.send([frame[:5], frame[5:200], frame[200:]])  # the same frame again, in 3 frames:
        error = json.loads(ws.recv(timeout=10))  # read whole, it is refused (time repeats)
        assert error["status"] == 422 and "strictly increasing" in error["detail"]
        with pytest.raises(ConnectionClosed) as closed:
            ws.recv(timeout=10)
        assert closed.value.rcvd.code == 1007
    seq, rows = parse_binary(whole, n_axes=1)
    assert seq == 3 and np.array_equal(rows[:, 0], t)
    with _open(trained) as ws:
        ws.send(START)
        ws.recv(timeout=10)
        ws.send([frame[:100], frame[100:]])
        assert ws.recv(timeout=10) == whole  # fragments give the bits of the whole frame


def test_ping_is_answered_and_a_client_close_is_echoed(trained):
    with _open(trained) as ws:
        ws.send(START)
        ws.recv(timeout=10)
        assert ws.ping(b"are you there").wait(5)
        assert trained.app.state.streams.total == 1
        ws.close(1000)
        assert ws.close_code == 1000  # the server's answer to our close
    wait_until(lambda: trained.app.state.streams.total == 0, 5, "the stream to be released")


def test_a_text_frame_that_is_not_utf8_closes_1007(trained):
    port = trained.app.state.data_plane.port

    async def run() -> tuple[list, int]:
        conn = await raw_connect(f"ws://127.0.0.1:{port}{URL}", ADMIN)
        conn.send(START.replace("binary", "json"))
        ready = json.loads(await conn.recv())
        conn._write(OP_TEXT, b'{"type": "samples", "seq": 0, "t_s": [1], "x": ["\xff"]}')
        error = json.loads(await conn.recv())
        return [ready, error], await asyncio.wait_for(conn.closed, 10)

    (ready, error), code = asyncio.run(run())
    assert ready["type"] == "ready"
    assert error["type"] == "error" and error["status"] == 422 and "UTF-8" in error["detail"]
    assert code == 1007


@pytest.mark.parametrize("port", ["api", "dataplane"])
def test_no_start_message_in_time_closes_1008(trained, open_ws, monkeypatch):
    import service.streaming.session as stream_session

    monkeypatch.setattr(stream_session, "START_TIMEOUT_S", 0.3)
    with open_ws(trained, URL, headers=ADMIN) as ws:
        message = ws.receive_json()  # nothing sent: the server gives up
        assert message["type"] == "error" and message["status"] == 408
        with pytest.raises(Exception) as closed:
            ws.receive_json()
        assert getattr(closed.value, "code", None) == 1008


def test_the_app_s_end_closes_the_data_plane_s_streams_1012(settings):
    from tests.service.helpers import make_client

    with make_client(settings) as c:
        seed_device(c, "S-1")
        assert train(c, "S-1").status_code == 201
        ws = connect(data_plane_base(c.app) + URL, additional_headers=ADMIN, legacy=True)
        ws.send(START)
        assert json.loads(ws.recv(timeout=10))["type"] == "ready"
    # leaving the block ran the lifespan's end: the stream got 1012 (reconnect)
    with pytest.raises(ConnectionClosed) as closed:
        ws.recv(timeout=10)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 1012
    ws.close()


def test_a_message_inside_a_fragmented_one_closes_1007(trained):
    from bench.wsclient import OP_BINARY, encode_frame

    port = trained.app.state.data_plane.port

    async def run() -> tuple[dict, int]:
        conn = await raw_connect(f"ws://127.0.0.1:{port}{URL}", ADMIN)
        conn.send(START)
        await conn.recv()
        # the first fragment of a binary message (fin clear), then a whole binary frame
        first = encode_frame(OP_BINARY, b"\\x00" * 8, b"abcd")
        conn.transport.write(bytes([first[0] & 0x7F]) + first[1:])
        conn.send(b"\\x00" * 8)
        error = json.loads(await conn.recv())
        return error, await asyncio.wait_for(conn.closed, 10)

    error, code = asyncio.run(run())
    assert error["status"] == 422 and "fragmented" in error["detail"]
    assert code == 1007
