"""Strict JSON bodies and query strings, on SQLite and PostgreSQL.

A key given twice in any JSON body (a run upload, parsed as it streams in; `/compensate`
and training, parsed by the routes), a query parameter given twice, or nesting deeper than
any body needs is a 422 problem naming where, and stores or queues nothing: neither the
first value nor the second is taken. The same bodies with each key once still work.
"""

from __future__ import annotations

import importlib
import json
import logging
import pkgutil
import random
from typing import Any

import httpx
import numpy as np
import pytest
from fastapi import FastAPI, Query
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient

import service.api
from service.platform.strict_json import MAX_DEPTH, StrictJsonRoute, nesting_depth
from service.platform.strict_query import SingleValuedQuery
from tests.service.helpers import seed_device, train
from tests.trust.conftest import ADMIN

JSON = {**ADMIN, "Content-Type": "application/json"}
N = 64
_rng = np.random.default_rng(5)
RUN: dict[str, Any] = {
    "sample_rate_hz": 1.0,
    "t0_s": 5.0,
    "unit": "g",
    "axes": {a: (_rng.normal(0, 0.002, N)).round(6).tolist() for a in ("x", "y")},
    "reference": {"x": 0.0, "y": 0.0},
    "label": "line 3",
}

# (what is given twice, its place in the body, the first of its two values)
RUN_DUPLICATES = [
    ("axes", ("axes",), {"z": [0.5] * N}),
    ("an axis", ("axes", "x"), [0.5] * N),
    ("unit", ("unit",), "mg"),
    ("sample_rate_hz", ("sample_rate_hz",), 100.0),
    ("reference", ("reference",), {"x": 1.0, "y": 1.0}),
    ("a key in reference", ("reference", "y"), 1.0),
]
TRAINING = {"axes": ["x"], "params": {"method": "paper", "level": 3, "sigma": 2.0}}
TRAINING_DUPLICATES = [
    ("params", ("params",), {"method": "constant"}),
    ("a key in params", ("params", "level"), 2),
    ("axes", ("axes",), ["y"]),
]


def with_duplicate(body: dict, place: tuple[str, ...], first: Any) -> bytes:
    """`body` as JSON whose object at `place[:-1]` gives the key `place[-1]` twice: `first`,
    then its value in `body`."""
    *parents, key = place

    def render(value: Any, at: tuple[str, ...]) -> str:
        if not isinstance(value, dict):
            return json.dumps(value)
        items = [f"{json.dumps(k)}: {render(v, (*at, k))}" for k, v in value.items()]
        if at == tuple(parents):
            assert key in value, place
            items.insert(0, f"{json.dumps(key)}: {json.dumps(first)}")
        return "{" + ", ".join(items) + "}"

    return render(body, ()).encode()


def nested(depth: int, inner: str = "0") -> str:
    return "[" * depth + inner + "]" * depth


def _device(client, serial: str) -> dict:
    r = client.get(f"/v1/devices/{serial}", headers=ADMIN)
    assert r.status_code == 200, r.text
    return r.json()


def _refused(r, loc: list, words: str) -> None:
    assert r.status_code == 422, r.text[:500]
    assert r.headers["content-type"].startswith("application/problem+json")
    errors = r.json()["errors"]
    assert [e["loc"] for e in errors] == [loc], errors
    assert words in errors[0]["msg"], errors


# ------------------------------------------------------------------- duplicate keys


def _each_duplicate_refused(client, url, body, duplicates, what, row_counts, tally, unchanged):
    """POST `body` to `url` with each of `duplicates` given twice: 422 naming it, no row
    written, and `unchanged(name)` (the device's own counts) holding after each."""
    before = row_counts()
    for name, place, first in duplicates:
        r = client.post(url, content=with_duplicate(body, place, first), headers=JSON)
        tally(f"strict json: a key twice in {what}", str(r.status_code))
        _refused(r, ["body", *place], f"duplicate key {place[-1]!r}")
        assert row_counts() == before, f"{name}: wrote something"
        unchanged(name)


def test_a_key_twice_in_an_upload_stores_nothing(client, row_counts, tally):
    serial = "STRICT-1"
    assert client.post(f"/v1/devices/{serial}/runs", json=RUN, headers=ADMIN).status_code == 201
    device = _device(client, serial)

    def same_runs(name: str) -> None:
        assert _device(client, serial)["n_runs"] == device["n_runs"], name

    url = f"/v1/devices/{serial}/runs"
    _each_duplicate_refused(
        client, url, RUN, RUN_DUPLICATES, "an upload", row_counts, tally, same_runs
    )
    # each key once: the same content as the first upload
    same = client.post(f"/v1/devices/{serial}/runs", content=json.dumps(RUN), headers=JSON)
    assert same.status_code == 200, same.text


def test_a_key_twice_in_a_compensate_body(client, row_counts, tally):
    serial = "STRICT-2"
    seed_device(client, serial, axes=("x", "y"))
    assert train(client, serial).status_code == 201
    url = f"/v1/devices/{serial}/compensate"
    duplicates = [*RUN_DUPLICATES, ("version", ("version",), 1)]
    _each_duplicate_refused(
        client, url, {**RUN, "version": 1}, duplicates, "/compensate", row_counts, tally,
        lambda name: None,
    )  # fmt: skip
    ok = client.post(url, content=json.dumps(RUN), headers=JSON)
    assert ok.status_code == 200, ok.text
    assert ok.json()["unit"] == "g" and sorted(ok.json()["axes"]) == ["x", "y"]


def test_a_key_twice_in_a_training_request_trains_nothing(client, row_counts, tally):
    serial = "STRICT-3"
    seed_device(client, serial, axes=("x", "y"))
    device = _device(client, serial)

    def no_models(name: str) -> None:
        assert _device(client, serial)["n_models"] == device["n_models"] == 0, name

    url = f"/v1/devices/{serial}/models?wait=true"
    _each_duplicate_refused(
        client, url, TRAINING, TRAINING_DUPLICATES, "a training request", row_counts, tally,
        no_models,
    )  # fmt: skip


def test_every_duplicate_is_named(client):
    body = b'{"params": {"level": 2, "level": 3, "alpha": 2, "alpha": 3}, "axes": ["x"]}'
    r = client.post("/v1/devices/STRICT-4/models", content=body, headers=JSON)
    assert r.status_code == 422
    assert [e["loc"] for e in r.json()["errors"]] == [
        ["body", "params", "level"],
        ["body", "params", "alpha"],
    ]
    # the same key in two objects is no duplicate; a key spelled with an escape is the same
    fine = b'{"axes": {"x": [1, 2]}, "reference": {"x": 0}, "sample_rate_hz": 1}'
    assert client.post("/v1/devices/STRICT-4/runs", content=fine, headers=JSON).status_code == 201
    escaped = b'{"axes": {"x": [1, 2], "\\u0078": [1, 3]}, "sample_rate_hz": 1}'
    r = client.post("/v1/devices/STRICT-4/runs", content=escaped, headers=JSON)
    _refused(r, ["body", "axes", "x"], "duplicate key 'x'")
    r = client.post("/v1/devices/STRICT-4/compensate", content=escaped, headers=JSON)
    _refused(r, ["body", "axes", "x"], "duplicate key 'x'")


# ----------------------------------------------------------------- query parameters


def test_a_query_parameter_twice_is_422(client, row_counts, tally):
    serial = "STRICT-5"
    seed_device(client, serial, axes=("x",))
    csv = b"t_s,x\n0,0.1\n1,0.2\n2,0.3\n"
    csv_headers = {**ADMIN, "Content-Type": "text/csv"}
    cases = [
        ("post", f"/v1/devices/{serial}/runs?unit=mg&unit=g", csv, csv_headers, "unit"),
        ("post", f"/v1/devices/{serial}/runs?%75nit=g&unit=mg", csv, csv_headers, "unit"),
        ("post", f"/v1/devices/{serial}/runs?label=a&label=", csv, csv_headers, "label"),
        ("post", f"/v1/devices/{serial}/models?wait=true&wait=false", b"{}", JSON, "wait"),
        ("post", f"/v1/devices/{serial}/models/1/activate?force=1&force=1", None, ADMIN, "force"),
        ("get", "/v1/devices?limit=1&limit=2", None, ADMIN, "limit"),
        ("get", f"/v1/devices/{serial}/runs?limit=3&limit=3", None, ADMIN, "limit"),
        ("get", f"/v1/devices/{serial}/models?cursor=5&cursor=6", None, ADMIN, "cursor"),
        ("get", "/healthz?probe=1&probe=2", None, {}, "probe"),
    ]
    before = row_counts()
    for method, url, content, headers, name in cases:
        r = client.request(method, url, content=content, headers=headers)
        tally("strict query: a parameter twice", str(r.status_code))
        _refused(r, ["query", name], f"{name!r} given 2 times")
        assert row_counts() == before, url
    # once each: as before
    r = client.post(f"/v1/devices/{serial}/runs?unit=g&label=a", content=csv, headers=csv_headers)
    assert r.status_code == 201, r.text
    assert r.json()["unit"] == "g"
    assert client.get("/v1/devices?limit=1&q=STRICT", headers=ADMIN).status_code == 200


def test_only_array_parameters_may_repeat():
    """A parameter the OpenAPI document declares an array takes every value given; any
    other still takes one."""
    app = FastAPI()

    @app.get("/tags")
    def tags(tag: list[str] = Query(default=[]), page: int = 1) -> dict:  # noqa: B008
        return {"tag": tag, "page": page}

    app.add_middleware(SingleValuedQuery)
    with TestClient(app) as client:
        assert client.get("/tags?tag=a&tag=b&page=2").json() == {"tag": ["a", "b"], "page": 2}
        r = client.get("/tags?tag=a&page=1&page=2")
        _refused(r, ["query", "page"], "'page' given 2 times")


# ---------------------------------------------------------------------------- depth


def _kinds(serial: str) -> list[tuple[str, str, str]]:
    """(body kind, url, a JSON template with {} where deep JSON goes)."""
    return [
        ("upload", f"/v1/devices/{serial}/runs", '{"sample_rate_hz": 1, "axes": {"x": %s}}'),
        ("compensate", f"/v1/devices/{serial}/compensate", '{"axes": {"x": [1]}, "t_s": %s}'),
        ("training", f"/v1/devices/{serial}/models", '{"params": {"method": %s}}'),
        ("bare", f"/v1/devices/{serial}/compensate", "%s"),
    ]


def test_deep_nesting_is_422_before_parsing(client, row_counts, caplog, tally):
    serial = "STRICT-6"
    seed_device(client, serial, axes=("x",))
    caplog.set_level(logging.INFO)
    before = row_counts()
    for kind, url, template in _kinds(serial):
        for depth in (MAX_DEPTH + 1, 1_000, 100_000):
            r = client.post(url, content=(template % nested(depth)).encode(), headers=JSON)
            tally(f"strict json: nested {depth} deep", str(r.status_code))
            _refused(r, ["body"], f"nested deeper than {MAX_DEPTH} levels")
            assert row_counts() == before, (kind, depth)
        # unclosed, and inside an object: the same
        r = client.post(url, content=('{"a": ' * 5_000).encode(), headers=JSON)
        _refused(r, ["body"], f"nested deeper than {MAX_DEPTH} levels")
    # as deep as allowed: refused by the schema, not by the depth
    r = client.post(_kinds(serial)[1][1], content=nested(MAX_DEPTH).encode(), headers=JSON)
    assert r.status_code == 422 and "nested" not in r.text, r.text
    faults = [rec for rec in caplog.records if rec.levelno >= logging.ERROR or rec.exc_info]
    assert not faults, [rec.getMessage() for rec in faults]
    # brackets, quotes and backslashes inside a string are no nesting
    label = '[{"\\' * 40 + '"]'
    body = json.dumps({"sample_rate_hz": 1.0, "axes": {"x": [0.1, 0.2, 0.3]}, "label": label})
    r = client.post(f"/v1/devices/{serial}/runs", content=body, headers=JSON)
    assert r.status_code == 201 and r.json()["label"] == label, r.text[:500]
    r = client.post(f"/v1/devices/{serial}/compensate", content=body, headers=JSON)
    assert r.status_code == 409, r.text[:500]  # parsed: the device has no model to use


def _depth(value: Any) -> int:
    if isinstance(value, dict):
        return 1 + max(map(_depth, value.values()), default=0)
    if isinstance(value, list):
        return 1 + max(map(_depth, value), default=0)
    return 0


def test_nesting_depth_is_the_parsers():
    """`nesting_depth` of random documents, whose keys and strings are full of brackets,
    quotes and backslashes, is their depth, in ASCII and in UTF-8."""
    rng = random.Random(7)
    alphabet = '[]{}"\\ab\n/\u00e9\u2028'

    def text() -> str:
        return "".join(rng.choice(alphabet) for _ in range(rng.randint(0, 10)))

    def document(depth: int) -> Any:
        if depth == 0 or rng.random() < 0.2:
            return rng.choice([text(), 1.5, None, True])
        if rng.random() < 0.5:
            return [document(depth - 1), *(text() for _ in range(rng.randint(0, 2)))]
        return {text(): document(depth - 1), **{text(): text() for _ in range(rng.randint(0, 2))}}

    for _ in range(2_000):
        doc = document(rng.randint(0, 40))
        for ascii_only in (True, False):
            body = json.dumps(doc, ensure_ascii=ascii_only).encode()
            assert nesting_depth(body) == _depth(doc), body


@pytest.mark.parametrize(
    ("body", "depth"),
    [
        (b"", 0),
        (b'"[[["', 0),
        (b'["\\\\"]', 1),  # an escaped backslash, then the string ends
        (b'["\\"]"]', 1),  # an escaped quote: the string goes on past the bracket
        (b'["\\\\\\"[", []]', 2),
        (b"[[[", 3),  # never closed: as deep as a parser gets
        (b"[]]]][[[", 1),  # a parser stops at the first stray "]"
    ],
)
def test_nesting_depth_cases(body: bytes, depth: int):
    assert nesting_depth(body) == depth


def test_every_router_is_strict():
    """Every route of the service's routers parses its JSON body strictly (a router made
    without the route class would take duplicate keys again)."""
    routes = []
    for info in pkgutil.iter_modules(service.api.__path__):
        router = getattr(importlib.import_module(f"service.api.{info.name}"), "router", None)
        routes += [r for r in getattr(router, "routes", []) if isinstance(r, APIRoute)]
    assert routes and all(isinstance(r, StrictJsonRoute) for r in routes), [
        r.path for r in routes if not isinstance(r, StrictJsonRoute)
    ]


def test_a_real_server_refuses_them_cleanly(procs, sqlite_url, tally):
    """Through uvicorn: a refused query string answers before its body is read, the
    connection serves the next request, and no refusal leaves a traceback in the log."""
    proc = procs("serve", sqlite_url)
    csv = b"t_s,x\n" + b"".join(b"%d,0.1\n" % i for i in range(50_000))
    with httpx.Client(base_url=proc.url, headers=ADMIN, timeout=30) as http:
        for _ in range(3):  # the same connection each time
            r = http.post(
                "/v1/devices/REAL-1/runs?unit=g&unit=mg",
                content=csv,
                headers={"Content-Type": "text/csv"},
            )
            _refused(r, ["query", "unit"], "'unit' given 2 times")
            for depth in (MAX_DEPTH + 1, 100_000):
                deep = ('{"axes": {"x": [1]}, "t_s": ' + nested(depth) + "}").encode()
                r = http.post("/v1/devices/REAL-1/compensate", content=deep, headers=JSON)
                tally("strict json: real server, deep body", str(r.status_code))
                _refused(r, ["body"], "nested deeper")
            twice = with_duplicate(TRAINING, ("params", "level"), 2)
            r = http.post("/v1/devices/REAL-1/models", content=twice, headers=JSON)
            _refused(r, ["body", "params", "level"], "duplicate key 'level'")
        assert http.get("/v1/devices/REAL-1").status_code == 404  # nothing was stored
    log = proc.log()
    assert "Traceback" not in log and "RecursionError" not in log, log[-3000:]
