"""Bad input on the WebSocket: every malformed thing a device could send, over a real server.

Each case opens its own stream on a real `drift serve`, sends its bad input and must get
its error message and close code (docs/api.md "Compensation" 5). A canary stream stays open on
the same server the whole time and must be answered after every case.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from service.streaming import wire
from tests.frames import binary_frame
from tests.trust.conftest import ADMIN, OWN
from tests.trust.helpers import samples, ws_url

CLOSE_NORMAL, CLOSE_UNSUPPORTED, CLOSE_INVALID = 1000, 1003, 1007
CLOSE_POLICY, CLOSE_TOO_BIG = 1008, 1009


def _start(**fields) -> str:
    return json.dumps({"type": "start", "axes": ["x", "y"], **fields})


def _samples(seq, t, x, y) -> str:
    return json.dumps({"type": "samples", "seq": seq, "t_s": list(t), "x": list(x), "y": list(y)})


T, AX = samples(n=64)
GOOD_JSON = _samples(0, T[:8].tolist(), AX["x"][:8].tolist(), AX["y"][:8].tolist())
GOOD_BIN = binary_frame(0, T[:8], {a: v[:8] for a, v in AX.items()})
HUGE = 2 * 1024 * 1024  # > settings.max_ws_frame_bytes (1 MiB)
DEEP = "[" * 1100 + "]" * 1100  # past orjson's depth limit and Python's recursion limit

# (name, start message or None for "send the first message as is", frames, close, status)
CASES = [
    ("binary where the start text is expected", None, [GOOD_BIN], CLOSE_UNSUPPORTED, 400),
    ("start that is not JSON", None, ["{start"], CLOSE_INVALID, 422),
    ("start that is a JSON list", None, ["[1, 2]"], CLOSE_INVALID, 422),
    ("start nested 1,100 deep", None, [DEEP], CLOSE_INVALID, 422),
    ("data nested 1,100 deep", _start(), [DEEP], CLOSE_INVALID, 422),
    ("first message not a start", None, [GOOD_JSON], CLOSE_UNSUPPORTED, 400),
    ("start with an unknown field", _start(colour="red"), [], CLOSE_INVALID, 422),
    ("start with an unknown axis name", _start(axes=["w"]), [], CLOSE_INVALID, 422),
    ("start with axes the model lacks", _start(axes=["z"]), [], CLOSE_POLICY, 422),
    ("start with no axes", _start(axes=[]), [], CLOSE_INVALID, 422),
    ("start with a bad format", _start(format="xml"), [], CLOSE_INVALID, 422),
    ("start with lsb but no scale", _start(unit="lsb"), [], CLOSE_INVALID, 422),
    ("start with a scale but not lsb", _start(unit="g", lsb_per_g=1000.0), [], CLOSE_INVALID, 422),
    ("start pinning a version that does not exist", _start(version=99), [], CLOSE_POLICY, 404),
    ("start with an unknown token", _start(token="drk_nope"), [], CLOSE_POLICY, 401),
    ("binary frame on a JSON stream", _start(), [GOOD_BIN], CLOSE_UNSUPPORTED, 400),
    ("text frame on a binary stream", _start(format="binary"), [GOOD_JSON], CLOSE_UNSUPPORTED, 400),
    ("unknown message type", _start(), ['{"type": "dance"}'], CLOSE_UNSUPPORTED, 400),
    ("data text not JSON", _start(), ["not json"], CLOSE_INVALID, 422),
    (
        "binary truncated inside the seq",
        _start(format="binary"),
        [GOOD_BIN[:5]],
        CLOSE_INVALID,
        422,
    ),
    ("binary empty", _start(format="binary"), [b""], CLOSE_INVALID, 422),
    ("binary truncated inside a row", _start(format="binary"), [GOOD_BIN[:-4]], CLOSE_INVALID, 422),
    (
        "binary rows 2 wide instead of 3",
        _start(format="binary"),
        [wire.encode(1, np.arange(1.0, 9.0).reshape(4, 2))],
        CLOSE_INVALID,
        422,
    ),
    (
        "binary rows 4 wide instead of 3",
        _start(format="binary"),
        [wire.encode(1, np.arange(1.0, 17.0).reshape(4, 4))],
        CLOSE_INVALID,
        422,
    ),
    (
        "JSON axis shorter than t_s",
        _start(),
        [_samples(0, [1, 2, 3], [0, 0], [0, 0, 0])],
        1007,
        422,
    ),
    ("JSON axis missing", _start(), ['{"type":"samples","seq":0,"t_s":[1],"x":[0]}'], 1007, 422),
    ("JSON values not numbers", _start(), [_samples(0, [1, 2], ["a", "b"], [0, 0])], 1007, 422),
    ("JSON nested rows", _start(), [_samples(0, [[1]], [[0]], [[0]])], 1007, 422),
    (
        "start with a key twice",
        None,
        ['{"type":"start","axes":["x","y"],"unit":"g","unit":"mg"}'],
        CLOSE_INVALID,
        422,
    ),
    (
        "JSON frame with an axis twice",
        _start(),
        ['{"type":"samples","seq":0,"t_s":[1,2],"x":[9,9],"y":[0,0],"x":[0,0]}'],
        CLOSE_INVALID,
        422,
    ),
    (
        "JSON frame with an axis twice, once escaped",
        _start(),
        ['{"type":"samples","seq":0,"t_s":[1,2],"x":[9,9],"y":[0,0],"\\u0078":[0,0]}'],
        CLOSE_INVALID,
        422,
    ),
    (
        "JSON NaN value",
        _start(),
        ['{"type":"samples","seq":0,"t_s":[1,2],"x":[0,NaN],"y":[0,0]}'],
        1007,
        422,
    ),
    (
        "JSON inf value",
        _start(),
        ['{"type":"samples","seq":0,"t_s":[1,2],"x":[0,Infinity],"y":[0,0]}'],
        1007,
        422,
    ),
    (
        "JSON inf time",
        _start(),
        ['{"type":"samples","seq":0,"t_s":[1,Infinity],"x":[0,0],"y":[0,0]}'],
        1007,
        422,
    ),
    (
        "binary NaN value",
        _start(format="binary"),
        [binary_frame(0, np.array([1.0, 2.0]), {"x": np.array([0, math.nan]), "y": np.zeros(2)})],
        CLOSE_INVALID,
        422,
    ),
    (
        "binary -inf value",
        _start(format="binary"),
        [binary_frame(0, np.array([1.0, 2.0]), {"x": np.array([0, -math.inf]), "y": np.zeros(2)})],
        CLOSE_INVALID,
        422,
    ),
    ("time backwards inside a frame", _start(), [_samples(0, [2, 1], [0, 0], [0, 0])], 1007, 422),
    ("time repeated inside a frame", _start(), [_samples(0, [1, 1], [0, 0], [0, 0])], 1007, 422),
    (
        "time backwards across frames",
        _start(),
        [_samples(0, [5, 6], [0, 0], [0, 0]), _samples(1, [3, 4], [0, 0], [0, 0])],
        CLOSE_INVALID,
        422,
    ),
    (
        "binary time backwards across frames",
        _start(format="binary"),
        [
            binary_frame(0, np.array([5.0, 6.0]), {"x": np.zeros(2), "y": np.zeros(2)}),
            binary_frame(1, np.array([3.0, 4.0]), {"x": np.zeros(2), "y": np.zeros(2)}),
        ],
        CLOSE_INVALID,
        422,
    ),
    ("negative seq", _start(), [_samples(-1, [1], [0], [0])], CLOSE_INVALID, 422),
    ("seq not an integer", _start(), [_samples("one", [1], [0], [0])], CLOSE_INVALID, 422),
    ("seq beyond uint64", _start(), [_samples(2**64, [1], [0], [0])], CLOSE_INVALID, 422),
    ("huge text frame", _start(), ["x" * HUGE], CLOSE_TOO_BIG, 413),
    ("huge binary frame", _start(format="binary"), [b"\0" * HUGE], CLOSE_TOO_BIG, 413),
    ("huge start message", None, [_start(token="t" * HUGE)], CLOSE_TOO_BIG, 413),
]


def _until_closed(ws, limit=20) -> tuple[list, int | None]:
    """Every message until the server closes; (messages, close code)."""
    got = []
    try:
        for _ in range(limit):
            got.append(ws.recv(timeout=10))
    except ConnectionClosed as closed:
        return got, closed.rcvd.code if closed.rcvd else None
    except TimeoutError:
        return got, None
    return got, None


class Canary:
    """A healthy JSON stream kept open next to the fuzz cases; `ping` sends it a frame."""

    def __init__(self, url: str) -> None:
        self.ws = connect(url, additional_headers=ADMIN, max_size=None, legacy=True)
        self.ws.send(_start())
        assert json.loads(self.ws.recv(timeout=10))["type"] == "ready"
        self.seq = 0
        self.t = 10.0

    def ping(self) -> float:
        self.seq += 1
        t = [self.t + 0.01 * i for i in range(4)]
        self.t += 1.0
        started = time.perf_counter()
        self.ws.send(_samples(self.seq, t, [0.1] * 4, [0.2] * 4))
        out = json.loads(self.ws.recv(timeout=10))
        assert out["type"] == "compensated" and out["seq"] == self.seq, out
        assert len(out["x"]) == 4 and all(math.isfinite(v) for v in out["x"])
        return time.perf_counter() - started


@pytest.fixture(scope="module")
def canary(trained_server):
    """A healthy stream on the API port; the cases run on both ports next to it."""
    c = Canary(ws_url(trained_server.url, OWN))
    yield c
    c.ws.close()


@pytest.mark.parametrize(
    ("name", "start", "frames", "code", "status"), CASES, ids=[c[0] for c in CASES]
)
def test_bad_stream_input_gets_its_close_code(
    trained_server, canary, tally, port, name, start, frames, code, status
):
    headers = {} if start and "token" in json.loads(start) else ADMIN
    url = ws_url(trained_server.base(port), OWN)
    with connect(url, additional_headers=headers, max_size=None) as ws:
        messages = []
        if start is not None:
            ws.send(start)
            first = ws.recv(timeout=10)
            messages.append(first)
        try:
            for frame in frames:
                ws.send(frame)
                if frame is not frames[-1]:
                    messages.append(ws.recv(timeout=10))  # a good frame's answer
        except ConnectionClosed:
            pass
        rest, got_code = _until_closed(ws)
        messages += rest
    errors = [json.loads(m) for m in messages if isinstance(m, str) and '"error"' in m]
    outcome = f"closed {got_code}" + (f" + error {errors[-1]['status']}" if errors else "")
    tally(f"ws fuzz: bad inputs ({port} port)", outcome)
    assert got_code == code, (name, messages, got_code)
    assert errors and errors[-1]["status"] == status and errors[-1]["detail"], (name, messages)
    latency = canary.ping()
    tally("ws fuzz: canary stream answered after a case", "answered")
    assert latency < 2.0


def test_out_of_order_seq_is_echoed_in_order(trained_server, canary, tally, port):
    """`seq` is the client's label: frames are answered in order, each with its own seq,
    whatever their order (time must still increase)."""
    seqs = [5, 3, 3, 9, 0, 2**64 - 1]
    t, ax = samples(n=6 * 8)
    with connect(ws_url(trained_server.base(port), OWN), additional_headers=ADMIN) as ws:
        ws.send(_start())
        assert json.loads(ws.recv(timeout=10))["type"] == "ready"
        for i, seq in enumerate(seqs):
            sl = slice(8 * i, 8 * i + 8)
            ws.send(_samples(seq, t[sl].tolist(), ax["x"][sl].tolist(), ax["y"][sl].tolist()))
            out = json.loads(ws.recv(timeout=10))
            assert out["type"] == "compensated" and out["seq"] == seq
            assert len(out["x"]) == 8
            tally("ws fuzz: out-of-order seq frames", "answered with their seq")
        ws.send('{"type": "stop"}')
        _, code = _until_closed(ws)
    assert code == CLOSE_NORMAL
    canary.ping()
    tally("ws fuzz: canary stream answered after a case", "answered")


def test_many_bad_streams_at_once_leave_good_ones_answered(trained_server, canary, tally, port):
    """20 bad streams open at the same time as 5 good ones: the good ones are all answered."""
    url = ws_url(trained_server.base(port), OWN)
    bad = [connect(url, additional_headers=ADMIN, legacy=True) for _ in range(20)]
    good = [Canary(url) for _ in range(5)]
    try:
        for i, ws in enumerate(bad):
            ws.send(_start(format="binary"))
            json.loads(ws.recv(timeout=10))
            ws.send(GOOD_BIN[: 8 + (i % 23)] if i % 2 else "text on binary")
        for g in good:
            g.ping()
            tally("ws fuzz: good streams next to 20 bad ones", "answered")
        for ws in bad:
            _, code = _until_closed(ws)
            tally("ws fuzz: 20 concurrent bad streams", f"closed {code}")
            assert code in (CLOSE_INVALID, CLOSE_UNSUPPORTED)
    finally:
        for ws in bad:
            ws.close()
        for g in good:
            g.ws.close()
    canary.ping()
