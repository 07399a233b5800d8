"""Devices: list with cursor and prefix search, one device with counts."""

from __future__ import annotations

RUN = {"sample_rate_hz": 1, "axes": {"x": [1.0, 2.0]}}


def test_list_paginates_and_searches(client, admin_headers, upload_run):
    serials = [f"DEV-{i:02d}" for i in range(7)] + ["OTHER-1"]
    for s in serials:
        assert upload_run(client, s, RUN).status_code == 201
    seen, cursor = [], None
    while True:
        url = "/v1/devices?limit=3" + (f"&cursor={cursor}" if cursor else "")
        page = client.get(url, headers=admin_headers).json()
        seen += [d["serial"] for d in page["items"]]
        cursor = page["next_cursor"]
        if not cursor:
            break
    assert seen == sorted(serials)
    found = client.get("/v1/devices?q=DEV-0", headers=admin_headers).json()["items"]
    assert [d["serial"] for d in found] == serials[:7]
    assert client.get("/v1/devices?q=dev", headers=admin_headers).json()["items"] == []
    assert (
        client.get("/v1/devices?q=OTHER", headers=admin_headers).json()["items"][0]["n_runs"] == 1
    )


def test_get_device_counts(client, admin_headers, upload_run, db_engine):
    upload_run(client, "D1", RUN)
    upload_run(client, "D1", {**RUN, "axes": {"x": [3.0, 4.0]}})
    r = client.get("/v1/devices/D1", headers=admin_headers)
    assert r.status_code == 200
    d = r.json()
    assert d["serial"] == "D1" and d["n_runs"] == 2 and d["n_models"] == 0
    assert d["active_version"] is None and d["last_upload_at"] is not None
    assert d["created_at"] <= d["last_upload_at"]


def test_device_errors(client, admin_headers):
    r = client.get("/v1/devices/UNKNOWN", headers=admin_headers)
    assert r.status_code == 404 and r.headers["content-type"] == "application/problem+json"
    assert client.get("/v1/devices/-bad", headers=admin_headers).status_code == 422
    assert client.get("/v1/devices/UNKNOWN").status_code == 401
    for q in ("limit=0", "limit=501", "cursor=***", "q=" + "a" * 65):
        assert client.get(f"/v1/devices?{q}", headers=admin_headers).status_code == 422, q


def test_list_empty(client, admin_headers):
    assert client.get("/v1/devices", headers=admin_headers).json() == {
        "items": [],
        "next_cursor": None,
    }


def test_an_unknown_device_is_one_404_everywhere(client, admin_headers):
    """Every route about a device answers a device it has never seen with the same words."""
    paths = [
        "/v1/devices/NOPE-1",
        "/v1/devices/NOPE-1/runs",
        "/v1/devices/NOPE-1/models",
        "/v1/devices/NOPE-1/models/1",
        "/v1/devices/NOPE-1/models/1/sigma-curve",
    ]
    for path in paths:
        r = client.get(path, headers=admin_headers)
        assert r.status_code == 404, path
        assert r.json()["detail"] == "device 'NOPE-1' does not exist", path
    for path, body in (
        ("/v1/devices/NOPE-1/models", {}),
        ("/v1/devices/NOPE-1/models/1/activate", None),
        ("/v1/devices/NOPE-1/compensate", {"sample_rate_hz": 1, "axes": {"x": [1.0]}}),
    ):
        r = client.post(path, json=body, headers=admin_headers)
        assert r.status_code == 404, path
        assert r.json()["detail"] == "device 'NOPE-1' does not exist", path
