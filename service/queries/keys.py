"""API key queries: who a token is, create (returns the token once), list, revoke."""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.platform.auth import (
    Principal,
    admin_principal,
    generate_token,
    hash_token,
    is_admin_token,
    validate_scopes,
    validate_serial_pattern,
)
from service.platform.tables import ApiKey, utcnow
from service.serving.notify import Revocation, publish


def authenticate(session: Session, token: str, admin_token: str | None = None) -> Principal | None:
    """The principal of `token`, or None when unknown or revoked; `admin_token`
    (DRIFT_ADMIN_TOKEN) gives every scope."""
    if not token:
        return None
    if is_admin_token(token, admin_token):
        return admin_principal()
    key = session.scalar(select(ApiKey).where(ApiKey.token_hash == hash_token(token)))
    if key is None or key.revoked_at is not None:
        return None
    return Principal(
        key_id=key.id,
        name=key.name,
        scopes=frozenset(key.scopes),
        serial_pattern=key.serial_pattern,
    )


def create_key(
    session: Session, name: str, scopes: list[str], serial_pattern: str | None = None
) -> tuple[ApiKey, str]:
    """Store a new key (hashed) and return it with its token (shown only this once)."""
    scopes = validate_scopes(scopes)
    validate_serial_pattern(serial_pattern)
    if not name or len(name) > 100:
        raise ValueError("name: 1-100 characters")
    token = generate_token()
    key = ApiKey(
        name=name,
        token_hash=hash_token(token),
        prefix=token[:12],
        scopes=scopes,
        serial_pattern=serial_pattern,
    )
    session.add(key)
    session.flush()
    return key, token


def list_keys(session: Session) -> list[ApiKey]:
    """Every key (revoked ones included), oldest first."""
    return list(session.scalars(select(ApiKey).order_by(ApiKey.id)))


def revoke_key(session: Session, key_id: int) -> ApiKey | None:
    """Mark a key revoked (idempotent); None when there is no such key."""
    key = session.get(ApiKey, key_id)
    if key is not None and key.revoked_at is None:
        key.revoked_at = utcnow()
        publish(session, Revocation(key_id))  # open streams on every replica end, on commit
    return key


def revoked_keys(session: Session, key_ids: list[int]) -> set[int]:
    """The ids among `key_ids` of keys that are revoked."""
    stmt = select(ApiKey.id).where(ApiKey.id.in_(key_ids), ApiKey.revoked_at.is_not(None))
    return set(session.scalars(stmt))
