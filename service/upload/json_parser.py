"""A JSON upload body parsed as it arrives, its sample arrays straight into float64.

Parsing a whole body into Python objects costs about 32 bytes per number (a float object
and a list slot) on top of the body itself (about 18 bytes per number at full precision):
fifty 100,000-sample uploads at once took 1.8 GB. Here the body is fed chunk by chunk to
ijson's C (yajl) parser and every array of numbers grows as an `array('d')`, 8 bytes per
number; the body is never held whole. The rest of the document (the scalars, the keys, any
array holding a non-number) is built as usual, and validated by `RunUpload` with each
sample array replaced by a one-element stand-in, so the schema's errors are pydantic's, at
the same places, as when the whole body was validated at once. The arrays' own checks
(bounds, lengths, order) are `service.upload.ingest.canonicalize`'s, as for CSV bodies.
A key given twice in one object, or nesting deeper than `MAX_DEPTH`, is refused where the
parser meets it, with the errors every other JSON body gets (`service.platform.strict_json`).

yajl converts numbers with the C library's correctly rounded `strtod`, so an upload gives
the same float64 values, and the same content hash, as before and as its CSV twin.
"""

from __future__ import annotations

import json
from array import array
from typing import Any

import ijson
import numpy as np
from pydantic import ValidationError

from service.platform.errors import ProblemError, validation_problem
from service.platform.strict_json import (
    MAX_DEPTH,
    duplicate_key_error,
    json_problem,
    too_deep,
)
from service.schemas.runs import RunUpload
from service.upload.run_data import AXES

_MISSING = object()
#: ijson's C backend by name: its pure-Python fallback, which a plain `import ijson` would
#: pick silently where the C one is missing, is tens of times slower
_YAJL = ijson.get_backend("yajl2_c")


#: How JavaScript and Python write the non-finite numbers that JSON does not have.
_NON_FINITE = {"nan", "infinity", "inf"}


def _bad_token(message: str, before: str) -> str | None:
    """The token yajl stopped at, from its error message, or None when the message has no
    context. yajl quotes the text around the error (of the chunk being parsed) and puts an
    arrow under the character it could not read; `before` is the end of the previous chunk,
    for a token that began there. A token cut off by the end of the chunk is returned as
    far as it goes."""
    lines = message.split("\n")
    if len(lines) < 3 or "^" not in lines[2]:
        return None
    col = lines[2].index("^")
    text = lines[1]
    if col > len(text):
        return None
    quoted = text.lstrip(" ")
    if len(text) - len(quoted) > 10:  # padded: the quote starts at the chunk's start
        text, col = before + quoted, col - (len(text) - len(quoted)) + len(before)
    start, end = col, col
    while start > 0 and _in_token(text[start - 1]):
        start -= 1
    while end < len(text) and _in_token(text[end]):
        end += 1
    return text[start:end] or None


def _in_token(char: str) -> bool:
    return char.isalnum() or char in "+-."


def _non_finite(token: str) -> bool:
    """NaN, Infinity, -Infinity, inf…, or the start of one cut off by the chunk's end."""
    bare = token.lstrip("+-")
    if not any(spelling.startswith(bare.lower()) for spelling in _NON_FINITE):
        return False
    # one letter is enough where no JSON value starts with it (yajl stops at "I", "N",
    # "i", or a sign's next letter); a lone "n" may be the start of null
    return len(bare) >= 2 or len(bare) < len(token) or bare in ("I", "N", "i")


class UploadJsonParser:
    """Feed a JSON run body in chunks (`feed`), then `finish()` for it as a `model` (a
    `RunUpload`, or a body that extends one: `/compensate`'s).

    `max_samples`: a sample array longer than this is refused while it arrives (413),
    before it grows past the limit by more than a batch. Not thread-safe; one parser per
    body (successive `feed` calls may run on different threads).
    """

    def __init__(self, model: type[RunUpload] = RunUpload, max_samples: int | None = None) -> None:
        self._model = model
        self._max_samples = max_samples
        self._events = ijson.sendable_list()
        self._coro = _YAJL.basic_parse_coro(self._events, use_float=True)
        self._stack: list[Any] = []  # the open containers, innermost last
        self._keys: list[Any] = []  # per open container: its pending key (maps) or None
        self._numbers: array | None = None  # the innermost container while all-numeric
        self._root: Any = _MISSING
        self._tail = ""  # the end of the last chunk (a token may span two)

    def feed(self, chunk: bytes) -> None:
        """Parse `chunk`, the next bytes of the body (422 problem when not JSON)."""
        if not chunk:  # an empty send would tell the parser the body ended
            return
        try:
            self._coro.send(chunk)
        except ijson.JSONError as exc:
            raise self._syntax_error(exc) from None
        self._consume()
        self._tail = (self._tail + chunk[-32:].decode("utf-8", errors="replace"))[-32:]

    def finish(self) -> RunUpload:
        """The whole body as a `model` whose `t_s`, `axes` and per-sample
        `temperature_c` are float64 arrays (422 problem when invalid)."""
        try:
            self._coro.close()
        except ijson.JSONError as exc:
            raise self._syntax_error(exc) from None
        self._consume()
        if self._root is _MISSING:
            raise json_problem("Invalid JSON: the body ends before its first value")
        return _validate(self._root, self._model)

    def _syntax_error(self, exc: ijson.JSONError) -> Exception:
        """A 422 naming where the body stops being JSON, in our words: the place
        (`axes.x[17]`) and what is there (a non-finite number, or not a JSON value)."""
        self._consume()  # the events before the error give the place (or a depth error)
        loc = self._location()
        message = str(exc)
        if "premature EOF" in message:
            inside = self._stack or self._root is not _MISSING
            return json_problem(
                f"Invalid JSON: the body {'ends inside a value' if inside else 'is empty'}", loc
            )
        token = _bad_token(message, self._tail)
        if token is not None and _non_finite(token):
            return json_problem("not a finite number (NaN and Infinity are not JSON)", loc)
        found = f": {token!r} is not a JSON value" if token else ""
        return json_problem(f"Invalid JSON{found}", loc)

    def _location(self) -> list[Any]:
        """The place the parser had reached: the key of every open map, the index of the
        next item in every open array."""
        loc: list[Any] = []
        for container, key in zip(self._stack, self._keys, strict=True):
            if isinstance(container, dict):
                if key is None:
                    break
                loc.append(key)
            else:
                loc.append(len(container))
        return loc

    # ---------------------------------------------------------------------- events

    def _consume(self) -> None:
        numbers = self._numbers
        for event, value in self._events:
            if event == "number" and numbers is not None:
                numbers.append(value)  # the hot path: one per sample
                continue
            if event == "start_array" or event == "start_map":
                # (no hostile body makes the validation below recurse without bound)
                if len(self._stack) >= MAX_DEPTH:
                    raise too_deep()
                if numbers is not None:  # a container inside an array: not all-numeric
                    self._stack[-1] = numbers.tolist()
                if event == "start_array":
                    numbers = array("d")
                    self._stack.append(numbers)
                else:
                    numbers = None
                    self._stack.append({})
                self._keys.append(None)
            elif event == "map_key":
                self._keys[-1] = value
                if value in self._stack[-1]:  # its earlier value is in the map already
                    raise validation_problem([duplicate_key_error(self._location(), value)])
            elif event == "end_array" or event == "end_map":
                if numbers is not None:
                    self._check_length(numbers)
                self._keys.pop()
                done = self._stack.pop()
                numbers = None  # its parent, if an array, became a list when it opened
                self._add(done)
            else:  # a scalar: number outside a numeric array, string, boolean, null
                if numbers is not None:
                    self._stack[-1] = numbers.tolist()
                    numbers = None
                self._add(value)
        del self._events[:]
        self._numbers = numbers
        if numbers is not None:
            self._check_length(numbers)

    def _check_length(self, items: array | list) -> None:
        """413 when the array being read (the innermost open one) is longer than
        `max_samples`."""
        limit = self._max_samples
        if limit is not None and len(items) > limit:
            where = ".".join(str(part) for part in self._location()[:-1]) or "the body"
            raise ProblemError(
                413,
                "Payload Too Large",
                f"{where} has more than {limit} values; the limit is {limit} samples per axis",
            )

    def _add(self, value: Any) -> None:
        """Put a finished value into its container (or make it the document). The
        container is a dict or a list: an array('d') on the stack is always `numbers`,
        which _consume turns into a list before anything but a number goes into it."""
        if not self._stack:
            self._root = value
            return
        top = self._stack[-1]
        if isinstance(top, dict):
            top[self._keys[-1]] = value
            self._keys[-1] = None  # between a value and the next key: the map's own place
        else:
            top.append(value)
            # an array holding a non-number is a list: bounded alike, at ~32 bytes an item
            self._check_length(top)


def _plain(value: Any) -> Any:
    """`value` with every `array('d')` as a list (for JSON and pydantic)."""
    if isinstance(value, array):
        return value.tolist()
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value


def _take(container: dict, key: str) -> np.ndarray | None:
    """Take a non-empty numeric array out of `container[key]`, leaving a one-sample stand-in
    for the schema to check (an empty one stays, for the schema's own error)."""
    value = container.get(key)
    if not isinstance(value, array) or len(value) == 0:
        return None
    container[key] = [0.0]
    return np.frombuffer(value, dtype=np.float64)


def _validate(root: Any, model: type[RunUpload]) -> RunUpload:
    arrays: dict[str, Any] = {}
    if isinstance(root, dict):
        for key in ("t_s", "temperature_c"):
            taken = _take(root, key)
            if taken is not None:
                arrays[key] = taken
        axes = root.get("axes")
        if isinstance(axes, dict):
            taken_axes = {a: _take(axes, a) for a in AXES if a in axes}
            taken_axes = {a: v for a, v in taken_axes.items() if v is not None}
            if taken_axes:
                arrays["axes"] = taken_axes
    skeleton = json.dumps(_plain(root)).encode()
    try:
        upload = model.model_validate_json(skeleton)
    except ValidationError as exc:
        errors = [{**e, "loc": ["body", *e["loc"]]} for e in exc.errors()]
        raise validation_problem(errors) from None
    if "axes" in arrays:  # validated axes with their samples back, the others as they were
        arrays["axes"] = {**upload.axes, **arrays["axes"]}
    return upload.model_copy(update=arrays)
