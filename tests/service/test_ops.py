"""Operations: /healthz, /readyz, /metrics, OpenAPI."""

from __future__ import annotations

from alembic import command

from service.platform.db import alembic_config, upgrade


def test_healthz(client):
    assert client.get("/healthz").json() == {"status": "ok"}


def test_readyz(client, db_url):
    r = client.get("/readyz")
    assert r.status_code == 200 and r.json()["status"] == "ready"


def test_readyz_503_when_behind(client, db_url):
    command.downgrade(alembic_config(db_url), "base")
    try:
        r = client.get("/readyz")
        assert r.status_code == 503
        assert r.headers["content-type"] == "application/problem+json"
    finally:
        upgrade(db_url)
    assert client.get("/readyz").status_code == 200


def test_readyz_503_when_unreachable(tmp_path):
    from fastapi.testclient import TestClient

    from service.app import create_app
    from service.platform.settings import Settings

    app = create_app(
        Settings(
            database_url="postgresql+psycopg://nobody@127.0.0.1:1/none", in_process_worker=False
        )
    )
    with TestClient(app) as c:
        r = c.get("/readyz")
    assert r.status_code == 503 and r.json()["status"] == 503


def test_metrics(client, admin_headers):
    client.get("/v1/devices", headers=admin_headers)
    r = client.get("/metrics")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    text = r.text
    assert 'drift_http_requests_total{method="GET",route="/v1/devices",status="200"}' in text
    for name in (
        "drift_stream_frames_total",
        "drift_stream_samples_total",
        "drift_compensation_seconds_bucket",
        "drift_training_jobs",
    ):
        assert name in text


def test_openapi_documents_upload(client):
    spec = client.get("/openapi.json").json()
    post = spec["paths"]["/v1/devices/{serial}/runs"]["post"]
    assert set(post["requestBody"]["content"]) == {"application/json", "text/csv"}
    assert "RunUpload" in spec["components"]["schemas"]
    assert (
        "t_s[-1]"
        in spec["components"]["schemas"]["RunOut"]["properties"]["duration_s"]["description"]
    )


def _gc_full_count(text: str) -> float:
    name = 'drift_gc_pause_seconds_count{generation="2"}'
    line = next(ln for ln in text.splitlines() if ln.startswith(name))
    return float(line.rpartition(" ")[2])


def test_metrics_time_full_garbage_collections(client):
    import gc

    before = _gc_full_count(client.get("/metrics").text)
    gc.collect()  # one full collection, timed by the gc.callbacks hook
    text = client.get("/metrics").text
    assert _gc_full_count(text) >= before + 1
    assert 'drift_gc_pause_seconds_bucket{generation="0",le="0.001"}' in text
    total = next(ln for ln in text.splitlines() if 'seconds_sum{generation="2"}' in ln)
    assert float(total.rpartition(" ")[2]) > 0


def test_gc_hook_is_installed_once():
    import gc

    from service.platform.metrics import gc_pauses, make_metrics

    make_metrics()
    make_metrics()  # one hook per process, however many apps
    assert sum(1 for cb in gc.callbacks if cb == gc_pauses().callback) == 1


def test_root_redirects_to_the_dashboard(client):
    r = client.get("/", follow_redirects=False)
    assert r.status_code == 307 and r.headers["location"] == "/dashboard"
    assert client.get("/").url.path == "/dashboard"


def test_docs_work_offline(client):
    """/docs loads Swagger UI from the app itself: every script and stylesheet it names is
    served here (no CDN), and what it loads is the app's own OpenAPI document."""
    import re

    page = client.get("/docs")
    assert page.status_code == 200
    assets = re.findall(r'(?:src|href)="([^"]+)"', page.text)
    assert any(a.endswith("swagger-ui-bundle.js") for a in assets)
    assert any(a.endswith("swagger-ui.css") for a in assets)
    for asset in assets:
        if asset.startswith("data:"):
            continue
        assert asset.startswith("/"), f"{asset} is not served by the app"
        r = client.get(asset)
        assert r.status_code == 200 and len(r.content) > 1000, asset
    assert "'/openapi.json'" in page.text or '"/openapi.json"' in page.text
    assert client.get("/redoc").status_code == 404
