"""Who may do what: a request's or a stream start's key, checked in one order with one set
of answers, for HTTP (service.api.deps) and both stream ports (service.streaming.start).

The order: a token at all (401), a known and unrevoked key (401), the key's rate limit
(429, with the seconds to wait), its scope (403), the device its serial pattern allows
(403). Each refusal is a `ProblemError`; HTTP answers it as problem+json, a stream as an
error message and its close code.
"""

from __future__ import annotations

from sqlalchemy.orm import Session

from service.platform.auth import Principal
from service.platform.errors import ProblemError
from service.platform.ratelimit import RateLimiter
from service.platform.settings import Settings
from service.queries.keys import authenticate

#: What a 401 tells an HTTP client to send.
BEARER = {"WWW-Authenticate": "Bearer"}
RATE_LIMITED = "https://driftcomp.dev/problems/rate-limited"


def authorize(
    session: Session,
    settings: Settings,
    limiter: RateLimiter | None,
    token: str | None,
    scope: str | None = None,
    serial: str | None = None,
    *,
    missing: str = "missing bearer token",
) -> Principal:
    """The key of `token`, when it may use `scope` (None: any) on device `serial` (None:
    no device); ProblemError 401, 429 or 403 otherwise (`missing`: how the 401 names an
    absent token at this door)."""
    if not token:
        raise ProblemError(401, "Unauthorized", missing, headers=BEARER)
    admin = settings.admin_token
    principal = authenticate(session, token, admin.get_secret_value() if admin else None)
    if principal is None:
        raise ProblemError(401, "Unauthorized", "unknown or revoked token", headers=BEARER)
    retry_after_s = None if limiter is None else limiter.refuse(principal)
    if retry_after_s is not None:
        raise ProblemError(
            429,
            "Too Many Requests",
            limiter.detail(),
            type=RATE_LIMITED,
            headers={"Retry-After": str(retry_after_s)},
        )
    if scope is not None and not principal.has_scope(scope):
        raise ProblemError(403, "Forbidden", f"this key lacks the scope {scope!r}")
    if serial is not None:
        check_serial(principal, serial)
    return principal


def check_serial(principal: Principal, serial: str) -> None:
    """403 problem when the key is bound to a serial pattern that `serial` does not match."""
    if not principal.allows_serial(serial):
        raise ProblemError(403, "Forbidden", "this key may not access this device")
