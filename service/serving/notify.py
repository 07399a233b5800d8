"""Change notices pushed by PostgreSQL: the one channel, the payload codec, and `publish`.

A transaction that activates a model version, revokes a key or finishes a training job also
sends a notice on
`CHANNEL` (`pg_notify`); PostgreSQL delivers it to every listening process when, and only
when, that transaction commits, in commit order. Each API process listens
(`service.serving.listener`) and updates its model cache as notices arrive, so an activation or a
revocation reaches open streams on every replica without waiting for a poll.

The payload is a small JSON object: `{"serial": ..., "version": ...}` for an activation,
`{"key_id": ...}` for a revocation, `{"job_id": ...}` for a finished job (it wakes the
requests that wait for it, `service.training.waiters`). `encode` and `decode` are its only
writer and reader. On SQLite `publish` does nothing: there, the cache's poll is the only way.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass

from sqlalchemy import Connection, text
from sqlalchemy.orm import Session

log = logging.getLogger(__name__)

#: The one LISTEN/NOTIFY channel of the service (an SQL identifier: lower case, no quotes).
CHANNEL = "drift_changes"

_NOTIFY = text("SELECT pg_notify(:channel, :payload)")


@dataclass(frozen=True)
class Activation:
    """`serial`'s active version became `version`."""

    serial: str
    version: int


@dataclass(frozen=True)
class Revocation:
    """The API key `key_id` was revoked."""

    key_id: int


@dataclass(frozen=True)
class JobFinished:
    """The training job `job_id` succeeded or failed."""

    job_id: str


Change = Activation | Revocation | JobFinished


def encode(change: Change) -> str:
    """The notice payload of a change (compact JSON; PostgreSQL allows up to 8000 bytes)."""
    if isinstance(change, Activation):
        body: dict = {"serial": change.serial, "version": int(change.version)}
    elif isinstance(change, Revocation):
        body = {"key_id": int(change.key_id)}
    else:
        body = {"job_id": change.job_id}
    return json.dumps(body, separators=(",", ":"))


def decode(payload: str) -> Change | None:
    """The change a payload describes, or None for one this code does not know (a newer
    replica's notice, or a hand-sent NOTIFY): ignored rather than fatal to the listener."""
    try:
        body = json.loads(payload)
    except ValueError:
        return None
    if not isinstance(body, dict):
        return None
    serial, version, key_id = body.get("serial"), body.get("version"), body.get("key_id")
    if isinstance(serial, str) and _is_int(version):
        return Activation(serial, version)
    if _is_int(key_id):
        return Revocation(key_id)
    job_id = body.get("job_id")
    if isinstance(job_id, str):
        return JobFinished(job_id)
    return None


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def publish(target: Session | Connection, change: Change) -> None:
    """Send `change` within `target`'s transaction (PostgreSQL only; a no-op on SQLite).

    Call it in the transaction that makes the change: the notice then leaves exactly when
    the change is committed, and never when it is rolled back.
    """
    bind = target.get_bind() if isinstance(target, Session) else target
    if bind.dialect.name != "postgresql":
        return
    target.execute(_NOTIFY, {"channel": CHANNEL, "payload": encode(change)})
