"""The training parameters: their defaults, the values each takes, and the rules across
them, in one place.

`PARAMETERS` is the table (scikit-learn's `_parameter_constraints`, with the defaults
and descriptions): `DEFAULTS` is what a training request uses for every parameter it
leaves out (the automatic choice, with the paper's denoiser and σ search). `RULES` are
the rules across parameters, each with its message and its JSON Schema form.
`check(params)` applies both and returns the parameters as used. Every door checks here,
with the same message: `models.drift.DriftModel` in `fit` (ValueError), the service's
request schema (`service.schemas.versions`: its bounds, choices and defaults are read
from the table, its 422 carries the table's message) and `drift evaluate` (exit 2); a
training job's plan asks `needs_temperature` and `check_anchor` of the same module.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import pywt

__all__ = [
    "AXES",
    "DEFAULTS",
    "FEATURES",
    "METHODS",
    "MIN_TEMPERATURE_SPAN_C",
    "PARAMETERS",
    "RULES",
    "Parameter",
    "check",
    "check_anchor",
    "needs_temperature",
]

AXES = ("x", "y", "z")
FEATURES = ("t", "temperature")
#: auto: the automatic choice per axis; paper: a GRNN on `features`; constant: the
#: training runs' mean offset (what a factory calibration stores); offset: offset-only
#: anchoring; cubic: the polynomial of degree 3 in temperature (PX4's, or ArduPilot's with
#: an anchor); identity: no compensation.
METHODS = ("auto", "paper", "constant", "offset", "cubic", "identity")
MODES = ("soft", "hard")
BEST_BASES = ("shannon", "log_energy", None)
THRESHOLDS = ("bm", "bm_level", "none")
#: Temperature candidates need the training runs to span at least this much (ArduPilot
#: asks for about 10 °C before it fits its polynomial).
MIN_TEMPERATURE_SPAN_C = 10.0


@dataclass(frozen=True)
class Parameter:
    """One training parameter, in scikit-learn's `_parameter_constraints` manner: its
    default, what it means, and the values it takes: one of `choices`, or a number of
    `number`'s type within `low` … `high` (`low_open`: `low` itself excluded), or one of
    `also` besides the number (`sigma`'s "auto", `anchor_s`'s None); with `subset`, a
    non-empty list of distinct `choices` (`features`)."""

    name: str
    default: Any
    description: str
    choices: tuple = ()
    number: type | None = None
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    also: tuple = ()
    #: how the message names the choices when they are too many to list
    choices_named: str | None = None
    subset: bool = False

    @property
    def rule(self) -> str:
        """What the parameter may be, as its message says it."""
        if self.subset:
            return f"a non-empty subset of {list(self.choices)}"
        if self.choices:
            return self.choices_named or f"one of {list(self.choices)}"
        kind = "an integer" if self.number is int else "a number"
        low = "−∞" if self.low is None else f"{self.low:g}"
        high = "∞" if self.high is None else f"{self.high:g}"
        bounds = f"{'(' if self.low_open else '['}{low}, {high}{')' if self.high is None else ']'}"
        besides = "".join(f"{_spelt(v)} or " for v in self.also)
        return f"{besides}{kind} in {bounds}"

    def problem(self, value: Any) -> str | None:
        """The message refusing `value`, None when it is one the parameter takes."""
        if self.subset:
            return None if self._is_subset(value) else self._refusal(value)
        if value in self.also or (self.choices and _in(value, self.choices)):
            return None
        if not self.choices and _is_number(value, self.number) and self._within(value):
            return None
        return self._refusal(value)

    def _refusal(self, value: Any) -> str:
        return f"{self.name} must be {self.rule}, got {value!r}"

    def _is_subset(self, value: Any) -> bool:
        return (
            not isinstance(value, str)
            and isinstance(value, Sequence)
            and len(value) > 0
            and all(_in(v, self.choices) for v in value)
            and len(set(value)) == len(value)
        )

    def schema(self) -> dict[str, Any]:
        """The number's bounds in JSON Schema (for the service's request schema)."""
        out: dict[str, Any] = {}
        if self.low is not None:
            out["exclusiveMinimum" if self.low_open else "minimum"] = self.low
        if self.high is not None:
            out["maximum"] = self.high
        return out

    def _within(self, value: float) -> bool:
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return False
        return self.high is None or value <= self.high


def _spelt(value: Any) -> str:
    return "null" if value is None else repr(value)


def _in(value: Any, choices: tuple) -> bool:
    # "True in (1,)" holds in Python: a bool is not a choice that is not one
    return any(value == c and type(value) is type(c) for c in choices)


def _is_number(value: Any, kind: type | None) -> bool:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    if not math.isfinite(value):
        return False
    return kind is not int or float(value).is_integer()


#: The parameters, in the order of `DriftModel`'s constructor.
PARAMETERS: dict[str, Parameter] = {
    p.name: p
    for p in (
        Parameter(
            "method",
            "auto",
            "auto: per axis, the candidate that generalises best across the device's runs, on "
            "a ladder of nested candidates (docs/method.md §7); paper: a GRNN on `features`; "
            "constant: the training runs' mean offset; cubic: the polynomial of degree 3 in "
            "temperature (PX4's; ArduPilot's with anchor_s); offset: offset-only anchoring "
            "(needs anchor_s); identity: none. With anchor_s the named model is anchored.",
            choices=METHODS,
        ),
        Parameter(
            "wavelet",
            "sym6",
            "A discrete PyWavelets wavelet name.",
            choices=tuple(pywt.wavelist(kind="discrete")),
            choices_named="a discrete PyWavelets wavelet (pywt.wavelist(kind='discrete'))",
        ),
        Parameter("level", 6, "Wavelet-packet decomposition depth.", number=int, low=1, high=12),
        Parameter(
            "alpha",
            2.0,
            "Birgé–Massart sparsity parameter.",
            number=float,
            low=1,
            high=100,
            low_open=True,
        ),
        Parameter("mode", "soft", "Soft or hard thresholding.", choices=MODES),
        Parameter(
            "best_basis",
            "shannon",
            "Best-basis cost, or null for the full level.",
            choices=BEST_BASES,
        ),
        Parameter(
            "threshold", "bm", "The threshold rule (none: no denoising).", choices=THRESHOLDS
        ),
        Parameter(
            "sigma",
            "auto",
            "GRNN spread, or 'auto' (leave-one-run-out selection).",
            number=float,
            low=0,
            low_open=True,
            also=("auto",),
        ),
        Parameter("features", ["t"], "Inputs of method 'paper'.", choices=FEATURES, subset=True),
        Parameter(
            "anchor_s",
            None,
            "Turn-on anchoring window W in seconds (docs/method.md §7); shorter than every "
            "run used.",
            number=float,
            low=0,
            low_open=True,
            also=(None,),
        ),
    )
}

#: What a training request uses for every parameter it leaves out.
DEFAULTS: dict[str, Any] = {name: p.default for name, p in PARAMETERS.items()}


@dataclass(frozen=True)
class Rule:
    """A rule across parameters: `broken(params)` says when it is broken, `message` why,
    `schema` states it in JSON Schema (for the service's OpenAPI document)."""

    message: str
    broken: Callable[[Mapping[str, Any]], bool]
    schema: dict


RULES: tuple[Rule, ...] = (
    Rule(
        "method 'offset' needs anchor_s (the window its offset is taken from)",
        lambda p: p["method"] == "offset" and p["anchor_s"] is None,
        {
            "anyOf": [
                {"properties": {"method": {"not": {"const": "offset"}}}},
                {"required": ["anchor_s"], "properties": {"anchor_s": {"type": "number"}}},
            ]
        },
    ),
    Rule(
        "features name the inputs of method 'paper' alone (the automatic choice weighs every "
        "input the runs qualify for)",
        lambda p: p["method"] != "paper" and list(p["features"]) != ["t"],
        {
            "anyOf": [
                {"required": ["method"], "properties": {"method": {"const": "paper"}}},
                {"properties": {"features": {"const": ["t"]}}},
            ]
        },
    ),
    Rule(
        "anchor_s applies to a GRNN on time alone and to the polynomial: a GRNN on "
        "temperature predicts the drift itself",
        lambda p: (
            p["method"] == "paper" and "temperature" in p["features"] and p["anchor_s"] is not None
        ),
        {
            "anyOf": [
                {"properties": {"method": {"not": {"const": "paper"}}}},
                {"properties": {"features": {"not": {"contains": {"const": "temperature"}}}}},
                {"properties": {"anchor_s": {"type": "null"}}},
            ]
        },
    ),
    Rule(
        "method 'constant' is the training runs' mean offset; with anchor_s the device's "
        "own offset is method 'offset'",
        lambda p: p["method"] == "constant" and p["anchor_s"] is not None,
        {
            "anyOf": [
                {"properties": {"method": {"not": {"const": "constant"}}}},
                {"properties": {"anchor_s": {"type": "null"}}},
            ]
        },
    ),
)


def check(params: Mapping[str, Any]) -> dict[str, Any]:
    """The parameters as used: `params` over `DEFAULTS`, each checked against its row of
    `PARAMETERS`, then the `RULES` across them; ValueError naming the first that is wrong
    (the same message the service's 422 and `drift evaluate` give)."""
    unknown = sorted(set(params) - set(DEFAULTS) - {"axes", "denoise", "min_temperature_span_c"})
    if unknown:
        raise ValueError(f"unknown parameter {unknown[0]!r}")
    p = {**DEFAULTS, **{k: v for k, v in params.items() if k in DEFAULTS}}
    for name, parameter in PARAMETERS.items():
        why = parameter.problem(p[name])
        if why is not None:
            raise ValueError(why)
        if parameter.number is int and _is_number(p[name], int):
            p[name] = int(p[name])  # 6.0 is the integer 6, as JSON Schema has it
    p["features"] = [f for f in FEATURES if f in p["features"]]
    for rule in RULES:
        if rule.broken(p):
            raise ValueError(rule.message)
    return p


def needs_temperature(params: Mapping[str, Any]) -> bool:
    """True when the named method cannot be fitted without temperature."""
    method = params.get("method", DEFAULTS["method"])
    features = params.get("features", DEFAULTS["features"])
    return method == "cubic" or (method == "paper" and "temperature" in features)


def check_anchor(anchor_s: float | None, durations_s: Sequence[float]) -> None:
    """ValueError unless `anchor_s` is shorter than every run it is used with: a run's
    first W seconds give its offset, and the rest is what the shape must explain."""
    if anchor_s is None or not durations_s:
        return
    shortest = float(min(durations_s))
    if anchor_s >= shortest:
        raise ValueError(
            f"anchor_s ({anchor_s:g} s) must be shorter than every run used; the shortest "
            f"lasts {shortest:g} s"
        )
