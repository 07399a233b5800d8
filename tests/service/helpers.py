"""Helpers shared by the training, compensation and streaming tests."""

from __future__ import annotations

import time

import numpy as np

from models.drift import Run
from models.simulate import simulate_runs

ADMIN = {"Authorization": "Bearer test-admin-token"}


def run_body(run: Run, *, temperature: bool = True) -> dict:
    """The API body of an engine run (mg, explicit t_s)."""
    body = {
        "t_s": np.asarray(run.t_s).tolist(),
        "unit": "mg",
        "axes": {a: np.asarray(v).tolist() for a, v in run.axes.items()},
        "reference": {a: float(run.reference_mg.get(a, 0.0)) for a in run.axes},
    }
    if temperature and run.temperature_c is not None:
        body["temperature_c"] = np.asarray(run.temperature_c).tolist()
    return body


def sim_runs(n_runs=3, n_samples=256, axes=("x",), seed=0, temperature=False) -> list[Run]:
    """Small simulated runs (fast to train)."""
    return simulate_runs(
        n_runs, seed=seed, n_samples=n_samples, axes=axes, with_temperature=temperature
    )


def store_runs(app, serial: str, runs: list[Run], *, temperature: bool = False) -> list[str]:
    """Store runs for `serial` through the ingest functions, without HTTP; returns their
    ids. The device is created even when `runs` is empty."""
    from service.platform.db import session_scope
    from service.queries.devices import get_or_create_device
    from service.queries.runs import store_run
    from service.schemas.runs import RunUpload
    from service.upload.ingest import canonicalize

    ids = []
    with session_scope(app.state.session_factory) as session:
        get_or_create_device(session, serial)
        for run in runs:
            canon = canonicalize(
                RunUpload.model_validate(run_body(run, temperature=temperature)),
                app.state.settings,
            )
            record, _ = store_run(session, serial, canon)
            ids.append(record.id)
    return ids


def seed_device(client, serial, runs=None, **kwargs) -> list[str]:
    """Store runs (default: 3 × 256 simulated samples) for `serial`; returns their ids."""
    runs = runs if runs is not None else sim_runs(**kwargs)
    return store_runs(client.app, serial, runs, temperature=kwargs.get("temperature", False))


def train(client, serial, body=None, *, wait=True, headers=None):
    """POST …/models (with ?wait=true by default)."""
    return client.post(
        f"/v1/devices/{serial}/models" + ("?wait=true" if wait else ""),
        json=body or {},
        headers=headers or ADMIN,
    )


def add_legacy_version(client, serial: str, *, activate: bool = True) -> int:
    """Store, for `serial`, a version trained before versions had an error model (an
    artifact of that schema, axis x: tests/fixtures/artifacts-v2); its number."""
    import hashlib
    from datetime import UTC, datetime
    from pathlib import Path

    from service.platform.db import session_scope
    from service.queries.devices import get_or_create_device
    from service.queries.versions import add_version

    blob = (Path(__file__).parents[1] / "fixtures" / "artifacts-v2" / "paper.npz").read_bytes()
    with session_scope(client.app.state.session_factory) as s:
        device = get_or_create_device(s, serial)
        version = add_version(
            s,
            device,
            params={},
            axes=["x"],
            training_runs=[],
            validation_run_id=None,
            metrics={},
            artifact=blob,
            artifact_sha256=hashlib.sha256(blob).hexdigest(),
            library_versions={},
            job_id=None,
            created_at=datetime.now(UTC),
            gate=None,
        )
        if activate:
            device.active_version = version
        return version


def wait_job(client, job_id, timeout=30.0) -> dict:
    """Poll GET /v1/jobs/{id} until the job is finished."""
    deadline = time.monotonic() + timeout
    while True:
        job = client.get(f"/v1/jobs/{job_id}", headers=ADMIN).json()
        if job["status"] in ("succeeded", "failed") or time.monotonic() > deadline:
            return job
        time.sleep(0.05)


def make_client(settings, **overrides):
    """A TestClient (context manager) for `settings` with some fields overridden."""
    from fastapi.testclient import TestClient

    from service.app import create_app

    return TestClient(create_app(settings.model_copy(update=overrides)))
