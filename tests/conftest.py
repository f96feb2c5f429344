"""Suite-wide fixtures."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator

import pytest

# `zenav train`'s small SAC compiles its update graphs by default (AlgoConfig.compile): seconds per
# process that the suite's many short trainings (and the processes they spawn, which inherit this)
# would each spend. PyTorch's own switch makes torch.compile run eagerly everywhere in the suite;
# tests/test_compile.py turns compiling back on for the compiled update's own tests.
os.environ.setdefault("TORCH_COMPILE_DISABLE", "1")


@pytest.fixture(autouse=True)
def _denormals_as_a_fresh_process_has_them() -> Iterator[None]:
    """A CPU Algorithm turns on flush-to-zero for its thread (learner.algorithms.flush_denormals);
    turn it off again after each test, so tests that need subnormal floats (hypothesis) do not
    depend on the order the suite runs in."""
    yield
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_flush_denormal(False)
