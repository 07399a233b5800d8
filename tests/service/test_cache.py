"""ModelCache: LRU, sha256 check, activation notices (also from another process)."""

from __future__ import annotations

import time

import pytest
from sqlalchemy import update

from service.platform.tables import Device, ModelVersion
from service.serving.cache import ArtifactError, ModelCache
from service.serving.notify import Activation, publish
from tests.service.helpers import ADMIN, seed_device, train


@pytest.fixture
def three_versions(client, monkeypatch):
    seed_device(client, "K-1")
    for _ in range(3):
        assert train(client, "K-1", {"params": {"sigma": 10.0}}).status_code == 201
    return client


def test_lru_is_bounded_and_counts_loads(three_versions):
    cache = ModelCache(three_versions.app.state.session_factory, size=2)
    a = cache.get_sync("K-1", 1)
    assert a.version == 1 and a.axes == ["x"] and cache.loads == 1
    assert cache.get_sync("K-1", 1) is a and cache.loads == 1
    cache.get_sync("K-1", 2)
    cache.get_sync("K-1", 3)  # evicts version 1
    assert len(cache) == 2
    assert cache.get_sync("K-1", 1) is not a and cache.loads == 4
    assert cache.get_sync("K-1", 9) is None
    assert cache.get_sync("NOPE", 1) is None


def test_a_corrupted_artifact_is_refused(three_versions, db_engine):
    with db_engine.begin() as conn:
        conn.execute(
            update(ModelVersion).where(ModelVersion.version == 2).values(artifact_sha256="0" * 64)
        )
    cache = ModelCache(three_versions.app.state.session_factory)
    with pytest.raises(ArtifactError):
        cache.get_sync("K-1", 2)


def test_an_activation_in_another_process_is_seen_within_a_second(three_versions, db_engine):
    cache = three_versions.app.state.model_cache
    cache.watch("K-1", 3)
    try:
        assert cache.active_version("K-1") == 3
        with db_engine.begin() as conn:  # as another API process would
            conn.execute(update(Device).where(Device.serial == "K-1").values(active_version=1))
            publish(conn, Activation("K-1", 1))  # PostgreSQL: the notice; SQLite: the poll
        deadline = time.monotonic() + 1.0
        while cache.active_version("K-1") != 1 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert cache.active_version("K-1") == 1
    finally:
        cache.unwatch("K-1")
    assert cache.watched() == []


def test_an_activation_through_this_process_is_noted_at_once(three_versions):
    cache = three_versions.app.state.model_cache
    cache.watch("K-1", 3)
    try:
        three_versions.post("/v1/devices/K-1/models/2/activate", headers=ADMIN)
        assert cache.active_version("K-1") == 2
    finally:
        cache.unwatch("K-1")
    assert cache.active_version("K-1") is None  # not watched: not tracked
