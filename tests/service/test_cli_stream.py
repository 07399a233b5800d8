"""`drift stream`'s reconnect-and-resume, against scripted connections: what it resends,
the version it pins, when it gives up (the real failover is tests/e2e/test_balancer.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosedError, ConnectionClosedOK, InvalidStatus
from websockets.frames import Close
from websockets.http11 import Response

from service.cli import stream
from service.cli.stream import (
    Replay,
    backoff_s,
    replay,
    resume_start,
    should_reconnect,
    unanswered,
)


def closed(code: int | None) -> ConnectionClosedError:
    """What websockets raises when the peer closed with `code` (None: no close frame)."""
    return ConnectionClosedError(None if code is None else Close(code, ""), None)


def test_unanswered_keeps_order_and_skips_answers():
    assert unanswered(range(6), {0, 1, 3}) == [2, 4, 5]
    assert unanswered(range(3), set()) == [0, 1, 2]
    assert unanswered(range(3), {0, 1, 2}) == []


def test_resume_start_pins_the_answering_version():
    start = {"type": "start", "axes": ["x"], "version": None, "format": "json"}
    assert resume_start(start, [3, 4]) == {**start, "version": 4}
    assert resume_start({**start, "version": 2}, [2]) == {**start, "version": 2}
    assert start["version"] is None  # the first start message is left as it was


def test_backoff_doubles_then_caps():
    assert [backoff_s(a) for a in (1, 2, 3)] == [0.2, 0.4, 0.8]
    assert backoff_s(30) == 5.0


@pytest.mark.parametrize(
    ("exc", "expected"),
    [
        (closed(1012), True),  # uvicorn shutting down
        (closed(1001), True),
        (closed(None), True),  # dropped without a close frame (1006)
        (closed(1008), False),  # policy: key, serial, model
        (closed(1007), False),
        (InvalidStatus(Response(503, "Service Unavailable", Headers())), True),
        (InvalidStatus(Response(403, "Forbidden", Headers())), False),
        (ConnectionRefusedError(), True),
        (RuntimeError("server refused the stream"), False),
    ],
)
def test_should_reconnect(exc, expected):
    assert should_reconnect(exc) is expected


class Server:
    """Scripted connections: connection i answers frames until it has received the seq
    `drops[i]`, then fails the next receive with `close_codes[i]` (that frame unanswered)."""

    def __init__(self, drops: list[int], close_codes: list[int | None], version: int = 7):
        self.drops, self.close_codes, self.version = drops, close_codes, version
        self.starts: list[dict] = []
        self.frames: list[list[int]] = []  # the seqs each connection received
        self.notices: list[str] = []  # messages sent after each ready

    def connect(self, url, additional_headers, max_size):
        return Connection(self, len(self.starts))


class Connection:
    def __init__(self, server: Server, index: int) -> None:
        self.server, self.index = server, index
        self.outbox: list[str] = []
        self.dropping = False
        self.uncertainty = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def send(self, text: str) -> None:
        doc = json.loads(text)
        if doc["type"] == "start":
            self.server.starts.append(doc)
            self.uncertainty = doc.get("uncertainty", False)
            self.server.frames.append([])
            version = doc["version"] or self.server.version
            columns = ["t_s", *doc["axes"]] + (["temp_c"] if doc["temperature"] else [])
            ready = {"type": "ready", "model_version": version, "columns_in": columns}
            self.outbox.append(json.dumps(ready))
            self.outbox.extend(self.server.notices)
        elif doc["type"] == "samples":
            self.server.frames[self.index].append(doc["seq"])
            drops = self.server.drops
            if self.index < len(drops) and doc["seq"] == drops[self.index]:
                self.dropping = True
                return
            out = {"type": "compensated", "seq": doc["seq"], "t_s": doc["t_s"]}
            if self.uncertainty:  # σ grows with time, as the random-walk tail's
                out["uncertainty"] = {"x": [0.1 + t for t in doc["t_s"]]}
            self.outbox.append(json.dumps({**out, "x": [2 * v for v in doc["x"]]}))

    def recv(self):
        if self.dropping:
            raise closed(self.server.close_codes[self.index])
        if not self.outbox:  # after stop: the server closes normally
            raise ConnectionClosedOK(Close(1000, ""), Close(1000, ""), True)
        return self.outbox.pop(0)


@pytest.fixture
def data() -> Replay:
    t = np.arange(40) * 0.01
    return Replay(t, {"x": np.arange(40.0)}, None, "mg")


@pytest.fixture(autouse=True)
def no_backoff(monkeypatch):
    monkeypatch.setattr(stream, "backoff_s", lambda attempt: 0.0)


def test_replay_resends_unanswered_frames_on_the_same_version(data):
    server = Server(drops=[3, 5], close_codes=[1012, None])
    result = replay("ws://lb", "t", data, unit="mg", frame=4, connect=server.connect)

    assert result.reconnects == 2
    assert server.frames == [[0, 1, 2, 3], [3, 4, 5], [5, 6, 7, 8, 9]]
    assert result.answered == list(range(10))  # each frame answered once, in order
    assert [s["version"] for s in server.starts] == [None, 7, 7]
    assert result.versions == [7]
    assert np.array_equal(np.concatenate(result.t_s), data.t_s)
    assert np.array_equal(np.concatenate(result.out["x"]), 2 * data.axes["x"])
    assert result.frames == 10 and result.samples_sent == 40


def test_replay_keeps_a_pinned_version(data):
    server = Server(drops=[1], close_codes=[1001])
    result = replay("ws://lb", "t", data, unit="mg", frame=8, version=2, connect=server.connect)
    assert [s["version"] for s in server.starts] == [2, 2]
    assert result.versions == [2] and result.answered == list(range(5))


def test_replay_gives_up_after_its_retries(data):
    # answers frames 0 and 1, then every connection drops on frame 2
    server = Server(drops=[2, 2, 2, 2], close_codes=[1012] * 4)
    with pytest.raises(ConnectionClosedError):
        replay("ws://lb", "t", data, unit="mg", frame=4, retries=2, connect=server.connect)
    assert len(server.starts) == 3  # the stream, then two reconnects


def test_replay_does_not_retry_a_refusal(data):
    server = Server(drops=[1], close_codes=[1008])
    with pytest.raises(ConnectionClosedError):
        replay("ws://lb", "t", data, unit="mg", frame=4, connect=server.connect)
    assert len(server.starts) == 1

    def refused(url, additional_headers, max_size):
        raise ConnectionRefusedError(111, "Connection refused")

    with pytest.raises(ConnectionRefusedError):  # never opened: the URL is wrong
        replay("ws://nowhere", "t", data, unit="mg", connect=refused)


def test_replay_declares_its_columns_and_warns_when_a_version_is_refused(data, capsys):
    server = Server(drops=[], close_codes=[])
    detail = "stays on model version 7: version 8 is active, but it uses temperature"
    server.notices = [json.dumps({"type": "model", "model_version": 7, "detail": detail})]
    result = replay("ws://lb", "t", data, unit="mg", frame=4, connect=server.connect)
    assert server.starts[0]["temperature"] is False  # the CSV has no temperature
    assert result.versions == [7] and result.answered == list(range(10))
    assert detail in capsys.readouterr().err


def test_replay_with_uncertainty_reports_sigma(data):
    server = Server(drops=[3], close_codes=[1012])
    result = replay(
        "ws://lb", "t", data, unit="mg", frame=4, uncertainty=True, connect=server.connect
    )
    assert all(s["uncertainty"] is True for s in server.starts)  # and on reconnecting
    assert np.array_equal(np.concatenate(result.sigma["x"]), 0.1 + data.t_s)
    report = stream.summary(data, result, "mg")
    assert "uncertainty: the 1-σ" in report and "first 0.1  median" in report
    assert not replay("ws://lb", "t", data, unit="mg", connect=Server([], []).connect).sigma


def test_a_binary_replay_refuses_a_server_of_another_layout(data):
    # the scripted server's ready has no binary_layout: its frames would be misread
    server = Server(drops=[], close_codes=[])
    with pytest.raises(RuntimeError, match="binary frames are layout None, this client's 2"):
        replay("ws://lb", "t", data, unit="mg", fmt="binary", connect=server.connect)
    assert len(server.starts) == 1 and server.frames == [[]]  # nothing sent, not retried
