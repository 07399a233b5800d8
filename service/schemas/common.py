"""Shared schemas: problem documents, paginated lists and their opaque cursors."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Annotated, Generic, TypeVar

from fastapi import Query
from pydantic import BaseModel, Field

T = TypeVar("T")

DEFAULT_LIMIT = 50
MAX_LIMIT = 500


class Page(BaseModel, Generic[T]):
    """One page of a list; pass `next_cursor` as `?cursor=` to get the next (null: last page)."""

    items: list[T]
    next_cursor: str | None = None


Limit = Annotated[
    int,
    Query(ge=1, le=MAX_LIMIT, description=f"page size (default {DEFAULT_LIMIT}, max {MAX_LIMIT})"),
]

#: A device serial number (also: a prefix of one, and the devices' cursor).
SERIAL_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"
#: Largest model version (docs/api.md: versions are integers 1 … 2³¹−1).
MAX_VERSION = 2**31 - 1
#: A model version, in a body or a message.
ModelVersion = Annotated[int, Field(ge=1, le=MAX_VERSION)]
#: Run and job ids: uuid4 hex.
ID_PATTERN = r"^[0-9a-f]{32}$"

#: Cursors: opaque (pass back a page's `next_cursor`), each of a stated format, so that any
#: string of that format names a place in its list: the last serial of a page of devices,
#: the last version of a page of versions, `<µs since 1970 UTC>.<id>` of the last run.
VERSION_CURSOR = r"^[1-9][0-9]{0,9}$"
RUN_CURSOR = r"^[0-9]{1,16}\." + ID_PATTERN.removeprefix("^")
_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)


def cursor_param(pattern: str, what: str):
    """The `?cursor=` query parameter of one list."""
    return Annotated[
        str | None,
        Query(
            pattern=pattern,
            max_length=64,
            description=f"opaque: a previous page's `next_cursor` ({what}, format `{pattern}`)",
        ),
    ]


DeviceCursor = cursor_param(SERIAL_PATTERN, "the last serial of that page")
VersionCursor = cursor_param(VERSION_CURSOR, "the last version of that page")
RunCursor = cursor_param(RUN_CURSOR, "when the page's last run was stored, and its id")


def run_cursor(created_at: datetime, run_id: str) -> str:
    """The cursor after a run: when it was stored (µs since 1970, UTC) and its id."""
    if created_at.tzinfo is None:  # SQLite gives back naive UTC
        created_at = created_at.replace(tzinfo=UTC)
    return f"{(created_at - _EPOCH) // timedelta(microseconds=1)}.{run_id}"


def parse_run_cursor(cursor: str | None) -> tuple[datetime, str] | None:
    """(created_at, id) of a run cursor (its format checked by `RunCursor`)."""
    if cursor is None:
        return None
    micros, run_id = cursor.split(".", 1)
    return _EPOCH + timedelta(microseconds=int(micros)), run_id
