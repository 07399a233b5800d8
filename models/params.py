"""The training parameters: their defaults and their rules, in one place.

`DEFAULTS` is what a training request uses for every parameter it leaves out (the
automatic choice, with the paper's denoiser and σ search). `RULES` are the rules across
parameters, each with its message and its JSON Schema form. `check(params)` applies both
and returns the parameters as used; `models.drift.DriftModel` calls it in `fit`, the
service's request schema (`service.schemas.versions`) states the same defaults, choices
and rules from here, and a training job's plan asks `needs_temperature` and
`check_anchor` of the same module.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = [
    "AXES",
    "DEFAULTS",
    "FEATURES",
    "METHODS",
    "MIN_TEMPERATURE_SPAN_C",
    "RULES",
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

DEFAULTS: dict[str, Any] = {
    "method": "auto",
    "wavelet": "sym6",
    "level": 6,
    "alpha": 2.0,
    "mode": "soft",
    "best_basis": "shannon",
    "threshold": "bm",
    "sigma": "auto",
    "features": ["t"],
    "anchor_s": None,
}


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


def _positive(value: Any) -> bool:
    return (
        isinstance(value, int | float)
        and not isinstance(value, bool)
        and math.isfinite(value)
        and value > 0
    )


def check(params: Mapping[str, Any]) -> dict[str, Any]:
    """The parameters as used: `params` over `DEFAULTS`, each checked, then the rules;
    ValueError naming the first that is wrong."""
    unknown = sorted(set(params) - set(DEFAULTS) - {"axes", "denoise", "min_temperature_span_c"})
    if unknown:
        raise ValueError(f"unknown parameter {unknown[0]!r}")
    p = {**DEFAULTS, **{k: v for k, v in params.items() if k in DEFAULTS}}
    if p["method"] not in METHODS:
        raise ValueError(f"method must be one of {list(METHODS)}, got {p['method']!r}")
    features = p["features"]
    if (
        isinstance(features, str)
        or not isinstance(features, Sequence)
        or not features
        or any(f not in FEATURES for f in features)
        or len(set(features)) != len(features)
    ):
        raise ValueError(f"features must be a non-empty subset of {list(FEATURES)}, got {features}")
    p["features"] = [f for f in FEATURES if f in features]
    if p["sigma"] != "auto" and not _positive(p["sigma"]):
        raise ValueError(f"sigma must be a positive number or 'auto', got {p['sigma']!r}")
    if p["anchor_s"] is not None and not _positive(p["anchor_s"]):
        raise ValueError(f"anchor_s must be a positive number of seconds, got {p['anchor_s']!r}")
    level = p["level"]
    if isinstance(level, bool) or not isinstance(level, int) or level < 1:
        raise ValueError(f"level must be a positive integer, got {level!r}")
    if not (_positive(p["alpha"]) and p["alpha"] > 1):
        raise ValueError(f"alpha must be a number above 1, got {p['alpha']!r}")
    for name, allowed in (("mode", MODES), ("best_basis", BEST_BASES), ("threshold", THRESHOLDS)):
        if p[name] not in allowed:
            raise ValueError(f"{name} must be one of {list(allowed)}, got {p[name]!r}")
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
