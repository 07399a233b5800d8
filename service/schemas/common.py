"""Shared schemas: problem documents, paginated lists and their opaque cursors."""

from __future__ import annotations

import base64
import json
from typing import Annotated, Any, Generic, TypeVar

from fastapi import Query
from pydantic import BaseModel, Field

from service.errors import ProblemError

T = TypeVar("T")

DEFAULT_LIMIT = 50
MAX_LIMIT = 500


class ProblemDetail(BaseModel):
    """An RFC 9457 problem document (`application/problem+json`)."""

    type: str = "about:blank"
    title: str
    status: int
    detail: str
    errors: list[dict[str, Any]] | None = Field(
        default=None, description="validation errors: [{loc, msg}]"
    )


class Page(BaseModel, Generic[T]):
    """One page of a list; pass `next_cursor` as `?cursor=` to get the next (null: last page)."""

    items: list[T]
    next_cursor: str | None = None


Limit = Annotated[
    int,
    Query(ge=1, le=MAX_LIMIT, description=f"page size (default {DEFAULT_LIMIT}, max {MAX_LIMIT})"),
]
Cursor = Annotated[
    str | None,
    Query(max_length=512, description="opaque cursor from a previous page's `next_cursor`"),
]


def encode_cursor(key: list[Any]) -> str:
    """An opaque cursor (url-safe base64 of JSON) for the last key of a page."""
    raw = json.dumps(key, separators=(",", ":")).encode()
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def decode_cursor(cursor: str | None, n_parts: int) -> list[Any] | None:
    """The key inside `cursor` (a list of `n_parts` values), None for no cursor, else 422."""
    if cursor is None:
        return None
    try:
        padded = cursor + "=" * (-len(cursor) % 4)
        key = json.loads(base64.urlsafe_b64decode(padded.encode()))
        if not isinstance(key, list) or len(key) != n_parts:
            raise ValueError("bad shape")
        if not all(isinstance(k, str | int) for k in key):
            raise ValueError("bad parts")
    except (ValueError, TypeError, UnicodeDecodeError) as exc:
        raise ProblemError(
            422,
            "Validation failed",
            "invalid cursor",
            errors=[{"loc": ["query", "cursor"], "msg": "not a cursor returned by this list"}],
        ) from exc
    return key
