"""The JSON upload parser: chunked like the whole, bit-exact, pydantic's errors, bounded."""

from __future__ import annotations

import json
import random
from array import array

import numpy as np
import pytest

from service.platform.errors import ProblemError
from service.schemas.runs import RunUpload
from service.upload.json_parser import MAX_DEPTH, UploadJsonParser


def parse(raw: bytes, step: int | None = None) -> RunUpload:
    parser = UploadJsonParser()
    step = step or max(1, len(raw))
    for i in range(0, len(raw), step):
        parser.feed(raw[i : i + step])
    return parser.finish()


def errors(raw: bytes) -> list[dict]:
    with pytest.raises(ProblemError) as caught:
        parse(raw)
    assert caught.value.status == 422
    return [{"loc": e["loc"], "msg": e["msg"]} for e in caught.value.errors]


def test_any_chunking_gives_the_same_bit_exact_arrays():
    rng = np.random.default_rng(3)
    bits = rng.integers(0, 2**63, 5000, dtype=np.uint64).view(np.float64)
    x = np.concatenate([bits[np.isfinite(bits)], rng.normal(0, 5, 5000), [0.1, -0.0, 5e-324]])
    body = {"t_s": list(range(len(x))), "axes": {"x": x.tolist()}, "temperature_c": 24.5}
    raw = json.dumps(body).encode()
    for step in (None, 1, 7, 4096):
        upload = parse(raw, step)
        assert isinstance(upload.axes["x"], np.ndarray)
        assert upload.axes["x"].view(np.uint64).tolist() == x.view(np.uint64).tolist()
        assert upload.t_s.tolist() == list(range(len(x)))
        assert upload.temperature_c == 24.5


def test_schema_errors_are_pydantics_at_the_same_places():
    bodies = [
        {"sample_rate_hz": 1, "axes": {"x": [1, "a"]}},
        {"sample_rate_hz": 1, "axes": {"x": [1, [2]]}},
        {"sample_rate_hz": 1, "axes": {"x": []}, "colour": "red"},
        {"sample_rate_hz": 1, "axes": {"x": [1]}, "temperature_c": [20, None]},
        {"sample_rate_hz": "fast", "axes": {"w": [1, 2]}, "label": [1, 2]},
        [1, 2],
    ]
    for body in bodies:
        raw = json.dumps(body).encode()
        try:
            RunUpload.model_validate_json(raw)
        except Exception as exc:  # noqa: BLE001 - pydantic's ValidationError
            expected = [{"loc": ["body", *e["loc"]], "msg": e["msg"]} for e in exc.errors()]
        assert errors(raw) == expected, body


@pytest.mark.parametrize(
    ("raw", "loc", "msg"),
    [
        (b"", [], "Invalid JSON: the body is empty"),
        (b"not json", [], "Invalid JSON: 'not' is not a JSON value"),
        (b'{"axes": {"x": [1, 2]', ["axes"], "Invalid JSON: the body ends inside a value"),
        (b'{"axes": {"x": [1, tru]}}', ["axes", "x", 1], "Invalid JSON: 'tru' is not a JSON"),
        (b"{} {}", [], "Invalid JSON"),
        (b"[1e999]", [0], "Invalid JSON"),
    ],
)
def test_not_json_is_422_at_its_place_in_our_words(raw, loc, msg):
    found = errors(raw)
    assert found[0]["loc"] == ["body", *loc] and found[0]["msg"].startswith(msg)
    assert "lexical" not in found[0]["msg"] and "parse error" not in found[0]["msg"]


NON_FINITE = ["NaN", "Infinity", "-Infinity", "nan", "inf", "-inf", '"NaN"', '"Infinity"']


@pytest.mark.parametrize("token", NON_FINITE)
@pytest.mark.parametrize("step", [None, 1, 5, 64])
def test_a_non_finite_number_is_named_at_its_place(token, step):
    """A literal (JSON has none) or a string that pydantic would read as a float: the
    error names the place, `axes.x[17]`, whatever the chunks the body arrives in."""
    values = ", ".join(["1.5"] * 17 + [token, "2.5"])
    raw = f'{{"sample_rate_hz": 1, "axes": {{"x": [{values}]}}}}'.encode()
    with pytest.raises(ProblemError) as caught:
        parse(raw, step)
    problem = caught.value
    assert problem.status == 422
    assert problem.errors[0]["loc"] == ["body", "axes", "x", 17]
    assert problem.detail.startswith("axes.x[17]: not a finite number"), problem.detail


def test_nesting_is_bounded():
    found = errors(b"[" * (MAX_DEPTH + 1) + b"]" * (MAX_DEPTH + 1))
    assert "nested deeper" in found[0]["msg"]


def test_any_nesting_of_numbers_and_other_values_is_rebuilt_as_parsed():
    # arrays that start numeric and then hold a string, a null or a container, maps
    # inside arrays and arrays inside maps, cut into chunks at random places: the document
    # the parser builds (numeric arrays as array('d')) is json.loads's
    rng = random.Random(7)

    def value(depth: int):
        r = rng.random()
        if depth > 4 or r < 0.3:
            return rng.choice([1.5, 2, -0.25, "s", None, True])
        if r < 0.65:
            return [value(depth + 1) for _ in range(rng.randint(0, 4))]
        return {f"k{i}": value(depth + 1) for i in range(rng.randint(0, 3))}

    def plain(v):
        if isinstance(v, array):
            return v.tolist()
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return [plain(x) for x in v] if isinstance(v, list) else v

    for _ in range(2000):
        raw = json.dumps(value(0)).encode()
        parser = UploadJsonParser()
        cuts = sorted(rng.sample(range(len(raw) + 1), min(3, len(raw) + 1))) + [len(raw)]
        for start, stop in zip([0, *cuts], cuts, strict=False):
            parser.feed(raw[start:stop])
        parser._coro.close()
        parser._consume()
        assert plain(parser._root) == json.loads(raw), raw
