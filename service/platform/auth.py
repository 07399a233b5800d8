"""API keys: token hashing, scopes, serial patterns and the `CurrentKey` dependency."""

from __future__ import annotations

import fnmatch
import hashlib
import hmac
import re
import secrets
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy import select
from sqlalchemy.orm import Session

from service.platform.db import SessionDep
from service.platform.errors import ProblemError
from service.schemas.common import SERIAL_PATTERN

SCOPES = ("runs:write", "models:write", "stream", "read", "admin")
SERIAL_RE = re.compile(SERIAL_PATTERN)
# Serial patterns of keys: fnmatch-style globs over the serial alphabet, `*` and `?` only.
SERIAL_GLOB_RE = re.compile(r"^[A-Za-z0-9._*?-]{1,64}$")
TOKEN_PREFIX = "drk_"
_BEARER = {"WWW-Authenticate": "Bearer"}


def hash_token(token: str) -> str:
    """The sha256 hex digest of a token (the only form in which tokens are stored)."""
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def generate_token() -> str:
    """A new random API token (`drk_` + 43 url-safe characters)."""
    return TOKEN_PREFIX + secrets.token_urlsafe(32)


@dataclass(frozen=True)
class Principal:
    """The authenticated caller: its key, scopes and optional serial pattern."""

    key_id: int | None
    name: str
    scopes: frozenset[str]
    serial_pattern: str | None = None

    def has_scope(self, scope: str) -> bool:
        """True when the key carries `scope` (or `admin`, which implies every scope)."""
        return "admin" in self.scopes or scope in self.scopes

    def allows_serial(self, serial: str) -> bool:
        """True when the key may touch device `serial`."""
        return self.serial_pattern is None or fnmatch.fnmatchcase(serial, self.serial_pattern)


def validate_serial_pattern(pattern: str | None) -> str | None:
    """A key's serial pattern if valid (glob over serial characters with * and ?)."""
    if pattern is not None and not SERIAL_GLOB_RE.fullmatch(pattern):
        raise ValueError("serial pattern: 1-64 of A-Z a-z 0-9 . _ - and the wildcards * ?")
    return pattern


def validate_scopes(scopes: list[str]) -> list[str]:
    """`scopes` deduplicated, in the canonical order; ValueError for unknown ones."""
    unknown = sorted(set(scopes) - set(SCOPES))
    if unknown or not scopes:
        raise ValueError(f"scopes must be a non-empty subset of {', '.join(SCOPES)}")
    return [s for s in SCOPES if s in scopes]


def _admin_principal() -> Principal:
    return Principal(key_id=None, name="admin-token", scopes=frozenset(SCOPES))


def authenticate(session: Session, token: str, admin_token: str | None = None) -> Principal | None:
    """The principal of `token`, or None when unknown or revoked.

    `admin_token` (DRIFT_ADMIN_TOKEN) is compared in constant time and gives every scope.
    """
    from service.platform.tables import ApiKey

    if not token:
        return None
    if admin_token and hmac.compare_digest(token.encode("utf-8"), admin_token.encode("utf-8")):
        return _admin_principal()
    key = session.scalar(select(ApiKey).where(ApiKey.token_hash == hash_token(token)))
    if key is None or key.revoked_at is not None:
        return None
    return Principal(
        key_id=key.id,
        name=key.name,
        scopes=frozenset(key.scopes),
        serial_pattern=key.serial_pattern,
    )


def bearer_token(authorization: str | None) -> str | None:
    """The token of an `Authorization: Bearer <token>` header value, or None."""
    if not authorization:
        return None
    scheme, _, token = authorization.strip().partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        return None
    return token.strip()


def _admin_token(request: Request) -> str | None:
    secret = request.app.state.settings.admin_token
    return secret.get_secret_value() if secret is not None else None


def current_key(request: Request, session: SessionDep) -> Principal:
    """Dependency: the caller's principal; 401 problem when the token is missing or unknown."""
    token = bearer_token(request.headers.get("authorization"))
    if token is None:
        raise ProblemError(401, "Unauthorized", "missing bearer token", headers=_BEARER)
    principal = authenticate(session, token, _admin_token(request))
    if principal is None:
        raise ProblemError(401, "Unauthorized", "unknown or revoked token", headers=_BEARER)
    _check_rate(request, principal)
    request.state.principal = principal
    return principal


def _check_rate(request: Request, principal: Principal) -> None:
    """429 problem with `Retry-After` when the key used up its rate limit."""
    limiter = getattr(request.app.state, "rate_limiter", None)
    retry_after_s = None if limiter is None else limiter.refuse(principal)
    if retry_after_s is not None:
        raise ProblemError(
            429,
            "Too Many Requests",
            limiter.detail(),
            type="https://driftcomp.dev/problems/rate-limited",
            headers={"Retry-After": str(retry_after_s)},
        )


CurrentKey = Annotated[Principal, Depends(current_key)]


def check_scope(principal: Principal, scope: str) -> None:
    """403 problem unless the principal carries `scope`."""
    if not principal.has_scope(scope):
        raise ProblemError(403, "Forbidden", f"this key lacks the scope {scope!r}")


def check_serial(principal: Principal, serial: str) -> None:
    """403 problem when the key is bound to a serial pattern that `serial` does not match."""
    if not principal.allows_serial(serial):
        raise ProblemError(403, "Forbidden", "this key may not access this device")


def require_scope(scope: str) -> Callable[..., Principal]:
    """A dependency returning the principal if it has `scope` (403 otherwise).

    When the route has a `{serial}` path parameter, the key's serial pattern is checked too.
    """
    if scope not in SCOPES:
        raise ValueError(f"unknown scope {scope!r}")

    def dependency(request: Request, principal: CurrentKey) -> Principal:
        check_scope(principal, scope)
        serial = request.path_params.get("serial")
        if serial is not None:
            check_serial(principal, serial)
        return principal

    dependency.__name__ = f"require_scope_{scope.replace(':', '_')}"
    return dependency


ReadKey = Annotated[Principal, Depends(require_scope("read"))]
RunsWriteKey = Annotated[Principal, Depends(require_scope("runs:write"))]
ModelsWriteKey = Annotated[Principal, Depends(require_scope("models:write"))]
StreamKey = Annotated[Principal, Depends(require_scope("stream"))]
AdminKey = Annotated[Principal, Depends(require_scope("admin"))]
