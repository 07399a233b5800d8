"""A stream's start message: parsed and validated, then its key, device and model resolved
in one short database session (`StreamSession.open` calls these; no socket here)."""

from __future__ import annotations

from pydantic import ValidationError

from service.platform.auth import SERIAL_RE, Principal
from service.platform.db import session_scope
from service.platform.errors import ProblemError
from service.queries.keys import authenticate
from service.schemas.stream import CloseCode, StartMessage
from service.serving.cache import LoadedModel
from service.serving.resolve import resolve_model
from service.streaming.errors import Close, check_size, invalid, parse_json
from service.streaming.services import StreamServices


def parse_start(message: str | bytes, max_bytes: int) -> StartMessage:
    """The first message of a stream as a StartMessage (Close when it is not one)."""
    if not isinstance(message, str):
        check_size(message, max_bytes)
        raise Close(CloseCode.UNSUPPORTED, 400, "the first message must be a text start message")
    check_size(message, max_bytes)
    raw = parse_json(message)
    if raw.get("type") != "start":
        raise Close(CloseCode.UNSUPPORTED, 400, "the first message must be {'type': 'start'}")
    try:
        return StartMessage.model_validate(raw)
    except ValidationError as exc:
        first = exc.errors()[0]
        loc = ".".join(str(p) for p in first["loc"])
        raise invalid(f"invalid start message: {loc}: {first['msg']}") from exc


def resolve_start(
    services: StreamServices, serial: str, token: str | None, start: StartMessage
) -> tuple[LoadedModel, int | None, Principal]:
    """(the model, the device's active version, the key) of a start, in one short database
    session (blocking: run it in a thread). Close 401/403/404/409/429 when refused."""
    if not token:
        raise Close(CloseCode.POLICY, 401, "missing token (Authorization header or start.token)")
    if not SERIAL_RE.fullmatch(serial):
        raise Close(CloseCode.POLICY, 404, "invalid serial number")
    admin = services.settings.admin_token
    with session_scope(services.session_factory) as session:
        principal = authenticate(
            session, token, admin.get_secret_value() if admin is not None else None
        )
        if principal is None:
            raise Close(CloseCode.POLICY, 401, "unknown or revoked token")
        _check_rate(services, principal)
        if not principal.has_scope("stream"):
            raise Close(CloseCode.POLICY, 403, "this key lacks the scope 'stream'")
        if not principal.allows_serial(serial):
            raise Close(CloseCode.POLICY, 403, "this key may not access this device")
        try:
            loaded, active = resolve_model(session, services.cache, serial, start.version)
        except ProblemError as exc:
            raise Close(CloseCode.POLICY, exc.status, exc.detail or exc.title) from exc
    return loaded, active, principal


def _check_rate(services: StreamServices, principal: Principal) -> None:
    """Close 1013 with 429 when the key used up its rate limit: a start takes a token from
    the key's bucket, the one its HTTP requests take from (service.platform.ratelimit)."""
    limiter = services.rate_limiter
    retry_after_s = None if limiter is None else limiter.refuse(principal)
    if retry_after_s is not None:
        raise Close(
            CloseCode.OVERLOADED,
            429,
            f"{limiter.detail()} (a stream start is one); retry after {retry_after_s} s",
            retry_after_s=retry_after_s,
        )
