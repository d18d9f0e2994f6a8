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


def test_per_stage_solver_options_and_their_errors():
    """horizons, per-stage max_iter/rollouts, warm_start and stop_without_gain (issue #11):
    optional, with defaults that keep the old behaviour, and one-line errors."""
    old = solver_options(_job(relative_widths=[3.0, 1.0], max_iter=12))
    assert (old.max_iter, old.rollouts_per_stage, old.horizons) == (12, 36, None)
    assert (old.warm_start, old.stop_without_gain, old.restart_from_best) == (False,) * 3
    assert solver_options(_job(restart_from_best=True)).restart_from_best is True
    opts = solver_options(_job(relative_widths=[3.0, 3.0], horizons=[0.01, 0.02],
                               max_iter=[12, 6], warm_start=True, stop_without_gain=True))
    assert opts.horizons == (0.01, 0.02) and opts.max_iter == (12, 6)
    assert opts.rollouts_per_stage == (36, 18)  # 3 x max_iter per stage
    assert opts.warm_start is True and opts.stop_without_gain is True
    bad = [
        ({"relative_widths": [3.0, 1.0], "horizons": [0.01]},
         r"job.solver.horizons: a list of 2 numbers \(one per stage\) in \(0, 0.02\] s"),
        ({"relative_widths": [3.0], "horizons": [0.03]}, r"in \(0, 0.02\] s"),
        ({"relative_widths": [3.0], "horizons": [0.0]}, r"in \(0, 0.02\] s"),
        ({"relative_widths": [3.0, 1.0], "max_iter": [12]},
         r"job.solver.max_iter: 1 values for 2 stages"),
        ({"relative_widths": [3.0, 1.0], "rollouts_per_stage": [5, 0]},
         r"job.solver.rollouts_per_stage = 0: allowed range \[1, inf\)"),
        ({"warm_start": 1}, r"job.solver.warm_start = 1: allowed: true or false"),
        ({"stop_without_gain": "yes"}, r"job.solver.stop_without_gain = 'yes': allowed"),
        ({"restart_from_best": 0}, r"job.solver.restart_from_best = 0: allowed: true or false"),
    ]
    for solver, message in bad:
        with pytest.raises(InputError, match=message) as err:
            solver_options(_job(**solver))
        assert "\n" not in str(err.value)


def test_baseline_first_reaching_and_the_comparison_at_equal_cost():
    """The result's "at equal exact J" numbers come from the two histories."""
    from types import SimpleNamespace

    from pneumodel.tuning.baseline import BaselineResult
    from pneumodel.tuning.run import _comparison

    base = BaselineResult({}, 1.0, 5, 2.5, history=[(1, 2.0), (2, 1.5), (3, 1.2), (5, 1.0)],
                          history_times=[0.5, 1.0, 1.5, 2.5])
    assert base.first_reaching(1.2) == (3, 1.5)
    assert base.first_reaching(1.3) == (3, 1.5)
    assert base.first_reaching(2.0) == (1, 0.5)
    assert base.first_reaching(0.99) is None
    grad = SimpleNamespace(exact_cost=1.2, exact_evaluations=3, rollouts=40, wall_time_s=1.0,
                           history=[(1, 2.0, 0.2), (2, 1.3, 0.6), (3, 1.2, 1.0)])
    doc = _comparison(grad, base)
    assert doc["baseline_to_gradient_best"] == {"evaluations": 3, "wall_time_s": 1.5}
    assert doc["gradient_to_baseline_best"] is None  # 1.2 never reached the baseline's 1.0
    assert doc["gradient_is_faster_at_equal_cost"] is True  # 1.0 s < 1.5 s
    assert doc["gradient"]["surrogate_rollouts"] == 40
    slow = SimpleNamespace(**{**vars(grad), "wall_time_s": 2.0})
    assert _comparison(slow, base)["gradient_is_faster_at_equal_cost"] is False
    good = SimpleNamespace(**{**vars(grad), "exact_cost": 0.9,
                              "history": [(1, 2.0, 0.2), (4, 0.9, 1.0)]})
    doc = _comparison(good, base)
    assert doc["baseline_to_gradient_best"] is None and doc["gradient_is_faster_at_equal_cost"]
    assert doc["gradient_to_baseline_best"] == {"exact_evaluations": 4, "wall_time_s": 1.0}


class _FakeExact:
    """Exact J = (z + 1)^2 in one variable (the optimum at z = -1)."""

    def __init__(self):
        self.evaluations = []

    def gains_from_log(self, z):
        return {"z": float(np.asarray(z).ravel()[0])}

    def evaluate(self, gains):
        from types import SimpleNamespace

        ev = SimpleNamespace(cost=(gains["z"] + 1.0) ** 2, gains=gains)
        self.evaluations.append(ev)
        return ev


class _FakeSurrogate:
    """J_sur: minimum at z = 2 on the short horizon (leads away), at z = -1 on the full one.
    Records the first point of each stage."""

    u_scale = 1.0

    def __init__(self):
        self.rollouts = self.total_rollouts = 0
        self.budget, self.firsts = 100, []

    def set_widths(self, width, horizon=None):
        self.widths, self.horizon, self.rollouts = (width,), horizon, 0
        self.firsts.append(None)

    def value_and_gradient(self, z):
        self.rollouts += 1
        self.total_rollouts += 1
        if self.firsts[-1] is None:
            self.firsts[-1] = float(z[0])
        target = 2.0 if self.horizon == 0.1 else -1.0
        return float((z[0] - target) ** 2), np.array([2.0 * (z[0] - target)])


@pytest.mark.parametrize("mode", ["plain", "stop", "restart"])
def test_stop_without_gain_and_restart_from_best(mode):
    """A short stage that leads away (exact J 9 against 1 at the start): the next stage starts
    from its solution (plain), does not run (stop_without_gain) or starts from the start
    point (restart_from_best)."""
    from pneumodel.tuning.gradient import _continuation

    exact, sur = _FakeExact(), _FakeSurrogate()
    stages = _continuation(exact, sur, np.array([0.0]), np.array([-5.0]), np.array([5.0]),
                           (1.0, 1.0), 20, 0, None, horizons=[0.1, None], warm_start=True,
                           stop_without_gain=mode == "stop", best_cost=1.0,
                           restart_from_best=mode == "restart")
    assert stages[0].exact_cost == pytest.approx(9.0, abs=1e-3)  # z -> 2
    assert stages[0].horizon == 0.1 and stages[0].rollouts >= 2
    if mode == "stop":
        assert len(stages) == 1
        return
    assert len(stages) == 2 and stages[1].exact_cost == pytest.approx(0.0, abs=1e-4)
    assert sur.firsts[1] == pytest.approx(0.0 if mode == "restart" else 2.0, abs=1e-3)
    assert sum(s.rollouts for s in stages) == sur.total_rollouts
