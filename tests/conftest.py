"""Shared fixtures. The compiled-code cache of the whole session lives in a fresh temporary
folder, so every test run exercises C generation and compilation from scratch."""

from __future__ import annotations

import os
import tempfile

import pytest

_CACHE = tempfile.mkdtemp(prefix="pneumodel-test-cache-")
os.environ["PNEUMODEL_CACHE_DIR"] = _CACHE


@pytest.fixture(scope="session")
def thesis_runs():
    """All 3 controllers x 4 scenarios at the thesis preset (compiled), run once per session."""
    from pneumodel.report.labels import thesis_controllers
    from pneumodel.simulation.runner import simulate
    from pneumodel.simulation.scenarios import SCENARIOS

    return {(c, s): simulate(c, s) for s in SCENARIOS for c in thesis_controllers()}
