"""POST /v1/devices/{serial}/compensate: equals DriftModel.compensate on the artifact."""

from __future__ import annotations

import numpy as np
import pytest
from sqlalchemy import select

from models.drift import DriftModel
from service.platform.db import session_scope
from service.platform.tables import Device, ModelVersion
from tests.service.helpers import (
    ADMIN,
    add_legacy_version,
    seed_device,
    sim_runs,
    store_runs,
    train,
)


def artifact_model(client, serial: str, version: int) -> DriftModel:
    with session_scope(client.app.state.session_factory) as s:
        blob = s.scalars(
            select(ModelVersion.artifact)
            .join(Device)
            .where(Device.serial == serial, ModelVersion.version == version)
        ).one()
    return DriftModel.from_bytes(bytes(blob))


@pytest.fixture
def trained(client):
    seed_device(client, "C-1", axes=("x", "y"))
    assert train(client, "C-1").status_code == 201
    return artifact_model(client, "C-1", 1)


def _fresh(n=300, t0=5.0, axes=("x", "y")):
    run = sim_runs(1, n_samples=n, axes=axes, seed=7)[0]
    t = t0 + np.asarray(run.t_s)
    return t, {a: np.asarray(v) for a, v in run.axes.items()}


@pytest.mark.parametrize("denoise, anchor_s", [("off", None), ("off", 30.0), ("batch", None)])
def test_equals_the_engine_on_the_artifact(client, trained, denoise, anchor_s):
    t, axes = _fresh()
    body = {
        "t_s": t.tolist(),
        "axes": {a: v.tolist() for a, v in axes.items()},
        "denoise": denoise,
        "anchor_s": anchor_s,
    }
    r = client.post("/v1/devices/C-1/compensate", json=body, headers=ADMIN)
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["model_version"] == 1 and out["unit"] == "mg" and out["t_s"] == t.tolist()
    expected = trained.compensate(t, axes, anchor_s=anchor_s, denoise=denoise)
    for a in ("x", "y"):
        assert np.array_equal(np.asarray(out["axes"][a]), expected[a])


def test_answers_in_the_request_unit(client, trained):
    t, axes = _fresh(axes=("x",))
    body = {
        "sample_rate_hz": 1.0,
        "t0_s": 5.0,
        "unit": "g",
        "axes": {"x": (axes["x"] / 1000).tolist()},
    }
    out = client.post("/v1/devices/C-1/compensate", json=body, headers=ADMIN).json()
    assert out["unit"] == "g"
    expected = trained.compensate(np.asarray(out["t_s"]), {"x": axes["x"] / 1000 * 1000})
    assert np.allclose(np.asarray(out["axes"]["x"]) * 1000, expected["x"], atol=1e-9)


def test_a_named_version(client, trained):
    assert train(client, "C-1", {"activate": False, "params": {"sigma": 3.0}}).status_code == 201
    body = {"sample_rate_hz": 1.0, "axes": {"x": [1.0, 2.0, 3.0]}}
    assert (
        client.post("/v1/devices/C-1/compensate", json=body, headers=ADMIN).json()["model_version"]
        == 1
    )
    out = client.post("/v1/devices/C-1/compensate", json={**body, "version": 2}, headers=ADMIN)
    assert out.json()["model_version"] == 2
    missing = client.post("/v1/devices/C-1/compensate", json={**body, "version": 7}, headers=ADMIN)
    assert missing.status_code == 404


def test_errors(client, trained, make_key, row_counts):
    body = {"sample_rate_hz": 1.0, "axes": {"x": [1.0, 2.0, 3.0]}}
    runs_only = {"Authorization": f"Bearer {make_key(['runs:write'])}"}
    streamer = {"Authorization": f"Bearer {make_key(['stream'])}"}
    before = row_counts()
    assert client.post("/v1/devices/NOPE/compensate", json=body, headers=ADMIN).status_code == 404
    r = client.post(
        "/v1/devices/C-1/compensate",
        json={"sample_rate_hz": 1.0, "axes": {"z": [1.0]}},
        headers=ADMIN,
    )
    assert r.status_code == 409 and "axis 'z'" in r.json()["detail"]  # not in the model
    bad = {"t_s": [0, 1, 1], "axes": {"x": [1.0, 2.0, 3.0]}}
    assert client.post("/v1/devices/C-1/compensate", json=bad, headers=ADMIN).status_code == 422
    assert (
        client.post(
            "/v1/devices/C-1/compensate", json={**body, "denoise": "lag"}, headers=ADMIN
        ).status_code
        == 422
    )
    assert (
        client.post("/v1/devices/C-1/compensate", json=body, headers=runs_only).status_code == 403
    )
    assert client.post("/v1/devices/C-1/compensate", json=body, headers=streamer).status_code == 200
    assert row_counts() == before


def test_no_active_model_is_409(client):
    seed_device(client, "C-2", n_runs=1)
    r = client.post(
        "/v1/devices/C-2/compensate",
        json={"sample_rate_hz": 1.0, "axes": {"x": [1.0]}},
        headers=ADMIN,
    )
    assert r.status_code == 409
    assert r.headers["content-type"].startswith("application/problem+json")


def test_temperature_models_need_temperature(client):
    store_runs(client.app, "C-3", sim_runs(temperature=True), temperature=True)
    assert (
        train(
            client, "C-3", {"params": {"method": "paper", "features": ["t", "temperature"]}}
        ).status_code
        == 201
    )
    body = {"sample_rate_hz": 1.0, "axes": {"x": [1.0, 2.0, 3.0]}}
    r = client.post("/v1/devices/C-3/compensate", json=body, headers=ADMIN)
    assert r.status_code == 409 and "temperature" in r.json()["detail"]
    r = client.post(
        "/v1/devices/C-3/compensate", json={**body, "temperature_c": 25.0}, headers=ADMIN
    )
    assert r.status_code == 200
    model = artifact_model(client, "C-3", 1)
    expected = model.compensate(
        np.arange(3.0), {"x": np.array([1.0, 2.0, 3.0])}, temperature_c=np.full(3, 25.0)
    )
    assert np.array_equal(np.asarray(r.json()["axes"]["x"]), expected["x"])


@pytest.mark.parametrize("anchor_s", [None, 30.0])
def test_uncertainty_is_the_error_model_of_the_artifact_in_the_body_unit(client, trained, anchor_s):
    t, axes = _fresh()
    body = {"t_s": t.tolist(), "axes": {a: (v / 1000).tolist() for a, v in axes.items()}}
    body.update(unit="g", anchor_s=anchor_s, uncertainty=True)
    r = client.post("/v1/devices/C-1/compensate", json=body, headers=ADMIN)
    assert r.status_code == 200, r.text
    out = r.json()
    assert set(out["uncertainty"]) == {"x", "y"}
    for a in ("x", "y"):
        expected = trained.uncertainty(a, t, anchor_s=anchor_s) / 1000  # mg → g
        np.testing.assert_allclose(out["uncertainty"][a], expected, rtol=1e-12)
        assert all(s > 0 for s in out["uncertainty"][a])
    plain = client.post(
        "/v1/devices/C-1/compensate", json={**body, "uncertainty": False}, headers=ADMIN
    ).json()
    assert "uncertainty" not in plain or plain["uncertainty"] is None
    assert plain["axes"] == out["axes"]


def test_uncertainty_of_a_version_without_an_error_model_is_409(client, row_counts):
    """A version trained before versions had an error model (an artifact of the earlier
    schema) compensates as it did, and says clearly that it has no uncertainty."""
    add_legacy_version(client, "OLD-1")
    body = {"t_s": [0.0, 1.0, 2.0], "axes": {"x": [1.0, 2.0, 3.0]}}
    ok = client.post("/v1/devices/OLD-1/compensate", json=body, headers=ADMIN)
    assert ok.status_code == 200, ok.text
    before = row_counts()
    r = client.post(
        "/v1/devices/OLD-1/compensate", json={**body, "uncertainty": True}, headers=ADMIN
    )
    assert r.status_code == 409 and "no error model" in r.json()["detail"]
    assert r.headers["content-type"].startswith("application/problem+json")
    assert row_counts() == before


def test_the_key_is_checked_before_the_body_is_read(client, trained):
    """The body is read (and parsed) only for a key that may compensate: no token and a
    body that is not even JSON is 401, not a parse error."""
    r = client.post(
        "/v1/devices/C-1/compensate",
        content=b"{not json",
        headers={"Content-Type": "application/json"},
    )
    assert r.status_code == 401, r.text


def test_a_body_that_is_not_json_is_415(client, trained):
    r = client.post(
        "/v1/devices/C-1/compensate",
        content=b"t_s,x\n0,1\n",
        headers={**ADMIN, "Content-Type": "text/csv"},
    )
    assert r.status_code == 415 and "application/json" in r.json()["detail"]


def test_the_sample_limit_is_413(settings, admin_headers):
    from fastapi.testclient import TestClient

    from service.app import create_app

    app = create_app(settings.model_copy(update={"max_compensate_samples": 50}))
    with TestClient(app) as c:
        seed_device(c, "C-9", axes=("x",))
        assert train(c, "C-9").status_code == 201
        url = "/v1/devices/C-9/compensate"
        over = c.post(url, json={"sample_rate_hz": 1, "axes": {"x": [1.0] * 51}}, headers=ADMIN)
        assert over.status_code == 413 and "50" in over.json()["detail"], over.text
        ok = c.post(url, json={"sample_rate_hz": 1, "axes": {"x": [1.0] * 50}}, headers=ADMIN)
        assert ok.status_code == 200, ok.text


@pytest.mark.parametrize("first", [b"0", b"null", b'"a"', b"[0]"])
def test_a_long_array_is_refused_while_it_arrives(first):
    """The parser refuses an array past its limit before the body ends: a 1e7-sample body
    costs the server its first batches, not its arrays; an array that starts with a
    non-number (a list of Python objects, four times the memory) alike."""
    from service.platform.errors import ProblemError
    from service.schemas.compensate import CompensateRequest
    from service.upload.json_parser import UploadJsonParser

    parser = UploadJsonParser(CompensateRequest, max_samples=100)
    parser.feed(b'{"sample_rate_hz": 1, "axes": {"x": [' + first + b"," + b"0," * 99)
    with pytest.raises(ProblemError) as err:
        parser.feed(b"0," * 10)  # the body goes on; the parser does not wait for its end
    assert err.value.status == 413 and "axes.x" in err.value.detail


@pytest.mark.parametrize("n", [0, 1, 6, 7, 8, 15, 22])
def test_the_answer_is_the_json_of_its_values(monkeypatch, n):
    """The answer written piece by piece is the JSON document of the arrays' values: the
    pieces join into one array whatever the length against the piece size."""
    import json

    from service.api import compensate

    monkeypatch.setattr(compensate, "PIECE_VALUES", 7)
    rng = np.random.default_rng(n)
    values = rng.normal(0, 1, n) * 10.0 ** rng.integers(-300, 300, n)
    head = {"model_version": 3, "unit": "g"}
    columns = {"t_s": values, "axes": {"x": values[::-1], "y": values}, "uncertainty": {}}
    text = b"".join(compensate.json_document(head, columns))
    expected = {
        **head,
        "t_s": values.tolist(),
        "axes": {"x": values[::-1].tolist(), "y": values.tolist()},
        "uncertainty": {},
    }
    assert json.loads(text) == expected
