"""The routers' dependencies, defined once: the process's objects (kept on `app.state` by
the lifespan), typed; one database session per request; the caller's key and its scope;
a device by its serial.

A router never reaches `app.state` itself: it declares what it needs, e.g.
`settings: SettingsDep, key: ReadKey, device: DeviceDep`. The functions that give them work
for HTTP requests and WebSockets alike (`HTTPConnection`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Annotated

from fastapi import Depends
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker
from starlette.requests import HTTPConnection

from service.api.params import Serial
from service.platform.access import authorize
from service.platform.auth import SCOPES, Principal, bearer_token
from service.platform.db import session_scope
from service.platform.errors import device_not_found
from service.platform.metrics import Metrics
from service.platform.ratelimit import RateLimiter
from service.platform.settings import Settings
from service.platform.tables import Device
from service.queries import devices as device_queries
from service.serving.cache import ModelCache
from service.streaming.services import StreamServices
from service.training.waiters import JobWaiters
from service.upload.body import UploadLimits

# ------------------------------------------------------------ the process's objects


def settings_of(conn: HTTPConnection) -> Settings:
    return conn.app.state.settings


def metrics_of(conn: HTTPConnection) -> Metrics:
    return conn.app.state.metrics


def model_cache_of(conn: HTTPConnection) -> ModelCache:
    return conn.app.state.model_cache


def rate_limiter_of(conn: HTTPConnection) -> RateLimiter:
    return conn.app.state.rate_limiter


def session_factory_of(conn: HTTPConnection) -> sessionmaker:
    return conn.app.state.session_factory


def engine_of(conn: HTTPConnection) -> Engine:
    return conn.app.state.engine


def job_waiters_of(conn: HTTPConnection) -> JobWaiters:
    return conn.app.state.job_waiters


def upload_limits_of(conn: HTTPConnection) -> UploadLimits:
    return conn.app.state.upload_limits


def stream_services_of(conn: HTTPConnection) -> StreamServices:
    return StreamServices.of(conn.app.state)


SettingsDep = Annotated[Settings, Depends(settings_of)]
MetricsDep = Annotated[Metrics, Depends(metrics_of)]
ModelCacheDep = Annotated[ModelCache, Depends(model_cache_of)]
RateLimiterDep = Annotated[RateLimiter, Depends(rate_limiter_of)]
SessionFactoryDep = Annotated[sessionmaker, Depends(session_factory_of)]
EngineDep = Annotated[Engine, Depends(engine_of)]
JobWaitersDep = Annotated[JobWaiters, Depends(job_waiters_of)]
StreamServicesDep = Annotated[StreamServices, Depends(stream_services_of)]
UploadLimitsDep = Annotated[UploadLimits, Depends(upload_limits_of)]


def get_session(factory: SessionFactoryDep) -> Iterator[Session]:
    """One session per request (commit on success, rollback on error)."""
    with session_scope(factory) as session:
        yield session


SessionDep = Annotated[Session, Depends(get_session)]

# --------------------------------------------------------------------------- keys


def current_key(
    conn: HTTPConnection, session: SessionDep, settings: SettingsDep, limiter: RateLimiterDep
) -> Principal:
    """The caller's key, whatever its scope (`service.platform.access.authorize`: 401, 429)."""
    token = bearer_token(conn.headers.get("authorization"))
    principal = authorize(session, settings, limiter, token)
    conn.state.principal = principal
    return principal


CurrentKey = Annotated[Principal, Depends(current_key)]


def require_scope(scope: str) -> Callable[..., Principal]:
    """A dependency giving the caller's key if it has `scope`; when the route has a
    `{serial}` path parameter, the key's serial pattern is checked too
    (`service.platform.access.authorize`: 401, 429, 403)."""
    if scope not in SCOPES:
        raise ValueError(f"unknown scope {scope!r}")

    def dependency(
        conn: HTTPConnection, session: SessionDep, settings: SettingsDep, limiter: RateLimiterDep
    ) -> Principal:
        token = bearer_token(conn.headers.get("authorization"))
        serial = conn.path_params.get("serial")
        principal = authorize(session, settings, limiter, token, scope, serial)
        conn.state.principal = principal
        return principal

    dependency.__name__ = f"require_scope_{scope.replace(':', '_')}"
    return dependency


ReadKey = Annotated[Principal, Depends(require_scope("read"))]
RunsWriteKey = Annotated[Principal, Depends(require_scope("runs:write"))]
ModelsWriteKey = Annotated[Principal, Depends(require_scope("models:write"))]
StreamKey = Annotated[Principal, Depends(require_scope("stream"))]
AdminKey = Annotated[Principal, Depends(require_scope("admin"))]

# ------------------------------------------------------------------------ devices


def existing_device(serial: Serial, session: SessionDep) -> Device:
    """The device `serial` (404 when it has never uploaded). Declare it after the route's
    key, so that a caller without the right key learns nothing of which devices exist."""
    device = device_queries.get_device(session, serial)
    if device is None:
        raise device_not_found(serial)
    return device


DeviceDep = Annotated[Device, Depends(existing_device)]
