"""API keys: tokens and their hashes, scopes, serial patterns, the principal of a key (the
routers' key dependencies are `service.api.deps`; the key queries `service.queries.keys`)."""

from __future__ import annotations

import fnmatch
import hashlib
import hmac
import re
import secrets
from dataclasses import dataclass

from service.schemas.common import SERIAL_PATTERN

SCOPES = ("runs:write", "models:write", "stream", "read", "admin")
SERIAL_RE = re.compile(SERIAL_PATTERN)
# Serial patterns of keys: fnmatch-style globs over the serial alphabet, `*` and `?` only.
SERIAL_GLOB_RE = re.compile(r"^[A-Za-z0-9._*?-]{1,64}$")
TOKEN_PREFIX = "drk_"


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


def admin_principal() -> Principal:
    """The principal of DRIFT_ADMIN_TOKEN: every scope, no serial pattern."""
    return Principal(key_id=None, name="admin-token", scopes=frozenset(SCOPES))


def is_admin_token(token: str, admin_token: str | None) -> bool:
    """True when `token` is the configured admin token (compared in constant time)."""
    return bool(admin_token) and hmac.compare_digest(
        token.encode("utf-8"), admin_token.encode("utf-8")
    )


def bearer_token(authorization: str | None) -> str | None:
    """The token of an `Authorization: Bearer <token>` header value, or None."""
    if not authorization:
        return None
    scheme, _, token = authorization.strip().partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        return None
    return token.strip()
