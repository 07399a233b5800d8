"""run_worker: the loop of `drift worker` and of the in-process worker thread."""

from __future__ import annotations

import threading

from service.training.jobs import default_worker_id, run_worker
from tests.service.helpers import make_client, seed_device, train, wait_job


def test_a_separate_worker_trains_and_stops(settings):
    worker_settings = settings.model_copy(update={"worker_poll_s": 0.05})
    with make_client(settings, in_process_worker=False) as c:
        assert c.app.state.worker_thread is None
        seed_device(c, "W-1")
        job_id = train(c, "W-1", wait=False).json()["job"]["id"]
        stop = threading.Event()
        # its own engine, as `drift worker` has
        thread = threading.Thread(target=run_worker, args=(worker_settings, stop))
        thread.start()
        try:
            job = wait_job(c, job_id)
        finally:
            stop.set()
            thread.join(timeout=10)
        assert not thread.is_alive()
        assert job["status"] == "succeeded" and job["model_version"] == 1


def test_the_in_process_worker_stops_with_the_app(settings):
    with make_client(settings, in_process_worker=True) as c:
        thread = c.app.state.worker_thread
        assert thread.is_alive()
    assert not thread.is_alive()


def test_worker_ids_are_unique_and_fit_the_column():
    a, b = default_worker_id(), default_worker_id()
    assert a != b and len(a) <= 64
