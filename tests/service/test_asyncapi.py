"""`/asyncapi.json`: a valid AsyncAPI 3 document, and real stream traffic, both ways, that
conforms to it (every text message to its payload schema, every binary frame to its
layout, every close code among the listed ones)."""

from __future__ import annotations

import itertools
import json
import struct
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from referencing import Registry, Resource
from referencing.jsonschema import DRAFT202012 as _DRAFT
from starlette.websockets import WebSocketDisconnect

from service.schemas.stream import CloseCode
from service.streaming import wire
from tests.service.helpers import ADMIN, seed_device, sim_runs, store_runs, train

SPEC = Path(__file__).parents[1] / "fixtures" / "asyncapi-3.0.0.schema.json"


@pytest.fixture
def document(client):
    r = client.get("/asyncapi.json")  # open, like /openapi.json
    assert r.status_code == 200
    return r.json()


class Contract:
    """The messages of an AsyncAPI document, by direction and `type`, as validators."""

    def __init__(self, document: dict) -> None:
        resource = Resource.from_contents(document, default_specification=_DRAFT)
        self.registry = Registry().with_resource("urn:asyncapi", resource)
        messages = document["components"]["messages"]
        self.text = {"client": {}, "server": {}}
        self.binary = {}
        for operation in document["operations"].values():
            sent_by = "client" if operation["action"] == "receive" else "server"
            self._add(sent_by, operation["messages"], messages)
            if "reply" in operation:
                self._add("server", operation["reply"]["messages"], messages)

    def _add(self, sent_by: str, refs: list[dict], messages: dict) -> None:
        for ref in refs:
            message = messages[ref["$ref"].rsplit("/", 1)[1]]
            if message["contentType"] == "application/octet-stream":
                self.binary[sent_by] = message["x-layout"]
                continue
            pointer = message["payload"]["$ref"]
            schema = self.registry.resolver().lookup(f"urn:asyncapi{pointer}").contents
            kind = schema["properties"]["type"]["const"]
            self.text[sent_by][kind] = jsonschema.Draft202012Validator(
                {"$ref": f"urn:asyncapi{pointer}"}, registry=self.registry
            )

    def check_text(self, sent_by: str, text: str) -> str:
        message = json.loads(text)  # strict JSON: no NaN or Infinity
        validator = self.text[sent_by].get(message.get("type"))
        assert validator is not None, f"{sent_by} sent an undocumented message: {text[:200]}"
        validator.validate(message)
        return message["type"]

    def check_binary(self, sent_by: str, frame: bytes, axes: list[str], temperature: bool):
        layout = self.binary[sent_by]
        # the document states the layout of service.streaming.wire: its header field by field
        # (seq, column count, reserved), then the rows
        header = layout["header"]
        assert layout["layout"] == wire.LAYOUT == 2
        assert [h["name"] for h in header] == ["seq", "columns", "reserved"]
        fmt = "<" + "".join(h["struct"].lstrip("<") for h in header)
        assert fmt == wire.HEADER.format and struct.calcsize(fmt) == wire.HEADER_BYTES == 12
        assert layout["rows"]["struct"] == wire.ROW_STRUCT == "<d"
        columns = 1 + len(axes) + (temperature and sent_by == "client")
        assert len(layout["rows"]["columns"]) == 3  # t_s, the axes, then temp_c or σ
        seq, count, reserved = struct.unpack_from(fmt, frame)
        assert (count, reserved) == (columns, 0)  # the header states the row's width
        assert wire.decode(frame, columns)[0] == seq
        return seq


def _ready(**fields) -> str:
    """A ready message, with `fields` (none: without binary_layout)."""
    message = {
        "type": "ready",
        "model_version": 1,
        "axes": ["x"],
        "unit": "mg",
        "lag_samples": 0,
        "temperature": False,
        "columns_in": ["t_s", "x"],
        "columns_out": ["t_s", "x"],
    }
    return json.dumps({**message, **fields})


class Recorder:
    """A test WebSocket that checks everything it carries against the contract."""

    def __init__(self, ws, contract: Contract) -> None:
        self.ws, self.contract = ws, contract
        self.axes: list[str] = []
        self.temperature = False
        self.seen: list[tuple[str, str]] = []

    def send(self, message: dict) -> None:
        text = json.dumps(message)
        self.seen.append(("client", self.contract.check_text("client", text)))
        if message["type"] == "start":
            self.axes = message["axes"]
        self.ws.send_text(text)

    def send_rows(self, seq: int, rows: np.ndarray) -> None:
        frame = wire.encode(seq, rows)
        assert self.contract.check_binary("client", frame, self.axes, self.temperature) == seq
        self.seen.append(("client", "binary"))
        self.ws.send_bytes(frame)

    def receive(self) -> dict | bytes:
        message = self.ws.receive()
        if message["type"] == "websocket.close":
            raise WebSocketDisconnect(message.get("code", 1000))
        if message.get("text") is not None:
            kind = self.contract.check_text("server", message["text"])
            self.seen.append(("server", kind))
            decoded = json.loads(message["text"])
            if kind == "ready":
                self.temperature = decoded["temperature"]
            return decoded
        self.contract.check_binary("server", message["bytes"], self.axes, self.temperature)
        self.seen.append(("server", "binary"))
        return message["bytes"]

    def closed_with(self, document: dict) -> int:
        with pytest.raises(WebSocketDisconnect) as closed:
            self.receive()
        code = closed.value.code
        assert str(code) in document["channels"]["stream"]["x-close-codes"]
        return code


def test_the_document_is_valid_asyncapi_3(document, client):
    spec = json.loads(SPEC.read_text())
    jsonschema.Draft7Validator(spec).validate(document)
    # and a broken one is not (the check can fail)
    broken = json.loads(json.dumps(document))
    broken["operations"]["openStream"]["action"] = "publish"
    assert list(jsonschema.Draft7Validator(spec).iter_errors(broken))
    # every $ref resolves
    registry = Registry().with_resource("urn:d", Resource.from_contents(document, _DRAFT))
    refs = _refs(document)
    assert len(refs) > 20
    for ref in refs:
        registry.resolver().lookup(f"urn:d{ref}")
    # the contract the traffic tests use refuses what the protocol does not allow
    contract = Contract(document)
    for sent_by, text in [
        ("server", '{"type": "compensated", "seq": 0, "t_s": []}'),  # no model_version
        (
            "server",
            '{"type": "ready", "model_version": 1, "axes": ["x"], "unit": "mg", '
            '"lag_samples": 0, "temperature": false, "extra": 1}',
        ),
        ("client", '{"type": "start", "axes": ["w"]}'),
        ("client", '{"type": "samples", "seq": -1, "t_s": []}'),
        # a ready message says the binary layout, and the only one is 2
        ("server", _ready()),
        ("server", _ready(binary_layout=1)),
    ]:
        with pytest.raises(jsonschema.ValidationError):
            contract.check_text(sent_by, text)
    assert contract.check_text("server", _ready(binary_layout=2)) == "ready"
    with pytest.raises(AssertionError):
        contract.check_text("client", '{"type": "compensated"}')  # not the client's to send
    codes = document["channels"]["stream"]["x-close-codes"]
    assert sorted(int(c) for c in codes) == sorted(int(c) for c in CloseCode)
    # both servers: the API port that served the document, and the data plane beside it
    servers = document["servers"]
    assert set(servers) == {"api", "dataPlane"}
    assert servers["api"]["host"] == "testserver" and servers["api"]["protocol"] == "ws"
    plane_port = client.app.state.data_plane.port
    assert servers["dataPlane"]["host"] == f"testserver:{plane_port}"
    assert servers["dataPlane"]["protocol"] == "ws"
    assert document["channels"]["stream"]["servers"] == [
        {"$ref": "#/servers/api"},
        {"$ref": "#/servers/dataPlane"},
    ]
    assert document["channels"]["stream"]["address"] == "/v1/devices/{serial}/stream"


def _refs(node) -> list[str]:
    if isinstance(node, dict):
        own = [node["$ref"]] if isinstance(node.get("$ref"), str) else []
        return own + [r for v in node.values() for r in _refs(v)]
    if isinstance(node, list):
        return [r for v in node for r in _refs(v)]
    return []


def _samples(n, seed=11, temperature=False):
    run = sim_runs(1, n_samples=n, axes=("x", "y"), seed=seed, temperature=temperature)[0]
    return 3.0 + np.asarray(run.t_s), {a: np.asarray(v) for a, v in run.axes.items()}, run


def test_json_traffic_conforms(open_ws, client, document):
    contract = Contract(document)
    seed_device(client, "S-1", axes=("x", "y"))
    assert train(client, "S-1").status_code == 201
    assert train(client, "S-1", {"activate": False, "params": {"sigma": 3.0}}).status_code == 201
    t, axes, _ = _samples(900)
    with open_ws(client, "/v1/devices/S-1/stream", headers=ADMIN) as ws:
        rec = Recorder(ws, contract)
        rec.send(
            {"type": "start", "axes": ["x", "y"], "denoise": "lag", "anchor_s": 20.0}
            | {"uncertainty": True}
        )
        assert rec.receive()["columns_out"] == ["t_s", "x", "y", "sigma_x", "sigma_y"]
        for seq, lo in enumerate(range(0, 800, 200)):
            sl = slice(lo, lo + 200)
            if seq == 2:
                r = client.post("/v1/devices/S-1/models/2/activate", headers=ADMIN)
                assert r.status_code == 200
            rec.send(
                {
                    "type": "samples",
                    "seq": seq,
                    "t_s": t[sl].tolist(),
                    **{a: v[sl].tolist() for a, v in axes.items()},
                }
            )
            answer = rec.receive()
            if answer["type"] == "model":
                answer = rec.receive()
            assert answer["seq"] == seq
            assert len(answer["uncertainty"]["y"]) == len(answer["y"])
        rec.send({"type": "flush", "seq": 99})
        assert rec.receive()["seq"] == 99
        sl = slice(800, 900)
        rec.send(
            {"type": "samples", "seq": 4, "t_s": t[sl].tolist()}
            | {a: v[sl].tolist() for a, v in axes.items()}
        )
        assert rec.receive()["seq"] == 4
        rec.send({"type": "stop"})
        assert rec.receive()["type"] == "compensated"  # what lag mode held back
        assert rec.closed_with(document) == 1000
    kinds = set(rec.seen)
    for expected in ("start", "samples", "flush", "stop"):
        assert ("client", expected) in kinds
    for expected in ("ready", "compensated", "model"):
        assert ("server", expected) in kinds


def test_binary_traffic_conforms_with_temperature(open_ws, client, document):
    contract = Contract(document)
    runs = sim_runs(3, axes=("x", "y"), temperature=True)
    store_runs(client.app, "T-1", runs, temperature=True)
    assert train(client, "T-1", {"params": {"method": "cubic"}}).status_code == 201
    t, axes, run = _samples(200, seed=12, temperature=True)
    with open_ws(client, "/v1/devices/T-1/stream", headers=ADMIN) as ws:
        rec = Recorder(ws, contract)
        rec.send({"type": "start", "axes": ["x", "y"], "format": "binary"})
        assert rec.receive()["temperature"] is True
        lo = 0
        for seq, size in zip(itertools.count(), (1, 10, 64, 125), strict=False):
            sl = slice(lo, lo + size)
            rows = np.column_stack([t[sl], axes["x"][sl], axes["y"][sl], run.temperature_c[sl]])
            rec.send_rows(seq, rows)
            answer = rec.receive()
            assert contract.check_binary("server", answer, ["x", "y"], True) == seq
            assert (len(answer) - wire.HEADER_BYTES) // 24 == size
            lo = sl.stop
        rec.send({"type": "flush"})
        assert isinstance(rec.receive(), bytes)
        rec.send({"type": "stop"})
        assert rec.closed_with(document) == 1000


@pytest.mark.parametrize(
    ("first", "then", "code"),
    [
        (
            {"type": "start", "axes": ["x"]},
            {"type": "samples", "seq": 0, "t_s": [2.0, 1.0], "x": [0.0, 0.0]},
            1007,
        ),
        (
            {"type": "start", "axes": ["x"], "format": "binary"},
            {"type": "samples", "seq": 0, "t_s": [1.0], "x": [0.0]},
            1003,
        ),
        ({"type": "start", "axes": ["z"]}, None, 1008),
    ],
    ids=["time going back", "text data in a binary stream", "an axis the model lacks"],
)
def test_faults_conform(open_ws, client, document, first, then, code):
    contract = Contract(document)
    seed_device(client, "S-1", axes=("x", "y"))
    assert train(client, "S-1").status_code == 201
    with open_ws(client, "/v1/devices/S-1/stream", headers=ADMIN) as ws:
        rec = Recorder(ws, contract)
        rec.send(first)
        if then is not None:
            assert rec.receive()["type"] == "ready"
            rec.send(then)
        assert rec.receive()["type"] == "error"
        assert rec.closed_with(document) == code


def test_the_servers_are_the_ports_that_answer():
    from service.api.asyncapi import asyncapi_document

    alone = asyncapi_document("example.org:8000")
    assert list(alone["servers"]) == ["api"]  # no data plane in this process
    assert alone["channels"]["stream"]["servers"] == [{"$ref": "#/servers/api"}]
    both = asyncapi_document("example.org:8000", secure=True, stream_port=8001)
    assert both["servers"]["dataPlane"]["host"] == "example.org:8001"
    assert {s["protocol"] for s in both["servers"].values()} == {"wss"}
    assert asyncapi_document("[::1]:8000", stream_port=9)["servers"]["dataPlane"]["host"] == (
        "[::1]:9"
    )
    assert "servers" not in asyncapi_document()  # no host: no server entry
