"""Strict JSON request bodies: a key given twice in one object, or nesting deeper than any
body needs, is a 422 problem, never a silent "the last one wins" nor a RecursionError.

Every JSON body FastAPI parses for a route goes through `StrictJsonRoute`, the route class
of every router in `service.api`: the route reads and parses its body with `loads` before
FastAPI's own handler runs, and that handler then takes the parsed document as its body.
The run uploads parse their bodies as they arrive (`service.upload.json_parser`, never
holding them whole) and refuse the same things with the same errors, from here.

Python's `json` parser recurses once per nested array or object (RecursionError at about
1,000 levels), so `loads` measures the nesting before parsing: `nesting_depth` counts the
brackets that are not inside strings, vectorised, without building anything.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Coroutine, Sequence
from typing import Any

import anyio
import numpy as np
from fastapi import Request, Response
from fastapi.routing import APIRoute

from service.platform.errors import ProblemError, validation_problem

#: Deeper than any body of the API (a run is 3 levels deep, a training request 3): deeper
#: is refused before it is parsed, and nothing recursive ever meets it.
MAX_DEPTH = 32
#: Bodies larger than this are parsed on a worker thread, off the event loop that serves
#: the streams (a thread hop costs about 0.1 ms, a 64 KiB parse about as much).
THREAD_BYTES = 64 * 1024


def json_error(msg: str, loc: Sequence[Any] = ()) -> dict[str, Any]:
    """A body's JSON error at `loc` (inside the body), in pydantic's shape."""
    return {"loc": ["body", *loc], "msg": msg, "type": "json_invalid"}


def json_problem(msg: str, loc: Sequence[Any] = ()) -> ProblemError:
    """The 422 of a body that is not JSON, or not JSON the service takes."""
    return validation_problem([json_error(msg, loc)])


def duplicate_key_error(loc: Sequence[Any], key: str) -> dict[str, Any]:
    """A key given twice in one object: `loc` is the place of the key (its object's place,
    then the key)."""
    return json_error(f"duplicate key {key!r}", loc)


def too_deep() -> ProblemError:
    return json_problem(f"nested deeper than {MAX_DEPTH} levels")


# ------------------------------------------------------------------------- nesting

_QUOTE = ord('"')
#: Every byte but a quote or a bracket, for `bytes.translate` to delete.
_NOT_STRUCTURE = bytes(range(256)).translate(None, b'"[]{}')
#: Marks (quotes and brackets) counted per numpy pass: a bounded few MB of scratch.
_CHUNK = 1 << 20


def _structure(body: bytes) -> bytes:
    """The quotes and brackets of `body`, in order, without the escaped ones.

    Inside a string a backslash escapes the character after it, so every pair of
    backslashes goes first (a run of them leaves one when odd, none when even), then every
    backslash-quote. A backslash outside a string is not JSON: a parser stops there, so
    whatever follows it never reaches the parser's recursion."""
    if b"\\" in body:
        body = body.replace(b"\\\\", b"").replace(b'\\"', b"")
    return body.translate(None, _NOT_STRUCTURE)


def nesting_depth(body: bytes, stop_above: int | None = None) -> int:
    """The deepest nesting of arrays and objects in a UTF-8 JSON text, as a parser meets
    it: brackets inside strings do not count. For a text that is not JSON, at least the
    depth a parser reaches before it stops. Stops counting once past `stop_above`."""
    marks = np.frombuffer(_structure(body), dtype=np.uint8)
    deepest = depth = in_string = 0
    for start in range(0, len(marks), _CHUNK):
        chunk = marks[start : start + _CHUNK]
        quotes = chunk == _QUOTE
        inside = (np.cumsum(quotes, dtype=np.int64) + in_string) & 1  # after each mark
        # "[" and "{" have bit 1 set, "]" and "}" do not: +1 opens, -1 closes
        steps = np.where(quotes | (inside == 1), 0, (chunk & 2).astype(np.int64) - 1)
        levels = np.cumsum(steps) + depth
        deepest = max(deepest, int(levels.max()))
        depth, in_string = int(levels[-1]), int(inside[-1])
        if stop_above is not None and deepest > stop_above:
            break
    return deepest


# ------------------------------------------------------------------------- parsing


def _utf8(body: bytes) -> bytes:
    """The body as UTF-8: JSON in UTF-16 or UTF-32 (which `json.loads` detects, RFC 8259
    §8.1 allows inside closed systems) transcoded, so that the nesting is measured on the
    text the parser reads. UTF-8 is left to the parser to decode."""
    encoding = json.detect_encoding(body)
    if encoding.startswith("utf-8"):
        return body
    try:
        return body.decode(encoding).encode()
    except UnicodeDecodeError as exc:
        raise _not_text(exc) from None


def _not_text(exc: UnicodeDecodeError) -> ProblemError:
    return json_problem(f"Invalid JSON: not {exc.encoding.upper()} text ({exc.reason})")


def _repeated(pairs: list[tuple[str, Any]]) -> list[str]:
    """The keys that `pairs` gives more than once, each once, in order."""
    seen: set[str] = set()
    repeated: list[str] = []
    for key, _value in pairs:
        if key in seen and key not in repeated:
            repeated.append(key)
        seen.add(key)
    return repeated


def _duplicate_errors(doc: Any, found: list[tuple[dict, list[str]]]) -> list[dict[str, Any]]:
    """An error per duplicated key, at its place in `doc`, in document order. Only on the
    way to a 422: it walks the whole document to find the objects' places."""
    wanted = {id(obj): keys for obj, keys in found}
    errors: list[dict[str, Any]] = []
    stack: list[tuple[Any, list[Any]]] = [(doc, [])]
    while stack:
        value, loc = stack.pop()
        if isinstance(value, dict):
            errors.extend(duplicate_key_error([*loc, k], k) for k in wanted.get(id(value), ()))
            items = list(value.items())
        else:
            items = list(enumerate(value))
        stack.extend((v, [*loc, k]) for k, v in reversed(items) if isinstance(v, dict | list))
    return errors


def loads(body: bytes) -> Any:
    """A JSON request body as Python objects, strictly: 422 problem (pydantic's shape,
    `loc` in the body) when it is not JSON, when an object gives a key twice, or when it
    nests deeper than `MAX_DEPTH`."""
    text = _utf8(body)
    if nesting_depth(text, stop_above=MAX_DEPTH) > MAX_DEPTH:
        raise too_deep()
    found: list[tuple[dict, list[str]]] = []

    def pairs_hook(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        obj = dict(pairs)
        if len(obj) < len(pairs):
            found.append((obj, _repeated(pairs)))
        return obj

    try:
        doc = json.loads(text, object_pairs_hook=pairs_hook)
    except json.JSONDecodeError as exc:
        where = f"line {exc.lineno}, column {exc.colno}"
        raise json_problem(f"Invalid JSON: {exc.msg} ({where})") from None
    except UnicodeDecodeError as exc:
        raise _not_text(exc) from None
    except ValueError as exc:  # an integer of more digits than Python converts
        raise json_problem(f"Invalid JSON: {str(exc).split(':')[0]}") from None
    if found:
        raise validation_problem(_duplicate_errors(doc, found))
    return doc


# -------------------------------------------------------------------- the route class


def media_type(content_type: str | None) -> str:
    """The media type of a Content-Type header, lower case, without its parameters ("" when
    there is none)."""
    return (content_type or "").split(";")[0].strip().lower()


def is_json_media(content_type: str | None) -> bool:
    """Whether a body of this Content-Type is JSON (application/json or application/*+json,
    as FastAPI reads them)."""
    main, _, sub = media_type(content_type).partition("/")
    return main == "application" and (sub == "json" or sub.endswith("+json"))


class StrictJsonRequest(Request):
    """A request whose `json()` is `loads` (on a worker thread for a large body)."""

    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            body = await self.body()
            if len(body) > THREAD_BYTES:
                self._json = await anyio.to_thread.run_sync(loads, body)
            else:
                self._json = loads(body)
        return self._json


class StrictJsonRoute(APIRoute):
    """A route whose JSON body is parsed by `loads`, before FastAPI's handler (so that its
    422 is answered as the app answers problems, not as FastAPI's 400 for a body that
    would not parse); FastAPI then takes the parsed body. Routes without a body, or that
    read theirs by hand (the run uploads), are served as they are."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()
        if self.body_field is None:
            return handler

        async def strict_handler(request: Request) -> Response:
            request = StrictJsonRequest(request.scope, request.receive)
            # the same bodies FastAPI parses as JSON: a non-empty one labelled JSON
            if is_json_media(request.headers.get("content-type")) and await request.body():
                await request.json()
            return await handler(request)

        return strict_handler
