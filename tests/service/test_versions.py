"""Model versions through the API: train (?wait), list, read, activate, validation."""

from __future__ import annotations

import pytest

from tests.service.helpers import (
    ADMIN,
    seed_device,
    sim_runs,
    store_runs,
    train,
)


def test_train_wait_answers_201_with_the_version(client):
    ids = seed_device(client, "DEV-1")
    r = train(client, "DEV-1")
    assert r.status_code == 201, r.text
    assert r.headers["location"] == "/v1/devices/DEV-1/models/1"
    mv = r.json()
    assert mv["serial"] == "DEV-1" and mv["version"] == 1 and mv["active"] is True
    assert mv["axes"] == ["x"]
    assert sorted(t["id"] for t in mv["training_runs"]) == sorted(ids)
    assert all(len(t["sha256"]) == 64 for t in mv["training_runs"])
    assert mv["params"]["wavelet"] == "sym6" and mv["params"]["sigma"] == "auto"
    assert mv["params"]["sigma_per_axis"]["x"] > 0
    assert len(mv["artifact_sha256"]) == 64
    assert set(mv["library_versions"]) == {
        "numpy",
        "pywt",
        "sklearn",
        "scipy",
        "driftcomp",
        "python",
    }
    loro = mv["metrics"]["axes"]["x"]["loro"]
    assert len(loro["folds"]) == 3 and loro["median"]
    assert "artifact" not in mv
    got = client.get("/v1/devices/DEV-1/models/1", headers=ADMIN).json()
    assert got == mv
    device = client.get("/v1/devices/DEV-1", headers=ADMIN)
    if device.status_code == 200:
        assert device.json().get("active_version") == 1


def test_without_wait_answers_202_with_the_job(client):
    seed_device(client, "DEV-2")
    r = train(client, "DEV-2", wait=False)
    assert r.status_code == 202
    job = r.json()["job"]
    assert job["status"] in ("queued", "running", "succeeded")
    assert job["url"] == f"/v1/jobs/{job['id']}" == r.headers["location"]


def test_versions_are_1_2_3_and_listed_newest_first(client):
    seed_device(client, "DEV-3")
    versions = [train(client, "DEV-3").json()["version"] for _ in range(3)]
    assert versions == [1, 2, 3]
    page = client.get("/v1/devices/DEV-3/models?limit=2", headers=ADMIN).json()
    assert [v["version"] for v in page["items"]] == [3, 2]
    assert [v["active"] for v in page["items"]] == [True, False]
    rest = client.get(
        f"/v1/devices/DEV-3/models?limit=2&cursor={page['next_cursor']}", headers=ADMIN
    ).json()
    assert [v["version"] for v in rest["items"]] == [1] and rest["next_cursor"] is None
    assert client.get("/v1/devices/DEV-3/models?cursor=zz", headers=ADMIN).status_code == 422
    # any cursor of the stated format names a place, even past the largest version
    for cursor, expected in (("2", [1]), ("1", []), ("9999999999", [3, 2, 1])):
        r = client.get(f"/v1/devices/DEV-3/models?cursor={cursor}", headers=ADMIN)
        assert r.status_code == 200, r.text
        assert [v["version"] for v in r.json()["items"]] == expected


def test_version_numbers_are_never_reused(client, db_engine):
    from sqlalchemy import delete

    from service.platform.tables import ModelVersion

    seed_device(client, "DEV-4")
    assert train(client, "DEV-4").json()["version"] == 1
    assert train(client, "DEV-4").json()["version"] == 2
    with db_engine.begin() as conn:  # even if a version row disappeared
        conn.execute(delete(ModelVersion).where(ModelVersion.version == 2))
    assert train(client, "DEV-4").json()["version"] == 3


def test_activation(client):
    seed_device(client, "DEV-5")
    assert train(client, "DEV-5").json()["version"] == 1
    second = train(client, "DEV-5", {"activate": False}).json()
    assert second["version"] == 2 and second["active"] is False
    assert client.get("/v1/devices/DEV-5/models/1", headers=ADMIN).json()["active"] is True
    r = client.post("/v1/devices/DEV-5/models/2/activate", headers=ADMIN)
    assert r.status_code == 200 and r.json()["active"] is True
    assert client.get("/v1/devices/DEV-5/models/1", headers=ADMIN).json()["active"] is False
    assert client.post("/v1/devices/DEV-5/models/9/activate", headers=ADMIN).status_code == 404
    assert client.post("/v1/devices/NOPE/models/1/activate", headers=ADMIN).status_code == 404


def test_unknown_device_and_version_are_404(client):
    r = client.post("/v1/devices/NOPE/models", json={}, headers=ADMIN)
    assert r.status_code == 404
    assert r.headers["content-type"].startswith("application/problem+json")
    assert client.get("/v1/devices/NOPE/models", headers=ADMIN).status_code == 404
    seed_device(client, "DEV-6", n_runs=1)
    assert client.get("/v1/devices/DEV-6/models/1", headers=ADMIN).status_code == 404
    assert client.get(f"/v1/jobs/{'0' * 32}", headers=ADMIN).status_code == 404
    assert client.get("/v1/jobs/0123", headers=ADMIN).status_code == 422  # not a job id
    for bad in ("0", "2147483648", "-1"):  # versions are 1 … 2³¹−1
        assert client.get(f"/v1/devices/DEV-6/models/{bad}", headers=ADMIN).status_code == 422


@pytest.mark.parametrize(
    "body, status, loc",
    [
        # the device's runs cannot satisfy a well-formed request: 404 (a run it does not
        # have) or 409 (its runs lack what the request needs)
        ({"run_ids": ["0" * 32]}, 404, ["body", "run_ids", 0]),
        ({"validation_run_id": "0" * 32}, 404, ["body", "validation_run_id"]),
        ({"axes": ["y"]}, 409, ["body", "axes"]),
        (
            {"params": {"method": "paper", "features": ["temperature"]}},
            409,
            ["body", "params", "features"],
        ),
        ({"params": {"method": "cubic"}}, 409, ["body", "params", "method"]),
        # what the schema says is invalid: 422
        ({"run_ids": ["nope"]}, 422, ["body", "run_ids", 0]),
        ({"params": {"features": ["temperature"]}}, 422, None),
        ({"params": {"wavelet": "nope"}}, 422, None),
        ({"params": {"alpha": 0.5}}, 422, None),
        ({"params": {"level": 0}}, 422, None),
        ({"params": {"sigma": -1}}, 422, None),
        ({"params": {"features": []}}, 422, None),
        ({"params": {"mode": "medium"}}, 422, None),
        ({"params": {"unknown": 1}}, 422, None),
        ({"run_ids": []}, 422, None),
        ({"params": {"method": "offset"}}, 422, None),
        ({"params": {"method": "best"}}, 422, None),
    ],
)
def test_bad_training_requests_write_nothing(client, row_counts, body, status, loc):
    seed_device(client, "DEV-7")
    before = row_counts()
    r = client.post("/v1/devices/DEV-7/models", json=body, headers=ADMIN)
    assert r.status_code == status, r.text
    problem = r.json()
    assert problem["status"] == status and problem["errors"]
    if loc is not None:
        assert problem["errors"][0]["loc"] == loc
    assert row_counts() == before


def test_a_run_of_another_device_is_rejected(client):
    seed_device(client, "DEV-8")
    other = seed_device(client, "DEV-9", n_runs=1)
    r = client.post("/v1/devices/DEV-8/models", json={"run_ids": other}, headers=ADMIN)
    assert r.status_code == 404
    r = client.post("/v1/devices/DEV-8/models", json={"validation_run_id": other[0]}, headers=ADMIN)
    assert r.status_code == 404


def test_a_device_without_runs_is_409(client, db_engine):
    store_runs(client.app, "EMPTY", [])
    assert client.post("/v1/devices/EMPTY/models", json={}, headers=ADMIN).status_code == 409


def test_validation_run_is_held_out(client):
    ids = seed_device(client, "DEV-10")
    params = {"method": "paper", "sigma": 20.0}
    mv = train(client, "DEV-10", {"validation_run_id": ids[0], "params": params}).json()
    assert mv["validation_run_id"] == ids[0]
    assert sorted(t["id"] for t in mv["training_runs"]) == sorted(ids[1:])
    assert mv["params"]["sigma"] == 20.0 and mv["params"]["sigma_per_axis"]["x"] == 20.0
    assert mv["metrics"]["axes"]["x"]["validation"]["rows"]


def test_temperature_feature_with_runs_that_carry_it(client):
    store_runs(client.app, "TEMP-1", sim_runs(temperature=True), temperature=True)
    mv = train(
        client, "TEMP-1", {"params": {"method": "paper", "features": ["t", "temperature"]}}
    ).json()
    assert mv["params"]["features"] == ["t", "temperature"]


def test_scopes_and_serial_patterns(client, make_key):
    seed_device(client, "LINE3-1")
    read_only = {"Authorization": f"Bearer {make_key(['read'])}"}
    assert train(client, "LINE3-1", headers=read_only).status_code == 403
    other_line = {"Authorization": f"Bearer {make_key(['models:write', 'read'], 'LINE4-*')}"}
    assert train(client, "LINE3-1", headers=other_line).status_code == 403
    own_line = {"Authorization": f"Bearer {make_key(['models:write', 'read'], 'LINE3-*')}"}
    r = train(client, "LINE3-1", headers=own_line)
    assert r.status_code == 201
    job_id = r.json()["job_id"]
    assert client.get(f"/v1/jobs/{job_id}", headers=own_line).status_code == 200
    assert client.get(f"/v1/jobs/{job_id}", headers=other_line).status_code == 403
    assert client.post("/v1/devices/LINE3-1/models", json={}).status_code == 401
