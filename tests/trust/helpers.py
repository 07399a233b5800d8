"""HTTP helpers for the trust tests (seeding devices through the real API)."""

from __future__ import annotations

import time

import httpx
import numpy as np

from tests.service.helpers import run_body, sim_runs
from tests.trust.conftest import ADMIN


def seed_runs(base_url: str, serial: str, n_runs=3, n_samples=256, axes=("x", "y"), seed=0):
    """Upload simulated runs through the API; returns their ids."""
    ids = []
    with httpx.Client(base_url=base_url, headers=ADMIN, timeout=30) as http:
        for run in sim_runs(n_runs, n_samples=n_samples, axes=axes, seed=seed):
            r = http.post(f"/v1/devices/{serial}/runs", json=run_body(run))
            assert r.status_code in (200, 201), r.text
            ids.append(r.json()["id"])
    return ids


def wait_job(base_url: str, job_id: str, timeout: float = 60.0) -> dict:
    """Poll GET /v1/jobs/{id} until it is finished (AssertionError after `timeout`)."""
    deadline = time.monotonic() + timeout
    while True:
        job = httpx.get(f"{base_url}/v1/jobs/{job_id}", headers=ADMIN, timeout=10).json()
        if job["status"] in ("succeeded", "failed"):
            return job
        assert time.monotonic() < deadline, f"job {job_id} still {job['status']}"
        time.sleep(0.1)


def train(base_url: str, serial: str, body: dict | None = None, timeout: float = 60.0) -> dict:
    """Request training and wait for the job; returns the finished job."""
    r = httpx.post(
        f"{base_url}/v1/devices/{serial}/models", json=body or {}, headers=ADMIN, timeout=30
    )
    assert r.status_code in (201, 202), r.text
    job = r.json().get("job") or {}
    if not job:  # 201 with the version
        return {"status": "succeeded", "model_version": r.json()["version"]}
    return wait_job(base_url, job["id"], timeout)


def samples(n=200, t0=3.0, axes=("x", "y"), seed=11):
    """(t, {axis: values}) of a simulated run starting at t0."""
    run = sim_runs(1, n_samples=n, axes=axes, seed=seed)[0]
    return t0 + np.asarray(run.t_s), {a: np.asarray(v) for a, v in run.axes.items()}


def ws_url(base_url: str, serial: str) -> str:
    return base_url.replace("http://", "ws://") + f"/v1/devices/{serial}/stream"
