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

from service.platform.errors import validation_problem
from service.schemas.runs import RunUpload
from service.upload.run_data import AXES

#: Nesting deeper than a run body can be (the upload is 3 levels deep) is refused while
#: parsing, so that no hostile body can make the validation below recurse without bound.
MAX_DEPTH = 32
_MISSING = object()
#: ijson's C backend by name: its pure-Python fallback, which a plain `import ijson` would
#: pick silently where the C one is missing, is tens of times slower
_YAJL = ijson.get_backend("yajl2_c")


def _invalid_json(msg: str) -> Exception:
    error = {"loc": ["body"], "msg": f"Invalid JSON: {msg}", "type": "json_invalid"}
    return validation_problem([error])


class UploadJsonParser:
    """Feed a JSON upload body in chunks (`feed`), then `finish()` for its `RunUpload`.

    Not thread-safe; one parser per body (successive `feed` calls may run on different
    threads).
    """

    def __init__(self) -> None:
        self._events = ijson.sendable_list()
        self._coro = _YAJL.basic_parse_coro(self._events, use_float=True)
        self._stack: list[Any] = []  # the open containers, innermost last
        self._keys: list[Any] = []  # per open container: its pending key (maps) or None
        self._numbers: array | None = None  # the innermost container while all-numeric
        self._root: Any = _MISSING

    def feed(self, chunk: bytes) -> None:
        """Parse `chunk`, the next bytes of the body (422 problem when not JSON)."""
        if not chunk:  # an empty send would tell the parser the body ended
            return
        try:
            self._coro.send(chunk)
        except ijson.JSONError as exc:
            raise _invalid_json(str(exc).split("\n", 1)[0]) from None
        self._consume()

    def finish(self) -> RunUpload:
        """The whole body as a `RunUpload` whose `t_s`, `axes` and per-sample
        `temperature_c` are float64 arrays (422 problem when invalid)."""
        try:
            self._coro.close()
        except ijson.JSONError as exc:
            raise _invalid_json(str(exc).split("\n", 1)[0]) from None
        self._consume()
        if self._root is _MISSING:
            raise _invalid_json("premature EOF")
        return _validate(self._root)

    # ---------------------------------------------------------------------- events

    def _consume(self) -> None:
        numbers = self._numbers
        for event, value in self._events:
            if event == "number" and numbers is not None:
                numbers.append(value)  # the hot path: one per sample
                continue
            if event == "start_array" or event == "start_map":
                if len(self._stack) >= MAX_DEPTH:
                    raise _invalid_json(f"nested deeper than {MAX_DEPTH} levels")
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
            elif event == "end_array" or event == "end_map":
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
        else:
            top.append(value)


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


def _validate(root: Any) -> RunUpload:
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
        upload = RunUpload.model_validate_json(skeleton)
    except ValidationError as exc:
        errors = [{**e, "loc": ["body", *e["loc"]]} for e in exc.errors()]
        raise validation_problem(errors) from None
    if "axes" in arrays:  # validated axes with their samples back, the others as they were
        arrays["axes"] = {**upload.axes, **arrays["axes"]}
    return upload.model_copy(update=arrays)
