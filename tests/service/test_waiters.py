"""Requests waiting for a training job: woken by the job's worker (or its notice), never
by polling the database."""

from __future__ import annotations

import threading

import pytest

from service.api import versions
from service.serving.notify import JobFinished, decode, encode
from service.training.waiters import JobWaiters
from tests.service.helpers import ADMIN, seed_device, train


def test_a_waiter_is_woken_by_its_job_only():
    waiters = JobWaiters()
    with waiters.watching("a") as a, waiters.watching("b") as b:
        assert waiters.waiting == 2
        waiters.finished("a")
        assert a.is_set() and not b.is_set()
        waiters.finished("nobody-waits")  # a job nobody waits for: nothing happens
    assert waiters.waiting == 0


def test_two_waiters_of_one_job_share_its_event_until_both_leave():
    waiters = JobWaiters()
    with waiters.watching("j") as first:
        with waiters.watching("j") as second:
            assert first is second
        assert waiters.waiting == 1
        waiters.finished("j")
        assert first.is_set()
    assert waiters.waiting == 0


def test_a_thread_waits_until_the_job_finishes():
    waiters = JobWaiters()
    woke = threading.Event()
    entered = threading.Event()

    def wait() -> None:
        with waiters.watching("j") as finished:
            entered.set()
            if finished.wait(30):
                woke.set()

    thread = threading.Thread(target=wait)
    thread.start()
    assert entered.wait(5)
    assert not woke.is_set()
    waiters.finished("j")
    thread.join(5)
    assert woke.is_set()


def test_the_notice_codec_carries_the_job():
    assert decode(encode(JobFinished("ab" * 16))) == JobFinished("ab" * 16)


def test_wait_true_is_woken_by_the_worker_not_by_rereading(client, monkeypatch):
    """With the re-read pushed out of reach, ?wait=true still answers 201 as soon as the
    in-process worker finishes: it is told, it does not poll."""
    monkeypatch.setattr(versions, "RECHECK_S", 3600.0)
    seed_device(client, "WAIT-1")
    r = train(client, "WAIT-1", {"params": {"sigma": 10.0}})
    assert r.status_code == 201, r.text
    assert client.app.state.job_waiters.waiting == 0


def test_a_notice_from_another_process_wakes_the_waiter(db_url, settings):
    """On PostgreSQL the job's finish sends a notice; the listener of every API process
    wakes its waiters (here a waiter of a second app, whose worker is off)."""
    if not db_url.startswith("postgresql"):
        pytest.skip("LISTEN/NOTIFY is PostgreSQL's")
    from fastapi.testclient import TestClient

    from service.app import create_app
    from tests.processes import wait_until

    slow = settings.model_copy(update={"training_delay_s": 1.0})  # time to start waiting
    listener_only = settings.model_copy(update={"in_process_worker": False})
    with TestClient(create_app(slow)) as a, TestClient(create_app(listener_only)) as b:
        wait_until(lambda: b.app.state.model_cache.listening, 10.0, "b's listener")
        seed_device(a, "WAIT-2")
        job = train(a, "WAIT-2", {"params": {"sigma": 10.0}}, wait=False).json()["job"]
        with b.app.state.job_waiters.watching(job["id"]) as finished:
            assert finished.wait(60), "no notice reached the other app"
            # woken by the finish, not by the claim: the job is over when the notice comes
            status = b.get(f"/v1/jobs/{job['id']}", headers=ADMIN).json()["status"]
            assert status == "succeeded", status
