"""The training queue: lifecycle, one job per device, failures, claims, leases."""

from __future__ import annotations

import threading
import time
from datetime import UTC, datetime, timedelta

import pytest
from sqlalchemy import func, select, update

from service.platform.db import is_postgres, session_scope
from service.platform.tables import Device, Job, ModelVersion
from service.training import fit as training
from service.training.fit import LeaseLost, train_job
from service.training.jobs import claim_next, process_one
from tests.service.helpers import (
    ADMIN,
    make_client,
    seed_device,
    train,
    wait_job,
)


@pytest.fixture
def no_worker(settings):
    """A client whose app runs no in-process worker (the test drives the queue)."""
    with make_client(settings, in_process_worker=False) as c:
        yield c


def _job(c, job_id):
    return c.get(f"/v1/jobs/{job_id}", headers=ADMIN).json()


def test_lifecycle_queued_running_succeeded(no_worker):
    c = no_worker
    seed_device(c, "J-1")
    r = train(c, "J-1", wait=False)
    assert r.status_code == 202
    job_id = r.json()["job"]["id"]
    job = _job(c, job_id)
    assert job["status"] == "queued" and job["model_version"] is None and job["started_at"] is None
    factory = c.app.state.session_factory
    with session_scope(factory) as s:
        claimed = claim_next(s, "w1", 60)
        assert claimed.id == job_id
    job = _job(c, job_id)
    assert job["status"] == "running" and job["attempts"] == 1 and job["started_at"]
    assert train_job(factory, job_id, "w1") == 1
    job = _job(c, job_id)
    assert job["status"] == "succeeded" and job["model_version"] == 1 and job["error"] is None
    assert job["finished_at"] >= job["started_at"] >= job["created_at"]
    with session_scope(factory) as s:
        assert claim_next(s, "w1", 60) is None


def test_a_second_request_returns_the_same_job(no_worker):
    c = no_worker
    seed_device(c, "J-2")
    first = train(c, "J-2", wait=False).json()["job"]
    second = train(c, "J-2", {"params": {"sigma": 5.0}}, wait=False).json()["job"]
    assert second["id"] == first["id"]
    with session_scope(c.app.state.session_factory) as s:
        assert s.scalar(select(func.count()).select_from(Job)) == 1
        claim_next(s, "w1", 60)
    assert train(c, "J-2", wait=False).json()["job"]["id"] == first["id"]  # running: same
    train_job(c.app.state.session_factory, first["id"], "w1")
    assert train(c, "J-2", wait=False).json()["job"]["id"] != first["id"]  # finished: new


def test_the_partial_unique_index_holds_one_active_job_per_device(no_worker, db_engine):
    from sqlalchemy.exc import IntegrityError

    seed_device(no_worker, "J-3", n_runs=1)
    train(no_worker, "J-3", wait=False)
    with session_scope(no_worker.app.state.session_factory) as s:
        device = s.scalars(select(Device).where(Device.serial == "J-3")).one()
        s.add(Job(device_id=device.id, status="queued", request={}, attempts=0))
        with pytest.raises(IntegrityError):
            s.flush()
        s.rollback()


def test_a_failing_fit_fails_the_job_readably_and_stores_no_version(no_worker, monkeypatch):
    def boom(inp, progress=None):
        raise ValueError("the GRNN found no usable sigma")

    monkeypatch.setattr(training, "fit_and_evaluate", boom)
    c = no_worker
    seed_device(c, "J-4")
    job_id = train(c, "J-4", wait=False).json()["job"]["id"]
    process_one(c.app.state.session_factory, c.app.state.settings, "w1", c.app.state.metrics)
    job = _job(c, job_id)
    assert job["status"] == "failed" and job["model_version"] is None
    assert job["error"] == "training failed: the GRNN found no usable sigma"
    with session_scope(c.app.state.session_factory) as s:
        assert s.scalar(select(func.count()).select_from(ModelVersion)) == 0
        assert s.scalars(select(Device.next_version).where(Device.serial == "J-4")).one() == 1
    metrics = c.get("/metrics").text
    assert 'drift_training_jobs_total{status="failed"} 1.0' in metrics
    assert 'drift_training_jobs_total{status="queued"} 1.0' in metrics
    assert 'drift_training_jobs_total{status="running"} 1.0' in metrics


def test_wait_true_on_a_failing_job_answers_202_with_the_error(client, monkeypatch):
    def boom(inp, progress=None):
        raise RuntimeError("out of memory")

    monkeypatch.setattr(training, "fit_and_evaluate", boom)
    seed_device(client, "J-5")
    r = train(client, "J-5")
    assert r.status_code == 202
    job = r.json()["job"]
    assert job["status"] == "failed" and "out of memory" in job["error"]


def test_in_process_worker_runs_jobs(client):
    seed_device(client, "J-6")
    job_id = train(client, "J-6", wait=False).json()["job"]["id"]
    job = wait_job(client, job_id)
    assert job["status"] == "succeeded" and job["model_version"] == 1
    assert 'drift_training_jobs_total{status="succeeded"} 1.0' in client.get("/metrics").text


def _queued_job(client, serial: str):
    """(session factory, job id) of a training job queued for a new device."""
    seed_device(client, serial)
    return client.app.state.session_factory, train(client, serial, wait=False).json()["job"]["id"]


def _expire_lease(session, job_id: str, **values) -> None:
    """Make the job's lease a second past (and set `values`), as a dead worker leaves it."""
    past = datetime.now(UTC) - timedelta(seconds=1)
    session.execute(update(Job).where(Job.id == job_id).values(lease_until=past, **values))


def test_an_expired_lease_is_claimed_again(no_worker):
    c = no_worker
    factory, job_id = _queued_job(c, "J-7")
    with session_scope(factory) as s:
        assert claim_next(s, "dead-worker", 60).id == job_id
    with session_scope(factory) as s:  # lease still valid: nothing to claim
        assert claim_next(s, "w2", 60) is None
        _expire_lease(s, job_id)
    with session_scope(factory) as s:
        job = claim_next(s, "w2", 60)
        assert job.id == job_id and job.worker_id == "w2" and job.attempts == 2
    # the dead worker comes back: it may not store its result
    with pytest.raises(LeaseLost):
        train_job(factory, job_id, "dead-worker")
    assert train_job(factory, job_id, "w2") == 1
    with session_scope(factory) as s:
        assert s.scalar(select(func.count()).select_from(ModelVersion)) == 1


def test_a_job_lost_too_often_is_failed(no_worker):
    c = no_worker
    factory, job_id = _queued_job(c, "J-8")
    with session_scope(factory) as s:
        _expire_lease(s, job_id, status="running", attempts=3, worker_id="gone")
    process_one(factory, c.app.state.settings, "w3")
    job = _job(c, job_id)
    assert job["status"] == "failed" and "lost" in job["error"]


def test_skip_locked_lets_two_workers_take_different_jobs(no_worker, db_url):
    c = no_worker
    factory = c.app.state.session_factory
    if not is_postgres(c.app.state.engine):
        pytest.skip("row locks: PostgreSQL only")
    seed_device(c, "J-9", n_runs=1)
    seed_device(c, "J-10", n_runs=1)
    first = train(c, "J-9", wait=False).json()["job"]["id"]
    second = train(c, "J-10", wait=False).json()["job"]["id"]
    a, b = factory(), factory()
    try:
        job_a = claim_next(a, "wa", 60)  # not committed: its row stays locked
        assert job_a.id == first
        job_b = claim_next(b, "wb", 60)  # skips the locked row instead of waiting
        assert job_b is not None and job_b.id == second
        b.commit()
        a.rollback()  # worker a dies before committing: its job is queued again
        assert claim_next(b, "wb", 60).id == first
        b.commit()
    finally:
        a.close()
        b.close()


def test_the_heartbeat_keeps_a_long_fit_its_own(no_worker, monkeypatch):
    real = training.fit_and_evaluate

    def slow(inp, progress=None):
        time.sleep(1.0)  # longer than the lease: only renewals keep the job
        return real(inp, progress)

    monkeypatch.setattr(training, "fit_and_evaluate", slow)
    c = no_worker
    factory = c.app.state.session_factory
    fast_lease = c.app.state.settings.model_copy(update={"job_lease_s": 0.3})
    seed_device(c, "J-11")
    job_id = train(c, "J-11", wait=False).json()["job"]["id"]
    done = threading.Thread(target=process_one, args=(factory, fast_lease, "w1"))
    done.start()
    time.sleep(0.6)
    with session_scope(factory) as s:  # another worker finds nothing to take over
        assert claim_next(s, "w2", 0.3) is None
    done.join(timeout=30)
    job = _job(c, job_id)
    assert job["status"] == "succeeded" and job["attempts"] == 1
