"""One value per query parameter: `?unit=mg&unit=g` is a 422 problem naming `unit`, on
every HTTP endpoint, instead of the last (or the first) value winning silently.

Only a parameter the OpenAPI document declares as an array may repeat (a list is how a
query string gives one). The document is read the first time a request repeats a name.
"""

from __future__ import annotations

from collections import Counter
from typing import Any
from urllib.parse import parse_qsl

from starlette.types import ASGIApp, Receive, Scope, Send

from service.platform.errors import problem_response, validation_problem


def _is_array(schema: dict[str, Any]) -> bool:
    if schema.get("type") == "array":
        return True
    return any(_is_array(s) for key in ("anyOf", "oneOf") for s in schema.get(key, ()))


def array_query_parameters(openapi: dict[str, Any]) -> frozenset[str]:
    """The names of the query parameters an OpenAPI document declares as arrays, on any
    operation."""
    return frozenset(
        parameter["name"]
        for path_item in openapi.get("paths", {}).values()
        for operation in path_item.values()
        if isinstance(operation, dict)
        for parameter in operation.get("parameters", ())
        if parameter.get("in") == "query" and _is_array(parameter.get("schema", {}))
    )


def repeated_names(query_string: bytes) -> dict[str, int]:
    """{name: how many times} of every name a query string gives more than once, decoded as
    the app decodes them (so `%75nit` is `unit`)."""
    pairs = parse_qsl(query_string.decode("latin-1"), keep_blank_values=True)
    return {name: n for name, n in Counter(name for name, _ in pairs).items() if n > 1}


class SingleValuedQuery:
    """Pure ASGI middleware: a 422 problem for an HTTP request that gives a query parameter
    more than once, unless the app's OpenAPI document declares it an array; answered
    before the body is read."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app
        self._arrays: frozenset[str] | None = None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        query = scope.get("query_string", b"") if scope["type"] == "http" else b""
        repeated = repeated_names(query) if b"&" in query else {}
        if repeated:
            if self._arrays is None:
                self._arrays = array_query_parameters(scope["app"].openapi())
            repeated = {name: n for name, n in repeated.items() if name not in self._arrays}
        if not repeated:
            await self.app(scope, receive, send)
            return
        problem = validation_problem(
            [
                {"loc": ["query", name], "msg": f"{name!r} given {n} times; it takes one value"}
                for name, n in repeated.items()
            ]
        )
        response = problem_response(
            problem.status, problem.title, problem.detail, type=problem.type, errors=problem.errors
        )
        await response(scope, receive, send)
