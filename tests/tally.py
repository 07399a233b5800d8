"""The trust tally's counts: what the trust tests tried and what happened.

Kept in one place for the whole session. Under pytest-xdist each worker counts its own
tests; `tests/conftest.py` sends a worker's counts to the controller when it finishes and
adds them up there, so the summary and the JSON report cover the whole suite.
"""

from __future__ import annotations

import json
from collections import defaultdict

#: {kind: {outcome: n}}
COUNTS: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))


def add(kind: str, outcome: str, n: int = 1) -> None:
    COUNTS[kind][outcome] += n


def dumps() -> str:
    return json.dumps(COUNTS, indent=2, sort_keys=True)


def merge(text: str) -> None:
    """Add the counts of `dumps()` (another process's)."""
    for kind, outcomes in json.loads(text).items():
        for outcome, n in outcomes.items():
            add(kind, outcome, n)
