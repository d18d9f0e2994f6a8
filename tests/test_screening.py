"""The seeded screening design that gives the gradient stage its multi-start points."""

from __future__ import annotations

import numpy as np
import pytest

from pneumodel.parameters import InputError
from pneumodel.tuning.gradient import screening_points
from pneumodel.tuning.jobs import job_from_mapping
from pneumodel.tuning.run import solver_options

LO, HI = np.log([1e2, 1e4, 1e-5]), np.log([1e4, 1e6, 0.5])


def test_points_are_seeded_in_bounds_and_extend_each_other():
    a = screening_points(LO, HI, 16, seed=1)
    assert a.shape == (16, 3)
    assert np.all(a >= LO) and np.all(a <= HI)
    assert np.array_equal(a, screening_points(LO, HI, 16, seed=1))
    assert not np.array_equal(a, screening_points(LO, HI, 16, seed=2))
    assert np.array_equal(screening_points(LO, HI, 5, seed=1), a[:5])  # no warning at n = 5


def test_points_fill_the_box():
    """A space-filling design: every variable's log range is covered in every quarter."""
    unit = (screening_points(LO, HI, 16, seed=1) - LO) / (HI - LO)
    for column in unit.T:
        assert sorted(np.floor(column * 4).astype(int).tolist()) == [0] * 4 + [1] * 4 + [
            2] * 4 + [3] * 4


def _job(**solver):
    return job_from_mapping({
        "controller": "adrc", "seed": 1, "horizon": 0.02, "scenarios": {"free": 1.0},
        "variables": {"omega_c": [1e3, 2e5]}, "weights": {"tracking": 1.0, "switching": 1.0},
        "solver": solver})


def test_solver_options_defaults_and_errors():
    opts = solver_options(_job(screening=8, starts=3))
    assert (opts.screening, opts.starts, opts.max_iter) == (8, 3, 30)
    assert (solver_options(_job()).screening, solver_options(_job()).starts) == (0, 1)
    with pytest.raises(InputError, match=r"job.solver.starts = 2: allowed range \[1, 1\]"):
        solver_options(_job(starts=2))
    with pytest.raises(InputError, match=r"job.solver.screening = -1: allowed range \[0, inf\)"):
        solver_options(_job(screening=-1))
