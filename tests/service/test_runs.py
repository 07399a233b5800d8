"""Runs: upload (JSON/CSV), dedup, list, get, samples envelope, delete; every bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

BODY = {
    "sample_rate_hz": 1.0,
    "t0_s": 0.0,
    "t_s": None,
    "unit": "mg",
    "lsb_per_g": None,
    "axes": {"x": [0.1, 0.3], "y": [-0.2, 0.0]},
    "reference": {"x": 0.0, "y": 0.0},
    "temperature_c": 24.5,
    "label": "line 3",
    "recorded_at": "2026-12-01T08:00:00Z",
}


def test_upload_json_201(client, upload_run, row_counts):
    r = upload_run(client, "DEV-1", BODY)
    assert r.status_code == 201, r.text
    run = r.json()
    assert r.headers["location"] == f"/v1/devices/DEV-1/runs/{run['id']}"
    assert run["serial"] == "DEV-1"
    assert run["n_samples"] == 2
    assert run["duration_s"] == 1.0
    assert run["axes"] == ["x", "y"]
    assert len(run["sha256"]) == 64
    assert run["stats"]["x"]["mean_mg"] == pytest.approx(0.2)
    assert run["stats"]["x"]["std_mg"] == pytest.approx(0.1)
    assert run["stats"]["y"]["max_abs_mg"] == pytest.approx(0.2)
    assert run["has_temperature"] is True
    assert run["created_at"].endswith("Z") or "+00:00" in run["created_at"]
    assert row_counts()["runs"] == 1 and row_counts()["run_data"] == 1


def test_stats_use_reference_and_unit(client, upload_run):
    body = {
        "t_s": [0, 1, 3],
        "unit": "g",
        "axes": {"z": [1.001, 1.003, 0.999]},
        "reference": {"z": 1.0},
    }
    run = upload_run(client, "DEV-1", body).json()
    assert run["duration_s"] == 3.0
    drift = np.array([1.0, 3.0, -1.0])
    assert run["stats"]["z"]["mean_mg"] == pytest.approx(drift.mean())
    assert run["stats"]["z"]["std_mg"] == pytest.approx(drift.std())
    assert run["stats"]["z"]["max_abs_mg"] == pytest.approx(3.0)


def test_lsb_unit(client, upload_run):
    body = {"sample_rate_hz": 2, "unit": "lsb", "lsb_per_g": 1800, "axes": {"x": [18, -18]}}
    run = upload_run(client, "DEV-1", body).json()
    assert run["stats"]["x"]["max_abs_mg"] == pytest.approx(10.0)
    assert run["duration_s"] == 0.5


def test_duplicate_returns_200_and_stores_once(client, upload_run, row_counts):
    first = upload_run(client, "DEV-1", BODY)
    second = upload_run(client, "DEV-1", {**BODY, "label": "other label"})
    assert first.status_code == 201 and second.status_code == 200
    assert second.json()["id"] == first.json()["id"]
    assert row_counts()["runs"] == 1
    # same content on another device is another run
    assert upload_run(client, "DEV-2", BODY).status_code == 201


def test_json_and_csv_hash_alike(client, upload_run, admin_headers):
    t = [0.0, 0.5, 1.25]
    body = {
        "t_s": t,
        "axes": {"x": [0.1, 0.2, 0.3], "y": [1.0, 2.0, 3.5]},
        "temperature_c": [20.0, 20.5, 21.0],
        "reference": {"y": 1.0},
    }
    j = upload_run(client, "DEV-1", body)
    assert j.status_code == 201
    csv = "t_s,x,y,temp_c\r\n" + "".join(
        f"{t[i]!r},{body['axes']['x'][i]!r},{body['axes']['y'][i]!r},{body['temperature_c'][i]!r}\r\n"
        for i in range(3)
    )
    c = client.post(
        "/v1/devices/DEV-1/runs?reference_y=1.0",
        content=csv,
        headers={**admin_headers, "Content-Type": "text/csv; charset=utf-8"},
    )
    assert c.status_code == 200, c.text
    assert c.json()["sha256"] == j.json()["sha256"]
    assert c.json()["id"] == j.json()["id"]


def test_csv_upload(client, admin_headers):
    csv = "t_s,z\n10,1\n11,2\n12,3\n"
    r = client.post(
        "/v1/devices/DEV-9/runs?unit=g&label=csv%20run",
        content=csv,
        headers={**admin_headers, "Content-Type": "text/csv"},
    )
    assert r.status_code == 201, r.text
    run = r.json()
    assert run["axes"] == ["z"] and run["n_samples"] == 3 and run["unit"] == "g"
    assert run["label"] == "csv run" and run["duration_s"] == 2.0
    assert run["stats"]["z"]["mean_mg"] == pytest.approx(2000.0)
    assert run["has_temperature"] is False


BAD_JSON = [
    ("both timings", {"sample_rate_hz": 1, "t_s": [0, 1], "axes": {"x": [1, 2]}}),
    ("no timing", {"axes": {"x": [1, 2]}}),
    ("unequal lengths", {"sample_rate_hz": 1, "axes": {"x": [1, 2], "y": [1]}}),
    ("unknown axis", {"sample_rate_hz": 1, "axes": {"w": [1, 2]}}),
    ("no axes", {"sample_rate_hz": 1, "axes": {}}),
    ("empty axis", {"sample_rate_hz": 1, "axes": {"x": []}}),
    ("unknown unit", {"sample_rate_hz": 1, "unit": "furlong", "axes": {"x": [1]}}),
    ("lsb without lsb_per_g", {"sample_rate_hz": 1, "unit": "lsb", "axes": {"x": [1]}}),
    ("lsb_per_g without lsb", {"sample_rate_hz": 1, "lsb_per_g": 10, "axes": {"x": [1]}}),
    (
        "negative lsb_per_g",
        {"sample_rate_hz": 1, "unit": "lsb", "lsb_per_g": -1, "axes": {"x": [1]}},
    ),
    ("time not increasing", {"t_s": [0, 2, 1], "axes": {"x": [1, 2, 3]}}),
    ("time repeated", {"t_s": [0, 1, 1], "axes": {"x": [1, 2, 3]}}),
    ("t_s length", {"t_s": [0, 1], "axes": {"x": [1, 2, 3]}}),
    ("t0_s with t_s", {"t_s": [0, 1], "t0_s": 5, "axes": {"x": [1, 2]}}),
    ("zero rate", {"sample_rate_hz": 0, "axes": {"x": [1, 2]}}),
    ("reference of missing axis", {"sample_rate_hz": 1, "axes": {"x": [1]}, "reference": {"y": 0}}),
    ("temperature length", {"sample_rate_hz": 1, "axes": {"x": [1, 2]}, "temperature_c": [20]}),
    ("string value", {"sample_rate_hz": 1, "axes": {"x": [1, "a"]}}),
    ("extra field", {"sample_rate_hz": 1, "axes": {"x": [1]}, "colour": "red"}),
    ("bad recorded_at", {"sample_rate_hz": 1, "axes": {"x": [1]}, "recorded_at": "yesterday"}),
    # the bounds the schema states, which keep every derived number finite
    ("reading out of range", {"sample_rate_hz": 1, "axes": {"x": [1, 2e9]}}),
    ("reference out of range", {"sample_rate_hz": 1, "axes": {"x": [1]}, "reference": {"x": 1e10}}),
    ("time out of range", {"t_s": [0, 2e9], "axes": {"x": [1, 2]}}),
    ("below absolute zero", {"sample_rate_hz": 1, "axes": {"x": [1]}, "temperature_c": -300}),
    ("rate too high", {"sample_rate_hz": 1e6, "axes": {"x": [1, 2]}}),
    (
        "lsb_per_g too small",
        {"sample_rate_hz": 1, "unit": "lsb", "lsb_per_g": 1e-300, "axes": {"x": [1]}},
    ),
]


@pytest.mark.parametrize("case,body", BAD_JSON, ids=[c for c, _ in BAD_JSON])
def test_bad_json_422_writes_nothing(client, upload_run, row_counts, case, body):
    before = row_counts()
    r = upload_run(client, "DEV-1", body)
    assert r.status_code == 422, (case, r.text)
    assert r.headers["content-type"] == "application/problem+json"
    problem = r.json()
    assert problem["status"] == 422 and problem["title"] and problem["detail"]
    assert problem["errors"] and all({"loc", "msg"} <= set(e) for e in problem["errors"])
    assert row_counts() == before


@pytest.mark.parametrize(
    "raw",
    [
        '{"sample_rate_hz": 1, "axes": {"x": [1, NaN]}}',
        '{"sample_rate_hz": 1, "axes": {"x": [1, Infinity]}}',
        '{"sample_rate_hz": 1, "axes": {"x": [1, -Infinity]}}',
        '{"t_s": [0, NaN], "axes": {"x": [1, 2]}}',
        '{"sample_rate_hz": 1, "axes": {"x": [1, 2]}, "reference": {"x": NaN}}',
        '{"sample_rate_hz": 1, "axes": {"x": [1, 2]}, "temperature_c": NaN}',
        '{"sample_rate_hz": 1, "axes": {"x": [1, 2]}, "temperature_c": [1, Infinity]}',
        '{"sample_rate_hz": 1, "axes": {"x": [1, 1e999]}}',
        '{"sample_rate_hz": 1, "axes": {"x": [1, 2]',
        "not json",
        "",
        "[]",
    ],
)
def test_non_finite_and_malformed_json(client, admin_headers, row_counts, raw):
    before = row_counts()
    r = client.post(
        "/v1/devices/DEV-1/runs",
        content=raw,
        headers={**admin_headers, "Content-Type": "application/json"},
    )
    assert r.status_code == 422, r.text
    assert r.json()["errors"]
    assert row_counts() == before


@pytest.mark.parametrize(
    ("field", "token", "place"),
    [
        ("axes", "NaN", "axes.x[17]"),
        ("axes", '"NaN"', "axes.x[17]"),
        ("axes", "-Infinity", "axes.x[17]"),
        ("axes", '"Infinity"', "axes.x[17]"),
        ("t_s", "NaN", "t_s[17]"),
        ("t_s", '"NaN"', "t_s[17]"),
    ],
)
def test_a_non_finite_number_is_named_with_its_place(
    client, admin_headers, row_counts, field, token, place
):
    """A user's NaN, as a JSON literal or as a string, is named where it is, in our words:
    never the parser's ("lexical error…") nor a bound it happens to break."""
    values = ", ".join(["1.5"] * 17 + [token, "2.5"])
    times = ", ".join(str(i) for i in range(19))
    body = (
        f'{{"t_s": [{values if field == "t_s" else times}], '
        f'"axes": {{"x": [{values if field == "axes" else times}]}}}}'
    )
    before = row_counts()
    for path in ("/v1/devices/DEV-1/runs", "/v1/devices/DEV-1/compensate"):
        r = client.post(
            path, content=body, headers={**admin_headers, "Content-Type": "application/json"}
        )
        assert r.status_code == 422, r.text
        assert r.headers["content-type"].startswith("application/problem+json")
        problem = r.json()
        assert problem["detail"].startswith(f"{place}: not a finite number"), problem
        assert "lexical" not in r.text and "less than or equal" not in r.text
    assert row_counts() == before


BAD_CSV = [
    ("no header", "0,1\n1,2\n"),
    ("unknown axis", "t_s,w\n0,1\n"),
    ("duplicate axis", "t_s,x,x\n0,1,2\n"),
    ("header only", "t_s,x\n"),
    ("ragged", "t_s,x,y\n0,1,2\n1,2\n"),
    ("too many values", "t_s,x\n0,1,2\n1,2,3\n"),
    ("not a number", "t_s,x\n0,1\n1,abc\n"),
    ("empty cell", "t_s,x\n0,1\n1,\n"),
    ("nan", "t_s,x\n0,1\n1,nan\n"),
    ("inf", "t_s,x\n0,inf\n1,1\n"),
    ("time backwards", "t_s,x\n1,1\n0,1\n"),
    ("header has spaces only", "t_s,  \n0,1\n"),
    ("comment-like", "t_s,x\n0,1\n#1,2\n"),
    ("empty", ""),
    ("reading out of range", "t_s,x\n0,1\n1,-3e9\n"),
    ("time out of range", "t_s,x\n0,1\n1e12,1\n"),
    ("temperature out of range", "t_s,x,temp_c\n0,1,20\n1,1,5000\n"),
]


@pytest.mark.parametrize("case,csv", BAD_CSV, ids=[c for c, _ in BAD_CSV])
def test_bad_csv_422(client, admin_headers, row_counts, case, csv):
    before = row_counts()
    r = client.post(
        "/v1/devices/DEV-1/runs",
        content=csv,
        headers={**admin_headers, "Content-Type": "text/csv"},
    )
    assert r.status_code == 422, (case, r.text)
    assert r.headers["content-type"] == "application/problem+json"
    assert row_counts() == before


def test_csv_bad_query_params(client, admin_headers, row_counts):
    before = row_counts()
    for query in ("unit=furlong", "unit=lsb", "lsb_per_g=-3&unit=lsb", "reference_y=1"):
        r = client.post(
            f"/v1/devices/DEV-1/runs?{query}",
            content="t_s,x\n0,1\n",
            headers={**admin_headers, "Content-Type": "text/csv"},
        )
        assert r.status_code == 422, (query, r.text)
    assert row_counts() == before


@pytest.mark.parametrize("ctype", ["text/plain", "application/xml", "multipart/form-data", None])
def test_wrong_content_type_415(client, admin_headers, row_counts, ctype):
    before = row_counts()
    headers = dict(admin_headers)
    if ctype:
        headers["Content-Type"] = ctype
    r = client.post("/v1/devices/DEV-1/runs", content=json.dumps(BODY), headers=headers)
    assert r.status_code == 415
    assert r.json()["status"] == 415
    assert row_counts() == before


def test_oversized_body_413(client, admin_headers, row_counts, app):
    before = row_counts()
    limit = app.state.settings.max_body_bytes
    big = b"t_s,x\n" + b"0,1\n" * (limit // 4 + 1)
    r = client.post(
        "/v1/devices/DEV-1/runs", content=big, headers={**admin_headers, "Content-Type": "text/csv"}
    )
    assert r.status_code == 413
    assert r.headers["content-type"] == "application/problem+json"
    assert row_counts() == before


def test_streamed_body_over_limit_413(settings, row_counts, admin_headers):
    """No Content-Length: the middleware counts the streamed bytes."""
    from fastapi.testclient import TestClient

    from service.app import create_app

    app = create_app(settings.model_copy(update={"max_body_bytes": 1000}))

    def chunks():
        yield b"t_s,x\n"
        for i in range(200):
            yield f"{i},1\n".encode() * 5

    with TestClient(app) as c:
        r = c.post(
            "/v1/devices/DEV-1/runs",
            content=chunks(),
            headers={**admin_headers, "Content-Type": "text/csv"},
        )
    assert r.status_code == 413, r.text
    assert r.json()["status"] == 413
    assert row_counts()["runs"] == 0


def test_sample_limit_413(settings, row_counts, admin_headers):
    from fastapi.testclient import TestClient

    from service.app import create_app

    app = create_app(settings.model_copy(update={"max_samples_per_run": 3}))
    with TestClient(app) as c:
        r = c.post(
            "/v1/devices/DEV-1/runs",
            json={"sample_rate_hz": 1, "axes": {"x": [1] * 4}},
            headers=admin_headers,
        )
        assert r.status_code == 413
        ok = c.post(
            "/v1/devices/DEV-1/runs",
            json={"sample_rate_hz": 1, "axes": {"x": [1] * 3}},
            headers=admin_headers,
        )
        assert ok.status_code == 201
    assert row_counts()["runs"] == 1


@pytest.mark.parametrize("serial", ["-bad", "a" * 65, "bad%20serial", "_x", "x!y"])
def test_bad_serial_422(client, upload_run, row_counts, serial):
    before = row_counts()
    r = upload_run(client, serial, BODY)
    assert r.status_code in (404, 422), r.text
    assert r.headers["content-type"] == "application/problem+json"
    assert row_counts() == before


def test_auth_on_upload(client, upload_run, make_key, row_counts):
    read = make_key(["read"])
    line3 = make_key(["runs:write", "read"], serial_pattern="LINE3-*")
    before = row_counts()
    r = upload_run(client, "DEV-1", BODY, headers={})
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    r = upload_run(client, "DEV-1", BODY, headers={"Authorization": "Bearer nope"})
    assert r.status_code == 401
    r = upload_run(client, "DEV-1", BODY, headers={"Authorization": f"Bearer {read}"})
    assert r.status_code == 403
    r = upload_run(client, "LINE4-1", BODY, headers={"Authorization": f"Bearer {line3}"})
    assert r.status_code == 403
    assert row_counts() == before
    r = upload_run(client, "LINE3-1", BODY, headers={"Authorization": f"Bearer {line3}"})
    assert r.status_code == 201


def test_list_and_get(client, upload_run, admin_headers):
    ids = []
    for i in range(5):
        body = {"sample_rate_hz": 1, "axes": {"x": [float(i), 1.0]}}
        ids.append(upload_run(client, "DEV-1", body).json()["id"])
    seen, cursor = [], None
    while True:
        url = "/v1/devices/DEV-1/runs?limit=2" + (f"&cursor={cursor}" if cursor else "")
        page = client.get(url, headers=admin_headers).json()
        assert len(page["items"]) <= 2
        seen += [r["id"] for r in page["items"]]
        cursor = page["next_cursor"]
        if cursor is None:
            break
    assert seen == ids
    r = client.get(f"/v1/devices/DEV-1/runs/{ids[2]}", headers=admin_headers)
    assert r.status_code == 200 and r.json()["id"] == ids[2]
    default = client.get("/v1/devices/DEV-1/runs", headers=admin_headers).json()
    assert len(default["items"]) == 5 and default["next_cursor"] is None


def test_list_errors(client, upload_run, admin_headers):
    upload_run(client, "DEV-1", BODY)
    assert client.get("/v1/devices/NOPE/runs", headers=admin_headers).status_code == 404
    for query in ("limit=0", "limit=501", "limit=x", "cursor=%%%", "cursor=bm9wZQ", "cursor=1.xyz"):
        r = client.get(f"/v1/devices/DEV-1/runs?{query}", headers=admin_headers)
        assert r.status_code == 422, query
        assert r.json()["errors"]
    assert client.get("/v1/devices/DEV-1/runs?limit=500", headers=admin_headers).status_code == 200
    r = client.get(f"/v1/devices/DEV-1/runs/{'0' * 32}", headers=admin_headers)
    assert r.status_code == 404 and r.json()["status"] == 404
    assert client.get("/v1/devices/DEV-1/runs/0123", headers=admin_headers).status_code == 422
    # any cursor of the stated format names a place in the list: a page, maybe empty
    far = client.get(
        f"/v1/devices/DEV-1/runs?cursor=9999999999999999.{'f' * 32}", headers=admin_headers
    )
    assert far.status_code == 200 and far.json() == {"items": [], "next_cursor": None}
    assert client.get("/v1/devices/DEV-1/runs").status_code == 401


def test_samples_plain_and_envelope(client, upload_run, admin_headers):
    n = 10_000
    x = np.sin(np.arange(n) / 50.0)
    body = {
        "sample_rate_hz": 10.0,
        "t0_s": 5.0,
        "unit": "g",
        "axes": {"x": x.tolist(), "y": (x * 0).tolist()},
    }
    run = upload_run(client, "DEV-1", body).json()
    url = f"/v1/devices/DEV-1/runs/{run['id']}/samples"
    r = client.get(url + "?axis=x&max_points=100", headers=admin_headers)
    assert r.status_code == 200, r.text
    s = r.json()
    assert s["downsampled"] is True and s["unit"] == "mg" and s["n_samples"] == n
    assert len(s["t_s"]) == len(s["min"]) == len(s["max"]) == 50
    assert s["t_s"][0] == 5.0
    assert min(s["min"]) == pytest.approx(x.min() * 1000)
    assert max(s["max"]) == pytest.approx(x.max() * 1000)
    assert all(lo <= hi for lo, hi in zip(s["min"], s["max"], strict=True))
    full = client.get(url + f"?axis=x&max_points={n}", headers=admin_headers).json()
    assert full["downsampled"] is False
    np.testing.assert_array_equal(np.array(full["values"]), x * 1000)  # lossless
    np.testing.assert_allclose(full["t_s"], 5.0 + np.arange(n) / 10.0)
    default = client.get(url, headers=admin_headers).json()
    assert default["axis"] == "x" and len(default["t_s"]) == 1000
    assert client.get(url + "?axis=z", headers=admin_headers).status_code == 404  # not in the run
    assert client.get(url + "?axis=q", headers=admin_headers).status_code == 422
    assert client.get(url + "?max_points=1", headers=admin_headers).status_code == 422
    r = client.get(f"/v1/devices/DEV-1/runs/{'0' * 32}/samples", headers=admin_headers)
    assert r.status_code == 404


def test_engine_run_roundtrip(client, upload_run):
    from service.platform.db import session_scope
    from service.platform.tables import RunData, RunRecord
    from service.upload.run_data import to_engine_run

    body = {
        "t_s": [0, 1, 2],
        "unit": "m/s2",
        "axes": {"x": [0.1, 0.2, 0.3]},
        "reference": {"x": 0.1},
        "temperature_c": 25,
    }
    rid = upload_run(client, "DEV-1", body).json()["id"]
    with session_scope(client.app.state.session_factory) as session:
        run = to_engine_run(session.get(RunRecord, rid), session.get(RunData, rid))
    assert run.run_id == rid
    np.testing.assert_allclose(run.axes["x"], np.array([0.1, 0.2, 0.3]) / 9.80665 * 1000)
    assert run.reference_mg["x"] == pytest.approx(0.1 / 9.80665 * 1000)
    np.testing.assert_array_equal(run.temperature_c, [25, 25, 25])
    np.testing.assert_allclose(run.drift("x"), (np.array([0, 0.1, 0.2])) / 9.80665 * 1000)


def test_delete(client, upload_run, admin_headers, make_key, row_counts):
    rid = upload_run(client, "DEV-1", BODY).json()["id"]
    writer = make_key(["runs:write", "read"])
    url = f"/v1/devices/DEV-1/runs/{rid}"
    assert client.delete(url, headers={"Authorization": f"Bearer {writer}"}).status_code == 403
    assert client.delete(url).status_code == 401
    assert client.delete(url, headers=admin_headers).status_code == 204
    assert row_counts()["runs"] == 0 and row_counts()["run_data"] == 0
    assert client.delete(url, headers=admin_headers).status_code == 404
    assert client.get(url, headers=admin_headers).status_code == 404
    # the same content may be uploaded again once deleted
    assert upload_run(client, "DEV-1", BODY).status_code == 201


def test_concurrent_duplicate_race(client, upload_run, row_counts):
    """Concurrent uploads of the same content: one 201, the rest 200, one row."""
    from concurrent.futures import ThreadPoolExecutor

    body = {"sample_rate_hz": 1, "axes": {"x": list(range(1000))}}
    with ThreadPoolExecutor(4) as pool:
        codes = sorted(pool.map(lambda _: upload_run(client, "RACE", body).status_code, range(4)))
    assert codes == [200, 200, 200, 201]
    assert row_counts()["runs"] == 1
