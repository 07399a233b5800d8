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


def test_an_anchor_window_as_long_as_a_run_is_refused_and_writes_nothing(client, row_counts):
    seed_device(client, "ANCHOR-1", runs=simulate_runs(3, seed=2, n_samples=300))
    before = row_counts()
    r = train(client, "ANCHOR-1", {"params": {"anchor_s": 299.0}})
    assert r.status_code == 409, r.text  # the runs do not fit the request
    problem = r.json()
    assert problem["errors"][0]["loc"] == ["body", "params", "anchor_s"]
    assert "shorter than every run" in problem["detail"]
    assert row_counts() == before
    assert train(client, "ANCHOR-1", {"params": {"anchor_s": 298.0}}).status_code == 201


def test_an_axis_worse_than_raw_serves_identity_and_the_version_is_activated(client):
    """x wanders under heavy white noise and a one-sample anchor window gives a noisy own
    offset: anchoring there is worse than raw, so x serves identity and says why; y's
    offsets do not repeat and anchoring pays. The version is active."""
    x = DeviceSpec(b0_mg=0.0, sigma_b0_mg=0.0, warmup_mg=0.0, rw_mg_per_sqrt_s=0.01,
                   white_mg=3.0, spike_rate=0.0)  # fmt: skip
    y = DeviceSpec(sigma_b0_mg=4.0, white_mg=0.5, spike_rate=0.0)
    runs = simulate_runs(6, seed=4, spec={"x": x, "y": y}, n_samples=512, axes=("x", "y"))
    seed_device(client, "AXIS-1", runs=runs)
    mv = train(client, "AXIS-1", {"params": {"anchor_s": 1.0}}).json()
    assert mv["active"] and mv["gate"]["passed"]
    assert mv["params"]["choice_per_axis"]["x"] == "identity"
    assert mv["params"]["choice_per_axis"]["y"] != "identity"
    assert "not made worse" in mv["metrics"]["axes"]["x"]["served"]["reason"]


SOAK = DeviceSpec(temp_coeff_mg_per_c=0.2, temp0_c=22.0, temp_rise_c=0.0, temp0_jitter_c=0.0,
                  warmup_mg=0.5, sigma_b0_mg=0.3, rw_mg_per_sqrt_s=0.002, white_mg=1.0,
                  spike_rate=0.0)  # fmt: skip


@pytest.mark.parametrize("anchor_s", [None, 60.0])
def test_soaks_at_a_few_temperatures_train(client, anchor_s):
    """Four runs, each soaked at one temperature, 0.2 mg/°C: the service trains them with
    and without an anchor; without it the device serves a polynomial in temperature."""
    runs = simulate_runs(4, seed=7, spec=SOAK, n_samples=300, ambient_c=[10.0, 22.0, 35.0, 28.0])
    seed_device(client, "SOAK-1", runs=runs, temperature=True)
    r = train(client, "SOAK-1", {"params": {"anchor_s": anchor_s}})
    assert r.status_code == 201, r.text
    mv = r.json()
    assert mv["active"] and mv["gate"]["passed"]
    choice = mv["params"]["choice_per_axis"]["x"]
    if anchor_s is None:
        assert choice in ("linear_temperature", "quadratic_temperature")
        assert mv["params"]["shape_per_axis"]["x"]["kind"] == "polynomial"
    body = {"t_s": [0.0, 1.0, 100.0], "axes": {"x": [1.0, 1.5, 2.0]}, "temperature_c": 30.0}
    comp = client.post("/v1/devices/SOAK-1/compensate", json=body, headers=ADMIN)
    assert comp.status_code == 200, comp.text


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
