"""An independent, hand-written C loop of the thesis ADRC run agrees with the generated one.

``benchmarks/handwritten/thesis_adrc_loop.c`` is written by hand from the thesis's equations
(no code from the generator), with the package's parameter values. It must follow the
compiled loop sample by sample (round-off) over the whole free run and give the same valve
on-switch counts: a check of the generated code against a second implementation of the same
model and scheme.
"""

from __future__ import annotations

import importlib.util
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from pneumodel.simulation.runner import simulate

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_handwritten.py"

pytestmark = [pytest.mark.slow, pytest.mark.codegen,
              pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")]


def _module():
    spec = importlib.util.spec_from_file_location("bench_handwritten", BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_handwritten"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_handwritten_loop_follows_the_generated_one(tmp_path):
    hw = _module()
    so = hw.build(tmp_path)
    p, X0, x_ref, n, substeps = hw.setup()
    x_hand = np.zeros(n)
    end, counts = hw.run_handwritten(so, p, X0, x_ref, n, substeps, x_hand)
    ref = simulate("adrc", "free", window=(0.0, 0.6))
    x_pkg = ref.window["x"]
    assert x_pkg.shape == (n,)
    # Same operations up to their order: round-off only, over all 600 000 samples.
    assert np.max(np.abs(x_hand - x_pkg)) <= 1e-12 * np.max(np.abs(x_pkg))
    assert counts.tolist() == ref.metrics["valve_excitations"]
    assert np.all(np.isfinite(end)) and 0.0 <= end[0] <= 0.15
