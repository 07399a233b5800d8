"""The quality gate and the progress of training jobs, through the API."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from models.simulate import DeviceSpec, simulate_runs
from service.platform.db import session_scope
from service.queries import jobs as job_queries
from service.training.fit import ProgressReporter
from service.training.jobs import process_one
from tests.service.helpers import ADMIN, make_client, seed_device, train, wait_job

# A bias that only wanders (random walk, no warm-up, no repeatable offset): a GRNN of
# drift against time learnt on some power-ons adds their wander to another's.
WANDER = DeviceSpec(
    b0_mg=0.0, sigma_b0_mg=0.0, warmup_mg=0.0, rw_mg_per_sqrt_s=0.3, white_mg=0.3, spike_rate=0.0
)
OVERFIT = {"params": {"method": "paper", "sigma": 2.0}}


@pytest.fixture
def wandering(client):
    runs = simulate_runs(4, seed=5, spec=WANDER, n_samples=512, with_temperature=False)
    seed_device(client, "GATE-1", runs=runs)
    return client


def _compensated(client, serial):
    body = {"t_s": [0.0, 1.0, 2.0], "unit": "mg", "axes": {"x": [1.0, 2.0, 3.0]}}
    r = client.post(f"/v1/devices/{serial}/compensate", json=body, headers=ADMIN)
    assert r.status_code == 200, r.text
    return r.json()


def test_a_version_worse_than_raw_is_stored_not_activated_and_says_why(wandering):
    c = wandering
    good = train(c, "GATE-1", {"params": {"method": "identity"}})
    assert good.status_code == 201, good.text
    assert good.json()["active"] and good.json()["gate"]["passed"]
    before = _compensated(c, "GATE-1")
    assert before["model_version"] == 1

    r = train(c, "GATE-1", OVERFIT)
    assert r.status_code == 201, r.text
    mv = r.json()
    assert mv["version"] == 2 and not mv["active"]
    gate = mv["gate"]
    assert not gate["passed"] and "worse than raw" in gate["reason"]
    assert not gate["axes"]["x"]["passed"]
    assert gate["axes"]["x"]["model_rms_median_mg"] > gate["axes"]["x"]["raw_rms_median_mg"]
    job = c.get(f"/v1/jobs/{mv['job_id']}", headers=ADMIN).json()
    assert job["status"] == "succeeded" and job["activated"] is False
    assert job["gate"] == gate
    # compensation keeps the previous active version
    assert c.get("/v1/devices/GATE-1", headers=ADMIN).json()["active_version"] == 1
    assert _compensated(c, "GATE-1") == before

    refused = c.post("/v1/devices/GATE-1/models/2/activate", headers=ADMIN)
    assert refused.status_code == 409
    assert refused.headers["content-type"].startswith("application/problem+json")
    assert "force=true" in refused.json()["detail"]
    assert c.get("/v1/devices/GATE-1", headers=ADMIN).json()["active_version"] == 1
    forced = c.post("/v1/devices/GATE-1/models/2/activate?force=true", headers=ADMIN)
    assert forced.status_code == 200 and forced.json()["active"]
    assert _compensated(c, "GATE-1")["model_version"] == 2


def test_the_automatic_choice_does_not_make_the_device_worse(wandering):
    mv = train(wandering, "GATE-1").json()
    assert mv["active"] and mv["gate"]["passed"]
    served = mv["metrics"]["axes"]["x"]["served"]
    assert served["choice"] == "identity"
    assert mv["params"]["choice_per_axis"] == {"x": "identity"}
    # a flat GRNN may score a little better here, but not by a standard error: the baseline
    assert served["candidates"]["identity"]["within_one_se"]
    assert "baseline" in served["reason"]


def test_jobs_report_their_progress(settings):
    with make_client(settings, in_process_worker=False) as c:
        runs = simulate_runs(4, seed=6, n_samples=2048, axes=("x", "y", "z"))
        seed_device(c, "PROG-1", runs=runs)
        job_id = train(c, "PROG-1", wait=False).json()["job"]["id"]
        assert c.get(f"/v1/jobs/{job_id}", headers=ADMIN).json()["progress"] is None
        factory, s = c.app.state.session_factory, c.app.state.settings
        worker = threading.Thread(target=process_one, args=(factory, s, "w1"))
        worker.start()
        seen = []
        while worker.is_alive():
            job = c.get(f"/v1/jobs/{job_id}", headers=ADMIN).json()
            if job["status"] == "running" and job["progress"]:
                seen.append(job["progress"])
            time.sleep(0.05)
        worker.join()
        done = wait_job(c, job_id)
        assert done["status"] == "succeeded" and done["activated"] is True
        assert done["progress"] == {"stage": "succeeded", "fraction": 1.0}
    assert seen, "no progress was seen while the job ran"
    fractions = [p["fraction"] for p in seen]
    assert all(0.0 <= f <= 1.0 for f in fractions) and fractions == sorted(fractions)
    assert any("[" in p["stage"] for p in seen)  # the stage names the axis


def test_progress_is_written_only_by_the_jobs_worker(client):
    seed_device(client, "PROG-2")
    job_id = train(client, "PROG-2", wait=False).json()["job"]["id"]
    wait_job(client, job_id)
    factory = client.app.state.session_factory
    with session_scope(factory) as s:  # a finished job takes no more progress
        assert not job_queries.report_progress(s, job_id, "anyone", {"stage": "x", "fraction": 0})
    report = ProgressReporter(factory, job_id, "anyone", interval_s=0.0)
    report("late", 0.5)  # never raises, writes nothing
    job = client.get(f"/v1/jobs/{job_id}", headers=ADMIN).json()
    assert job["progress"]["stage"] == "succeeded"
    np.testing.assert_equal(job["progress"]["fraction"], 1.0)
