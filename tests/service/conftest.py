"""Fixtures shared by the service tests."""

from __future__ import annotations

import pytest

from service import training
from tests.service.s2_helpers import stub_evaluation


@pytest.fixture
def fast(monkeypatch):
    """Training without the Table-1 evaluation (a stub stands in for it), for speed; the
    tests that check the evaluation itself do not use this."""
    monkeypatch.setattr(training, "evaluate_model_version", stub_evaluation)
