"""Suite-wide fixtures."""

from __future__ import annotations

import sys
from collections.abc import Iterator

import pytest


@pytest.fixture(autouse=True)
def _denormals_as_a_fresh_process_has_them() -> Iterator[None]:
    """A CPU Algorithm turns on flush-to-zero for its thread (learner.algorithms.flush_denormals);
    turn it off again after each test, so tests that need subnormal floats (hypothesis) do not
    depend on the order the suite runs in."""
    yield
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_flush_denormal(False)
