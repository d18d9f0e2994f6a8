"""The exact tuning objective J and the Nelder-Mead baseline on it (short horizons)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pneumodel.parameters import InputError
from pneumodel.simulation.runner import simulate
from pneumodel.simulation.scenarios import SCENARIOS
from pneumodel.tuning.baseline import initial_simplex, nelder_mead, run_baseline
from pneumodel.tuning.jobs import job_from_mapping
from pneumodel.tuning.objective import METRIC_KEYS, ExactObjective


def _job(**changes):
    doc = {
        "controller": "adrc",
        "seed": 1,
        "horizon": 0.05,
        "scenarios": {"free": 1.0},
        "variables": {"omega_c": [1e3, 2e5], "valve_threshold": [1e-3, 10.0]},
        "weights": {"tracking": 1.0, "switching": 1.0},
        "baseline": {"max_evaluations": 25},
    }
    doc.update(changes)
    return job_from_mapping(doc)


def test_thesis_cost_is_the_sum_of_the_weights():
    job = _job(horizon=0.02, scenarios={"free": 1.0, "contact": 2.0},
               weights={"tracking": 1.0, "switching": 0.5, "effort": 0.25})
    obj = ExactObjective(job, jobs=1)
    ev = obj.evaluate(obj.thesis_gains)
    assert ev.cost == pytest.approx(1.75, abs=1e-12)
    assert ev is obj.thesis and obj.evaluations == [] and obj.cache_hits == 1
    assert set(obj.normalisers) == {"free", "contact"}
    for s, n in obj.normalisers.items():
        assert n == {k: ev.metrics[s][k] for k in
                     ("iae_position_m_s", "switches_per_second", "control_effort")}


def test_cost_follows_the_formula_and_metrics_equal_simulate():
    # 0.46 s reaches into the steady-state-error window [0.45, 0.6), so SSE is a number too.
    job = _job(horizon=0.46, weights={"tracking": 2.0, "switching": 0.3, "effort": 0.1},
               fixed={"omega_o": 2e5})
    obj = ExactObjective(job, jobs=1)
    ev = obj.evaluate({"omega_c": 3e4, "valve_threshold": 0.5})
    assert ev.failure is None and ev.gains == {
        "omega_c": 3e4, "omega_o": 2e5, "b_hat": "b_min", "valve_threshold": 0.5}
    sc = dataclasses.replace(SCENARIOS["free"], duration=0.46)
    r = simulate("adrc", sc, gains=ev.gains, settings={"sample_time": job.sample_time})
    assert ev.metrics["free"] == {k: r.metrics[k] for k in METRIC_KEYS}
    assert ev.metrics["free"]["sse_position_m"] is not None
    n, m = obj.normalisers["free"], ev.metrics["free"]
    expected = (2.0 * m["iae_position_m_s"] / n["iae_position_m_s"]
                + 0.3 * m["switches_per_second"] / n["switches_per_second"]
                + 0.1 * m["control_effort"] / n["control_effort"])
    assert ev.cost == pytest.approx(expected, rel=1e-15)


def test_failing_gains_give_inf_with_the_message():
    # omega_c = 1e7 drives the loop to NaN within half a millisecond.
    job = _job(horizon=0.02, scenarios={"free": 1.0, "contact": 1.0},
               variables={"omega_c": [1e3, 2e7]})
    serial = ExactObjective(job, jobs=1)
    z = serial.log_from_gains({"omega_c": 1e7})
    ev = serial.evaluate_log(z)
    assert ev.cost == math.inf and ev.metrics == {}
    assert ev.failure.startswith("free: simulation failed at t = ")
    assert serial.evaluations == [ev]
    # The pool gives the same evaluation, failure and success alike.
    with ExactObjective(job, jobs=2) as parallel:
        assert parallel.normalisers == serial.normalisers
        assert parallel.evaluate_log(z) == ev
        good = serial.log_from_gains({"omega_c": 2e4})
        assert parallel.evaluate_log(good) == serial.evaluate_log(good)


def test_thesis_gains_must_run_at_the_jobs_sample_time():
    with pytest.raises(InputError, match=r"^job\.sample_time = 0\.0001: the preset's gains of "
                                         r"adrc fail there, so J has no normaliser \(free: .*"
                                         r"set normalise = \"start\""):
        ExactObjective(_job(sample_time=1e-4, substeps=2, horizon=0.01), jobs=1)


def test_cache_and_decision_vector_round_trip():
    obj = ExactObjective(_job(horizon=0.01, fixed={"omega_o": 1e5}), jobs=1)
    z = obj.z_start + np.array([0.3, -0.7])
    first = obj.evaluate_log(z)
    assert obj.evaluate_log(z.copy()) is first
    assert obj.evaluate(obj.gains_from_log(z)) is first
    assert len(obj.evaluations) == 1 and obj.cache_hits == 2

    gains = obj.gains_from_log(z)
    assert list(gains) == ["omega_c", "omega_o", "b_hat", "valve_threshold"]
    assert gains["omega_o"] == 1e5 and gains["b_hat"] == "b_min"  # fixed, thesis
    np.testing.assert_allclose(obj.log_from_gains(gains), z, rtol=0, atol=1e-14)
    start = dict(obj.job.start)
    back = obj.gains_from_log(obj.log_from_gains(start))
    assert back["omega_c"] == pytest.approx(start["omega_c"], rel=1e-15)
    assert back["valve_threshold"] == pytest.approx(start["valve_threshold"], rel=1e-15)
    # Outside the bounds, the decision vector is clipped onto them (exactly).
    clipped = obj.gains_from_log(obj.log_upper + 1.0)
    assert (clipped["omega_c"], clipped["valve_threshold"]) == (2e5, 10.0)
    with pytest.raises(ValueError, match="no logarithm"):
        obj.log_from_gains(obj.thesis_gains)  # valve_threshold = 0


def test_initial_simplex_is_seeded_inside_the_bounds():
    lo, hi = np.log([1e3, 1e-3, 1.0]), np.log([2e5, 10.0, 2.0])
    z0 = np.array([np.log(2e5), np.log(0.1), np.log(1.5)])  # on the upper omega_c bound
    a, b = initial_simplex(z0, lo, hi, 7), initial_simplex(z0, lo, hi, 7)
    assert np.array_equal(a, b) and not np.array_equal(a, initial_simplex(z0, lo, hi, 8))
    assert a.shape == (4, 3) and np.array_equal(a[0], z0)
    assert np.all(a >= lo) and np.all(a <= hi)
    assert np.linalg.matrix_rank(a[1:] - a[0]) == 3
    edges = np.linalg.norm((a[1:] - a[0]) / (hi - lo), axis=1)
    np.testing.assert_allclose(edges, 0.1, rtol=1e-12)


def test_nelder_mead_improves_the_exact_cost_deterministically():
    # Measured (ADRC, free, 0.05 s, budget 25): J 2.0 at the thesis gains, 1.256 at the start
    # (valve_threshold 0.1 kg/s), 1.006 after 25 evaluations (threshold ~3.1 kg/s: switching
    # 7.3e5 -> 4.3e3 per second at unchanged IAE). The bounds below leave a margin.
    job = _job()
    runs = []
    for _ in range(2):
        obj = ExactObjective(job, jobs=1)
        start = obj.evaluate_log(obj.z_start)
        runs.append((obj, start, run_baseline(obj)))
    (obj, start, result), (_, _, again) = runs
    assert obj.thesis.cost == pytest.approx(2.0, abs=1e-12)
    assert result.exact_cost < 0.55 * obj.thesis.cost
    assert result.exact_cost < 0.85 * start.cost
    best = result.best.metrics["free"]
    thesis = obj.thesis.metrics["free"]
    assert best["switches_per_second"] < 0.02 * thesis["switches_per_second"]
    assert best["iae_position_m_s"] < 1.01 * thesis["iae_position_m_s"]
    # Bookkeeping: at most the budget, history monotone and ending at the answer.
    assert result.evaluations == len(obj.evaluations) - 1 <= 25  # the start was evaluated first
    costs = [c for _, c in result.history]
    assert costs == sorted(costs, reverse=True) and costs[-1] == result.exact_cost
    assert result.gains == result.best.gains and result.exact_cost == result.best.cost
    # Deterministic: the same job and seed give the same run.
    assert (again.gains, again.exact_cost, again.evaluations, again.history) == (
        result.gains, result.exact_cost, result.evaluations, result.history)


def test_nelder_mead_budget_is_validated():
    obj = ExactObjective(_job(horizon=0.005), jobs=1)
    with pytest.raises(InputError, match=r"budget = 0: allowed range \[1, inf\)"):
        nelder_mead(obj, 0, 1)
    result = nelder_mead(obj, 3, 1)
    assert result.evaluations == 3 and len(result.history) == 3


def test_evaluate_many_equals_evaluate_one_by_one():
    job = _job(horizon=0.02, scenarios={"free": 1.0, "contact": 1.0})
    candidates = [{"omega_c": 3e4, "valve_threshold": 0.5}, {"omega_c": 1e4},
                  {"omega_c": 3e4, "valve_threshold": 0.5}]
    batch = ExactObjective(job, jobs=2)
    try:
        many = batch.evaluate_many(candidates)
    finally:
        batch.close()
    assert len(batch.evaluations) == 2 and batch.cache_hits == 1  # the repeat is not re-run
    assert many[0] is many[2]
    single = ExactObjective(job, jobs=1)
    for got, gains in zip(many, candidates):
        ref = single.evaluate(gains)
        assert got.cost == ref.cost and got.metrics == ref.metrics and got.gains == ref.gains


def test_normalise_start_makes_the_start_point_cost_the_sum_of_the_weights():
    job = _job(horizon=0.01, normalise="start", start={"omega_c": 2e4, "valve_threshold": 0.1})
    obj = ExactObjective(job, jobs=1)
    assert obj.reference.gains["omega_c"] == 2e4
    assert obj.evaluate(dict(job.start)).cost == pytest.approx(2.0, rel=1e-12)
    assert obj.thesis.cost != pytest.approx(2.0, rel=1e-3)  # the thesis gains are not the unit


def test_normalise_none_uses_the_stated_scales():
    job = _job(horizon=0.01, normalise="none",
               scales={"iae_position_m_s": 2e-5, "switches_per_second": 1e4})
    obj = ExactObjective(job, jobs=1)
    m = obj.thesis.metrics["free"]
    expected = m["iae_position_m_s"] / 2e-5 + m["switches_per_second"] / 1e4
    assert obj.thesis.cost == pytest.approx(expected, rel=1e-12)
    with pytest.raises(InputError, match=r"job.scales: only with normalise = \"none\""):
        _job(scales={"control_effort": 1.0})
