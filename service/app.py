"""The FastAPI application factory: routers, error handlers, middleware, lifespan."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware

from service import dataplane
from service.api import compensate, dashboard, devices, jobs, ops, runs, stream, versions
from service.api.openapi import install_openapi
from service.platform.db import make_engine, make_session_factory
from service.platform.errors import install_handlers
from service.platform.metrics import make_metrics
from service.platform.middleware import BodyLimitMiddleware, RequestLogMiddleware
from service.platform.ratelimit import RateLimiter
from service.platform.settings import Settings, get_settings
from service.platform.strict_query import SingleValuedQuery
from service.serving import background as serving
from service.training import worker
from service.upload.body import UploadLimits

logger = logging.getLogger("service.app")

DESCRIPTION = """\
Removes the zero drift of MEMS accelerometers (wavelet packets + GRNN).

* Authentication: `Authorization: Bearer <token>`; scopes `runs:write`, `models:write`,
  `stream`, `read`, `admin` (admin implies every scope). Keys may be bound to a serial
  pattern (glob with `*` and `?`).
* Errors: RFC 9457 `application/problem+json` (`type`, `title`, `status`, `detail`, and
  `errors` [{`loc`, `msg`}] for validation).
* Strict JSON: a key twice in one object of a body, nesting deeper than any body needs, or a
  query parameter given twice (only array parameters may repeat) is 422.
* Lists: `?limit=` (default 50, max 500), `?cursor=`; `{"items": [...], "next_cursor": ...}`.
"""


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the application (settings from the environment unless given)."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        engine = make_engine(settings.database_url, settings.db_connect_timeout_s)
        app.state.engine = engine
        app.state.session_factory = make_session_factory(engine)
        app.state.upload_limits = UploadLimits.for_settings(settings)
        await serving.start(app)
        await dataplane.start(app)
        worker.start(app)
        logger.info("app started (database %s)", engine.url.render_as_string(hide_password=True))
        try:
            yield
        finally:
            await dataplane.stop(app)
            await worker.stop(app)
            await serving.stop(app)
            engine.dispose()

    app = FastAPI(
        title="driftcomp",
        version="1.0.0",
        description=DESCRIPTION,
        lifespan=lifespan,
        docs_url=None,  # served by install_openapi from the vendored Swagger UI
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.metrics = make_metrics()
    app.state.rate_limiter = RateLimiter(settings.rate_limit_per_min, settings.rate_limit_burst)
    install_handlers(app)

    # Every router carries its full path (`/v1/...`); none is mounted with a prefix.
    for module in (ops, devices, runs, versions, jobs, compensate, stream, dashboard):
        app.include_router(module.router)

    # innermost first: the problems these two answer themselves are logged and get CORS
    # headers
    app.add_middleware(SingleValuedQuery)
    app.add_middleware(BodyLimitMiddleware, settings=settings)
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["*"],
            allow_headers=["Authorization", "Content-Type", "X-Request-ID"],
            expose_headers=["Location", "X-Request-ID"],
        )
    app.add_middleware(RequestLogMiddleware, metrics=app.state.metrics)
    install_openapi(app, components={**runs.BODY_COMPONENTS, **compensate.BODY_COMPONENTS})
    return app
