"""RFC 9457 problem details (`application/problem+json`) for every error the service returns."""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect
from starlette.responses import Response
from starlette.routing import Match

logger = logging.getLogger("service.platform.errors")

PROBLEM_JSON = "application/problem+json"
PROBLEM_BASE = "https://driftcomp.dev/problems/"


def _title(status: int) -> str:
    try:
        return HTTPStatus(status).phrase
    except ValueError:
        return "Error"


class ProblemError(Exception):
    """An error answered as a problem document: raise it anywhere in a request."""

    def __init__(
        self,
        status: int,
        title: str | None = None,
        detail: str | None = None,
        *,
        type: str | None = None,
        errors: Sequence[Mapping[str, Any]] | None = None,
        headers: Mapping[str, str] | None = None,
    ) -> None:
        super().__init__(detail or title or _title(status))
        self.status = status
        self.title = title or _title(status)
        self.detail = detail
        self.type = type
        self.errors = [dict(e) for e in errors] if errors is not None else None
        self.headers = dict(headers) if headers else None


def problem_body(
    status: int,
    title: str | None = None,
    detail: str | None = None,
    *,
    type: str | None = None,
    errors: Sequence[Mapping[str, Any]] | None = None,
) -> dict[str, Any]:
    """The JSON body of a problem document."""
    body: dict[str, Any] = {
        "type": type or "about:blank",
        "title": title or _title(status),
        "status": status,
        "detail": detail if detail is not None else (title or _title(status)),
    }
    if errors is not None:
        body["errors"] = [dict(e) for e in errors]
    return body


def problem_response(
    status: int,
    title: str | None = None,
    detail: str | None = None,
    *,
    type: str | None = None,
    errors: Sequence[Mapping[str, Any]] | None = None,
    headers: Mapping[str, str] | None = None,
) -> JSONResponse:
    """A `JSONResponse` carrying a problem document."""
    return JSONResponse(
        problem_body(status, title, detail, type=type, errors=errors),
        status_code=status,
        headers=dict(headers) if headers else None,
        media_type=PROBLEM_JSON,
    )


#: Our words for pydantic's error types where its own read oddly here (a float field given
#: the string "NaN" is parsed, then refused as not finite).
_MESSAGES = {"finite_number": "not a finite number"}


def validation_errors(errors: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Pydantic/FastAPI error dicts reduced to `[{loc, msg}]` (JSON-safe)."""
    out = []
    for e in errors:
        loc = [x if isinstance(x, int) else str(x) for x in e.get("loc", ())]
        msg = _MESSAGES.get(str(e.get("type")), str(e.get("msg", "invalid")))
        if e.get("type") == "value_error" and "error" in (e.get("ctx") or {}):
            msg = str(e["ctx"]["error"])  # a rule's own message, without pydantic's prefix
        out.append({"loc": loc, "msg": msg})
    return out


def format_loc(loc: Sequence[Any]) -> str:
    """A place in a request as a reader writes it: `axes.x[17]`, `query.limit` (the
    body's own fields without the leading `body`)."""
    parts = list(loc[1:] if loc and loc[0] == "body" else loc)
    text = ""
    for part in parts:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text or "body"


def validation_problem(
    errors: Sequence[Mapping[str, Any]], detail: str | None = None
) -> ProblemError:
    """A 422 `ProblemError` listing `errors` ([{loc, msg}])."""
    errs = validation_errors(errors)
    if detail is None:
        detail = "; ".join(f"{format_loc(e['loc'])}: {e['msg']}" for e in errs[:5])
    return ProblemError(
        422,
        "Validation failed",
        detail or "invalid input",
        type=PROBLEM_BASE + "validation",
        errors=errs,
    )


def device_not_found(serial: str) -> ProblemError:
    """The one 404 of a device that does not exist (never uploaded a run)."""
    return ProblemError(404, "Not Found", f"device {serial!r} does not exist")


def version_not_found(serial: str, version: int) -> ProblemError:
    """The one 404 of a model version that does not exist."""
    return ProblemError(404, "Not Found", f"device {serial!r} has no model version {version}")


async def _problem_error(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ProblemError)
    return problem_response(
        exc.status, exc.title, exc.detail, type=exc.type, errors=exc.errors, headers=exc.headers
    )


_METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS")


def allowed_methods(request: Request) -> str:
    """Every method some route of the request's path answers (a 405's `Allow`: Starlette
    names only the first route of the path that matched, and a path may have several).
    Asked of the router itself, so included routers and mounts answer as they route."""
    allowed = [
        method
        for method in _METHODS
        if any(
            route.matches({**request.scope, "method": method})[0] is Match.FULL
            for route in request.app.router.routes
        )
    ]
    return ", ".join(allowed)


async def _http_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    detail = exc.detail if isinstance(exc.detail, str) else _title(exc.status_code)
    headers = dict(exc.headers or {})
    if exc.status_code == 405:
        headers["Allow"] = allowed_methods(request)
    return problem_response(exc.status_code, None, detail, headers=headers or None)


async def _request_validation_error(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    return await _problem_error(_request, validation_problem(exc.errors()))


#: SQLAlchemy errors that mean "the database is unreachable right now" (not bad input).
def _outage_errors() -> tuple[type[BaseException], ...]:
    from sqlalchemy import exc as sa_exc

    return (
        sa_exc.OperationalError,
        sa_exc.InterfaceError,
        sa_exc.DisconnectionError,
        sa_exc.TimeoutError,
    )


def is_outage(exc: BaseException) -> bool:
    """True when `exc` says the database cannot be reached (connection refused, lost, pool
    timeout); SQLite's "database is locked" is an OperationalError too and is also transient."""
    return isinstance(exc, _outage_errors())


async def _database_unavailable(request: Request, exc: Exception) -> JSONResponse:
    logger.warning(
        "database unavailable on %s %s: %s",
        request.method,
        request.url.path,
        str(exc).splitlines()[0] if str(exc) else type(exc).__name__,
    )
    retry = str(int(getattr(request.app.state.settings, "db_retry_after_s", 2)))
    return problem_response(
        503,
        "Service Unavailable",
        "the database is unreachable; nothing was stored; try again later",
        type=PROBLEM_BASE + "database-unavailable",
        headers={"Retry-After": retry},
    )


#: What nginx logs for a request whose client went away before the answer: no server fault.
CLIENT_CLOSED_REQUEST = 499


async def _client_disconnected(request: Request, exc: Exception) -> Response:
    logger.info("client disconnected during %s %s", request.method, request.url.path)
    return Response(status_code=CLIENT_CLOSED_REQUEST)  # never delivered; counted and logged


async def _unexpected_error(request: Request, exc: Exception) -> JSONResponse:
    logger.exception("unhandled error on %s %s", request.method, request.url.path, exc_info=exc)
    return problem_response(500, None, "internal error; see the server log")


PROBLEM_SCHEMA: dict[str, Any] = {
    "title": "Problem",
    "description": "RFC 9457 problem details",
    "type": "object",
    "required": ["type", "title", "status", "detail"],
    "properties": {
        "type": {"type": "string"},
        "title": {"type": "string"},
        "status": {"type": "integer", "minimum": 400, "maximum": 599},
        "detail": {"type": "string"},
        "errors": {
            "type": "array",
            "items": {
                "type": "object",
                "required": ["loc", "msg"],
                "properties": {
                    "loc": {
                        "type": "array",
                        "items": {"anyOf": [{"type": "string"}, {"type": "integer"}]},
                    },
                    "msg": {"type": "string"},
                },
            },
        },
    },
}
_PROBLEM_REF = {"$ref": "#/components/schemas/Problem"}
_AUTH_RESPONSES = {
    "401": "No token, or an unknown or revoked one",
    "403": "The key lacks the scope, or is bound to other serials",
    "429": "Rate limit of the key exceeded (`Retry-After` says when to retry)",
}
_PROBLEM_CONTENT = {PROBLEM_JSON: {"schema": _PROBLEM_REF}}


#: What any request body may get before its route reads it (service.platform.middleware).
_BODY_RESPONSES = {
    "400": "Content-Encoding gzip on a body that is not gzip",
    "408": "the body did not arrive in time (stalled, or slower than the minimum rate)",
    "413": "the body, as sent or inflated, is larger than the limit",
    "415": "a Content-Encoding other than gzip or identity, or a media type not taken",
}


def document_problems(schema: dict[str, Any]) -> dict[str, Any]:
    """Make the OpenAPI document say what the service does on errors: every 4xx/5xx
    response is `application/problem+json` (`Problem`), declared ones and the `default`.

    FastAPI documents its own 422 body (`HTTPValidationError`, application/json), which the
    service never sends; that is replaced. Idempotent.
    """
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    components["Problem"] = PROBLEM_SCHEMA
    for name in ("HTTPValidationError", "ValidationError"):
        components.pop(name, None)
    schema["components"].setdefault("securitySchemes", {})["bearer"] = {
        "type": "http",
        "scheme": "bearer",
        "description": "An API key: `Authorization: Bearer <token>` (docs/api.md, Rules).",
    }
    for path, path_item in schema.get("paths", {}).items():
        for operation in path_item.values():
            if not isinstance(operation, dict) or "responses" not in operation:
                continue
            responses = operation["responses"]
            if path.startswith("/v1/"):  # every /v1 route needs a key (docs/api.md, Rules)
                operation.setdefault("security", [{"bearer": []}])
                for status, description in _AUTH_RESPONSES.items():
                    responses.setdefault(status, {"description": description})
                if "{" in path:
                    responses.setdefault("404", {"description": "No such resource"})
                if "requestBody" in operation:  # every body passes BodyLimitMiddleware
                    for status, description in _BODY_RESPONSES.items():
                        responses.setdefault(status, {"description": description})
            for status, response in list(responses.items()):
                if status[:1] in ("4", "5"):
                    response["content"] = dict(_PROBLEM_CONTENT)
                    if status == "422":
                        response["description"] = "Validation failed (problem+json)"
            responses.setdefault(
                "default",
                {"description": "An error (problem+json)", "content": dict(_PROBLEM_CONTENT)},
            )
    return schema


def install_handlers(app: FastAPI) -> None:
    """Register the problem+json handlers on `app`."""
    app.add_exception_handler(ProblemError, _problem_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(RequestValidationError, _request_validation_error)
    for outage in _outage_errors():
        app.add_exception_handler(outage, _database_unavailable)
    app.add_exception_handler(ClientDisconnect, _client_disconnected)
    app.add_exception_handler(Exception, _unexpected_error)
