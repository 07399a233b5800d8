"""service.training.fit: params, the plan of a request, fit + evaluation, the one transaction."""

from __future__ import annotations

import hashlib
import math

import pytest
from sqlalchemy import func, select

from models.drift import DriftModel
from models.simulate import DeviceSpec, simulate_runs
from service.platform.db import session_scope
from service.platform.tables import Device, ModelVersion
from service.schemas.versions import DEFAULT_PARAMS, TrainingRequest
from service.training import fit as training
from service.training.fit import LeaseLost, fit_and_evaluate, load_input, merged_params, persist
from service.training.jobs import claim_next, enqueue_training
from tests.service.helpers import make_client, seed_device, sim_runs, store_runs, train


def test_params_are_merged_over_the_paper_defaults():
    assert merged_params(TrainingRequest()) == DEFAULT_PARAMS
    got = merged_params(TrainingRequest.model_validate({"params": {"alpha": 3.0}}))
    assert got == {**DEFAULT_PARAMS, "alpha": 3.0}


def test_library_versions():
    versions = training.library_versions()
    assert set(versions) == {"numpy", "pywt", "sklearn", "scipy", "driftcomp", "python"}
    assert all(isinstance(v, str) and v for v in versions.values())


@pytest.fixture
def queued(settings):
    """A client without worker, a device with 2 runs and one claimed job."""
    with make_client(settings, in_process_worker=False) as c:
        ids = seed_device(c, "T-1", n_runs=2, axes=("x", "y"))
        factory = c.app.state.session_factory
        with session_scope(factory) as s:
            device = s.scalars(select(Device).where(Device.serial == "T-1")).one()
            request = TrainingRequest.model_validate(
                {
                    "axes": ["y"],
                    "validation_run_id": ids[1],
                    "params": {"method": "paper", "sigma": 12.0},
                }
            )
            job, created = enqueue_training(s, device, request)
            assert created
        with session_scope(factory) as s:
            claim_next(s, "w", 60)
        yield c, factory, job.id, ids


def test_fit_and_evaluate_uses_the_plan(queued):
    c, factory, job_id, ids = queued
    with session_scope(factory) as s:
        inp = load_input(s, job_id)
    assert [r.run_id for r in inp.runs] == [ids[0]] and inp.validation.run_id == ids[1]
    assert inp.axes == ["y"] and inp.params["sigma"] == 12.0
    out = fit_and_evaluate(inp)
    assert out.axes == ["y"] and out.params["sigma_per_axis"] == {"y": 12.0}
    assert out.artifact_sha256 == hashlib.sha256(out.artifact).hexdigest()
    assert DriftModel.from_bytes(out.artifact).axes_ == ["y"]
    assert out.metrics["axes"]["y"]["validation"] is not None


def test_persist_is_one_transaction(queued):
    c, factory, job_id, _ids = queued
    with session_scope(factory) as s:
        inp = load_input(s, job_id)
    out = fit_and_evaluate(inp)
    with pytest.raises(LeaseLost), session_scope(factory) as s:
        persist(s, inp, out, "another-worker")  # not the job's worker: all rolled back
    with session_scope(factory) as s:
        assert s.scalar(select(func.count()).select_from(ModelVersion)) == 0
        device = s.scalars(select(Device).where(Device.serial == "T-1")).one()
        assert device.next_version == 1 and device.active_version is None
    with session_scope(factory) as s:
        assert persist(s, inp, out, "w") == 1
    with session_scope(factory) as s:
        device = s.scalars(select(Device).where(Device.serial == "T-1")).one()
        assert device.next_version == 2 and device.active_version == 1


def test_runs_too_short_for_the_wavelet_are_refused(client):
    store_runs(client.app, "T-2", sim_runs(2, n_samples=8))
    r = client.post(
        "/v1/devices/T-2/models", json={}, headers={"Authorization": "Bearer test-admin-token"}
    )
    assert r.status_code == 409 and "shorter than one filter" in r.json()["detail"]


def test_constant_runs_are_refused_at_the_request(client, row_counts):
    """Runs whose axis holds one value throughout (all zeros): the denoiser cannot estimate
    their noise level, so the request gets 409 naming the run; no job is queued."""
    headers = {"Authorization": "Bearer test-admin-token"}
    body = {"sample_rate_hz": 1.0, "axes": {"x": [0.0] * 600}}
    for k in range(3):
        stored = client.post(
            "/v1/devices/T-0/runs", json={**body, "t0_s": float(k)}, headers=headers
        )
        assert stored.status_code == 201, stored.text
    before = row_counts()
    r = client.post("/v1/devices/T-0/models", json={}, headers=headers)
    assert r.status_code == 409, r.text
    assert "constant on axis 'x'" in r.json()["detail"]
    assert r.json()["errors"][0]["loc"] == ["body", "run_ids"]
    assert row_counts() == before  # no job, no version


#: Soaks: each run at one constant temperature (10, 22, 35, 28 °C), as a factory's ovens give.
SOAK = DeviceSpec(temp_coeff_mg_per_c=0.2, temp_rise_c=0.0, temp0_jitter_c=0.0)


@pytest.mark.parametrize("validation", [False, True])
@pytest.mark.parametrize("anchor_s", [None, 60.0])
@pytest.mark.parametrize("n_runs", [2, 3, 4])
def test_a_named_cubic_on_soaks_trains_or_is_refused_at_the_request(
    client, row_counts, n_runs, anchor_s, validation
):
    """A cubic needs temperatures at 4 levels: soaks at 4 temperatures train it; fewer (a
    validation run is not trained on), or the anchored form (which learns only from what
    varies within each run), are 409 before any job is queued, saying why."""
    runs = simulate_runs(
        n_runs, seed=7, spec=SOAK, n_samples=600, ambient_c=[10, 22, 35, 28][:n_runs]
    )
    ids = store_runs(client.app, "SOAK-1", runs, temperature=True)
    body = {"params": {"method": "cubic", "anchor_s": anchor_s}}
    if validation:
        body["validation_run_id"] = ids[0]
    before = row_counts()
    r = train(client, "SOAK-1", body)
    if n_runs == 4 and anchor_s is None and not validation:
        assert r.status_code == 201, r.text
        axis = r.json()["metrics"]["axes"]["x"]
        assert axis["served"]["choice"] == "cubic_temperature"
        # every row of every fold is scored; three soaks (a fold's training runs) cannot fit
        # the cubic, so it is no row there, and the gate has no row to judge by
        for fold in axis["loro"]["folds"]:
            names = [row["name"] for row in fold["rows"]]
            assert "raw" in names and "cubic_temperature" not in names
            assert all(math.isfinite(row["rms"]) for row in fold["rows"])
        assert axis["gate"]["passed"]
        return
    assert r.status_code == 409, r.text
    problem = r.json()
    assert problem["errors"][0]["loc"] == ["body", "params", "method"]
    assert problem["detail"].startswith("method 'cubic' cannot be fitted on these runs: ")
    assert "two training runs" in problem["detail"] or "4 levels" in problem["detail"]
    assert row_counts() == before  # no job queued
