"""The trust tally: what the trust tests tried and what happened, counted for the session.

Under pytest-xdist each worker counts its own tests; `tests/conftest.py` sends a worker's
counts to the controller when it finishes and adds them up there, so the summary and the
JSON report cover the whole suite.
"""

from __future__ import annotations

import json
from collections import defaultdict


class Tally:
    """tally(kind, outcome, n=1): count `n` inputs/faults of `kind` that ended in `outcome`."""

    def __init__(self) -> None:
        self.counts: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))

    def __call__(self, kind: str, outcome: str, n: int = 1) -> None:
        self.counts[kind][outcome] += n

    def get(self, kind: str, outcome: str) -> int:
        return self.counts.get(kind, {}).get(outcome, 0)

    def dumps(self) -> str:
        return json.dumps(self.counts, indent=2, sort_keys=True)

    def merge(self, text: str) -> None:
        """Add the counts of `dumps()` (another process's)."""
        for kind, outcomes in json.loads(text).items():
            for outcome, n in outcomes.items():
                self(kind, outcome, n)


#: The session's tally (the `tally` fixture of tests/trust).
TALLY = Tally()
