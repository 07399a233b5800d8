"""A stream's start message: parsed and validated, then its key, device and model resolved
in one short database session (`StreamSession.open` calls these; no socket here)."""

from __future__ import annotations

from pydantic import ValidationError

from service.platform.access import authorize
from service.platform.auth import SERIAL_RE, Principal
from service.platform.db import session_scope
from service.platform.errors import ProblemError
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
    session (blocking: run it in a thread). Close 401/403/404/409/429 when refused: the key
    is checked as an HTTP request's is (`service.platform.access.authorize`)."""
    if not SERIAL_RE.fullmatch(serial):
        raise Close(CloseCode.POLICY, 404, "invalid serial number")
    with session_scope(services.session_factory) as session:
        try:
            principal = authorize(
                session,
                services.settings,
                services.rate_limiter,
                token,
                "stream",
                serial,
                missing="missing token (Authorization header or start.token)",
            )
            loaded, active = resolve_model(session, services.cache, serial, start.version)
        except ProblemError as exc:
            raise _refused(exc) from exc
    return loaded, active, principal


def _refused(exc: ProblemError) -> Close:
    """A refusal as a stream's close: 1013 for the rate limit (with the seconds to wait),
    1008 for the rest."""
    if exc.status == 429:
        retry_after_s = int((exc.headers or {}).get("Retry-After", 1))
        return Close(
            CloseCode.OVERLOADED,
            429,
            f"{exc.detail} (a stream start is one); retry after {retry_after_s} s",
            retry_after_s=retry_after_s,
        )
    return Close(CloseCode.POLICY, exc.status, exc.detail or exc.title)
