"""The dashboard: `GET /dashboard` (the page), its static files, and two small read-only
endpoints the page needs that the rest of the API does not offer.

- `GET /dashboard` and `GET /dashboard/static/{path}`: open, no authentication (docs/api.md: the
  dashboard's static files are open). Files come from `service/static/` only; a path that
  leaves that folder is a 404.
- `GET /v1/whoami` (any valid key): the caller's key name, scopes and serial pattern, so the
  page shows the train / activate buttons only to a key that may use them.
- `GET /v1/devices/{serial}/models/{version}/sigma-curve` (scope `read`): the GRNN σ search
  curve per axis (CV mean squared error against σ) stored in the version's artifact; the
  version's `params` carry the chosen σ (`sigma_per_axis`) but not the curve.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse, RedirectResponse
from pydantic import BaseModel, Field

from service.api.deps import CurrentKey, DeviceDep, ModelCacheDep, ReadKey, SessionDep
from service.api.params import Serial, Version
from service.platform.auth import SCOPES
from service.platform.errors import ProblemError, version_not_found
from service.platform.strict_json import StrictJsonRoute
from service.queries import versions as version_queries

router = APIRouter(route_class=StrictJsonRoute)
STATIC_DIR = (Path(__file__).resolve().parent.parent / "static").resolve()

#: The page talks to this origin only (HTTP and its WebSocket); no inline script, no CDN.
_PAGE_HEADERS = {
    "Content-Security-Policy": (
        "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
        "connect-src 'self' ws: wss:; frame-ancestors 'none'; base-uri 'none'; form-action 'none'"
    ),
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-cache",
}
_MEDIA_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".md": "text/plain; charset=utf-8",
    ".svg": "image/svg+xml",
    ".png": "image/png",
    ".ico": "image/x-icon",
}


def _not_found(what: str) -> ProblemError:
    return ProblemError(404, "Not Found", f"no dashboard file {what!r}")


@router.api_route("/", methods=["GET", "HEAD"], include_in_schema=False)
def root() -> RedirectResponse:
    """The service's root is the dashboard."""
    return RedirectResponse("/dashboard", status_code=307)


@router.api_route("/dashboard", methods=["GET", "HEAD"], include_in_schema=False)
@router.api_route("/dashboard/", methods=["GET", "HEAD"], include_in_schema=False)
def dashboard_page() -> FileResponse:
    """The dashboard page (static HTML; it loads /dashboard/static/app.js)."""
    index = STATIC_DIR / "index.html"
    if not index.is_file():
        raise _not_found("index.html")
    return FileResponse(index, media_type=_MEDIA_TYPES[".html"], headers=_PAGE_HEADERS)


@router.api_route(
    "/dashboard/static/{file_path:path}", methods=["GET", "HEAD"], include_in_schema=False
)
def dashboard_static(file_path: str) -> FileResponse:
    """A file of the page (script, styles, vendored libraries); never outside static/."""
    target = (STATIC_DIR / file_path).resolve()
    if not target.is_relative_to(STATIC_DIR) or not target.is_file():
        raise _not_found(file_path)
    if any(part.startswith(".") or part == "__pycache__" for part in target.parts):
        raise _not_found(file_path)
    media_type = _MEDIA_TYPES.get(target.suffix.lower(), "application/octet-stream")
    return FileResponse(target, media_type=media_type, headers=_PAGE_HEADERS)


class WhoAmI(BaseModel):
    """The caller's API key."""

    name: str
    key_id: int | None = Field(description="null for the DRIFT_ADMIN_TOKEN key")
    scopes: list[str] = Field(description="as granted; `admin` implies every scope")
    effective_scopes: list[str] = Field(description="every scope the key may use")
    serial_pattern: str | None = Field(description="glob the key is bound to, or null")


@router.get(
    "/v1/whoami",
    operation_id="whoami",
    response_model=WhoAmI,
    tags=["keys"],
    summary="The calling key: name, scopes, serial pattern (for the dashboard)",
)
def whoami(key: CurrentKey) -> WhoAmI:
    """Who the bearer token is (401 when missing or unknown); reveals nothing else."""
    return WhoAmI(
        name=key.name,
        key_id=key.key_id,
        scopes=[s for s in SCOPES if s in key.scopes],
        effective_scopes=[s for s in SCOPES if key.has_scope(s)],
        serial_pattern=key.serial_pattern,
    )


class SigmaCurve(BaseModel):
    """One axis's served model and, for a GRNN on one feature, its σ search: the mean fold
    RMS (mg) of the leave-one-run-out error against σ (sorted by σ)."""

    choice: str = Field(description="The candidate served on this axis.")
    features: list[str] = Field(description="Its inputs.")
    sigma: list[float]
    rms_mg: list[float]
    sigma_chosen: float | None
    searched: bool = Field(
        description="false when there is no 1-D σ curve (σ given, or no GRNN on one feature)"
    )


class SigmaCurves(BaseModel):
    """`GET …/models/{version}/sigma-curve`."""

    serial: str
    version: int
    features: list[str]
    axes: dict[str, SigmaCurve]


@router.get(
    "/v1/devices/{serial}/models/{version}/sigma-curve",
    operation_id="getSigmaCurve",
    response_model=SigmaCurves,
    tags=["models"],
    summary="The GRNN σ search curve per axis of a model version (for plots)",
)
def sigma_curve(
    serial: Serial,
    version: Version,
    key: ReadKey,
    device: DeviceDep,
    session: SessionDep,
    cache: ModelCacheDep,
) -> SigmaCurves:
    """CV error against σ per axis, as searched at training (from the stored artifact)."""
    if version_queries.get_version(session, device.id, version) is None:
        raise version_not_found(serial, version)
    session.commit()  # give the connection back before a possible artifact load
    loaded = cache.get_sync(serial, version)
    if loaded is None:
        raise version_not_found(serial, version)
    model = loaded.model
    axes = {}
    for axis in model.axes_:
        curve = model.cv_curve_.get(axis) or {}
        chosen = model.sigma_.get(axis)
        one_d = bool(curve.get("sigma")) and not isinstance(curve["sigma"][0], list)
        axes[axis] = SigmaCurve(
            choice=model.choice_[axis],
            features=list(model.axis_features_[axis]),
            sigma=[float(v) for v in curve.get("sigma", [])] if one_d else [],
            rms_mg=[float(e) for e in curve.get("rms_mg", [])] if one_d else [],
            sigma_chosen=float(chosen) if isinstance(chosen, int | float) else None,
            searched=one_d and len(curve["sigma"]) > 1,
        )
    return SigmaCurves(serial=serial, version=version, features=list(model.features_), axes=axes)
