"""The one rule for a test whose outside requirement is missing (PostgreSQL, Chromium,
HAProxy, the larger set of recordings): locally it is skipped, saying why on stderr; under
CI (`CI` set, as `.ci/run` does), where the requirement is installed, it fails."""

from __future__ import annotations

import os
import sys
from typing import NoReturn

import pytest


def unavailable(what: str, reason: str) -> NoReturn:
    """Skip (locally) or fail (under CI) the calling test: `what` is missing because
    `reason`."""
    if os.environ.get("CI"):
        pytest.fail(f"{what} required in CI: {reason}")
    print(f"\nskipping tests that need {what}: {reason}", file=sys.stderr)
    pytest.skip(f"{what} unavailable: {reason}")
