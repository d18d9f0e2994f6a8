"""Robust tuning: J over the nominal and sampled plants (mean or CVaR), the same in the exact
objective and the surrogate, independent of the executor; job validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pneumodel.tuning.jobs import job_from_mapping
from pneumodel.tuning.objective import ExactObjective, risk_weights
from pneumodel.validation import InputError

UNCERTAINTY = {"samples": 3, "seed": 7, "variables": {
    "mass": {"distribution": "uniform", "low": 0.08, "high": 0.2},
    "a_valve": {"distribution": "lognormal", "median": 0.005, "sigma": 0.3}}}


def _nominal_job():
    doc = _job().as_dict()
    return job_from_mapping({k: v for k, v in doc.items()
                             if k not in ("uncertainty", "risk", "alpha")})


def _job(**changes):
    doc = {"controller": "adrc", "seed": 1, "horizon": 0.01, "scenarios": {"free": 1.0},
           "variables": {"omega_c": [5e3, 2e5], "valve_threshold": [1e-3, 10.0]},
           "weights": {"tracking": 1.0, "switching": 1.0}, "uncertainty": UNCERTAINTY}
    doc.update(changes)
    return job_from_mapping(doc)


def test_plants_are_the_nominal_and_seeded_samples():
    job = _job()
    plants = job.plants()
    assert plants[0] == {} and len(plants) == 4
    assert all(0.08 <= p["mass"] <= 0.2 for p in plants[1:])
    assert job_from_mapping(job.as_dict()).plants() == plants  # round trip, same seed
    other = _job(uncertainty={**UNCERTAINTY, "seed": 8}).plants()
    assert other[1] != plants[1]


def test_risk_weights():
    assert risk_weights([1.0, 3.0, 2.0, 4.0], "mean", 0.8).tolist() == [0.25] * 4
    # CVaR_0.5 of 4 plants: the mean of the 2 costliest
    assert risk_weights([1.0, 3.0, 2.0, 4.0], "cvar", 0.5).tolist() == [0, 0.5, 0, 0.5]
    assert risk_weights([1.0, 3.0, 2.0, 4.0], "cvar", 0.9).tolist() == [0, 0, 0, 1.0]


def test_exact_j_is_the_mean_or_cvar_of_the_plant_costs():
    gains = {"omega_c": 2e4, "valve_threshold": 0.3}
    nominal = ExactObjective(_nominal_job(), jobs=1)
    mean = ExactObjective(_job(risk="mean"), jobs=1)
    cvar = ExactObjective(_job(risk="cvar", alpha=0.5), jobs=1)
    e_mean, e_cvar = mean.evaluate(gains), cvar.evaluate(gains)
    costs = np.array(e_mean.plant_costs)
    assert len(costs) == 4 and e_cvar.plant_costs == e_mean.plant_costs
    assert e_mean.cost == pytest.approx(costs.mean(), rel=1e-14)
    assert e_cvar.cost == pytest.approx(np.sort(costs)[-2:].mean(), rel=1e-14)
    # the nominal plant is the nominal job's plant, with the same normalisers
    assert costs[0] == pytest.approx(nominal.evaluate(gains).cost, rel=1e-14)
    assert e_mean.metrics == nominal.evaluate(gains).metrics
    assert len(set(costs.round(12))) == 4  # the plants differ


@pytest.mark.slow
def test_a_failing_plant_makes_j_infinite_and_says_which():
    # A valve of a tenth of the area cannot make up the -2 kg/s leak: P1 goes negative.
    job = _job(scenarios={"leak": 1.0}, horizon=0.52, uncertainty={
        "samples": 1, "seed": 1, "variables": {
            "a_valve": {"distribution": "uniform", "low": 5e-4, "high": 6e-4}}})
    obj = ExactObjective(job, jobs=1)
    ev = obj.evaluate({"omega_c": 5e4, "valve_threshold": 1e-3})
    assert math.isinf(ev.cost)
    assert ev.failure.startswith("plant 1, leak: simulation failed at t = 0.50")
    assert set(ev.metrics) == {"leak"}  # the nominal plant ran


def test_a_sampled_plant_outside_the_allowed_ranges_is_an_input_error():
    job = _job(uncertainty={"samples": 2, "seed": 1, "variables": {
        "p_supply": {"distribution": "uniform", "low": 1.5e5, "high": 1.6e5}}})
    with pytest.raises(InputError,
                       match=r"^job.uncertainty, plant 1 \(p_supply = 15\d{4}\): p_sum"):
        ExactObjective(job, jobs=1)


@pytest.mark.slow
def test_robust_evaluations_do_not_depend_on_the_executor():
    points = [{"omega_c": w, "valve_threshold": 0.3} for w in (1e4, 5e4, 1e5)]
    with ExactObjective(_job(risk="cvar"), jobs=1) as serial:
        expected = [(e.cost, e.plant_costs) for e in serial.evaluate_many(points)]
    with ExactObjective(_job(risk="cvar"), jobs=2) as pool:
        assert [(e.cost, e.plant_costs) for e in pool.evaluate_many(points)] == expected


def test_surrogate_aggregates_the_plants_like_the_exact_objective():
    from pneumodel.tuning.gradient import SurrogateObjective

    exact = ExactObjective(_job(risk="cvar", alpha=0.5), jobs=1)
    sur = SurrogateObjective(exact)
    sur.set_widths(3.0 * sur.u_scale)
    z = exact.z_start
    cost, grad = sur.value_and_gradient(z)
    assert np.isfinite(cost) and grad.shape == (2,)
    # finite differences of the aggregated surrogate cost (CVaR: away from ties)
    step = 1e-5
    for i in range(2):
        dz = np.zeros(2)
        dz[i] = step
        up, down = sur.value_and_gradient(z + dz)[0], sur.value_and_gradient(z - dz)[0]
        fd = (up - down) / (2 * step)
        assert abs(grad[i] - fd) <= 1e-3 * max(abs(fd), 1e-3 * abs(cost))


@pytest.mark.parametrize(
    ("changes", "fragment"),
    [
        ({"risk": "max"}, "job.risk: 'max' is unknown; allowed: mean, cvar"),
        ({"alpha": 1.0}, "job.alpha = 1: allowed range [0, 1)"),
        ({"uncertainty": {**UNCERTAINTY, "variables": {"omega_c": {
            "distribution": "uniform", "low": 1.0, "high": 2.0}}}},
         "job.uncertainty.variables.omega_c: not a plant parameter"),
        ({"uncertainty": {"samples": 0, "seed": 1, "variables": UNCERTAINTY["variables"]}},
         "job.uncertainty.samples = 0"),
    ],
)
def test_bad_robust_jobs(changes, fragment):
    with pytest.raises(InputError) as err:
        _job(**changes)
    assert fragment in str(err.value)


def test_risk_without_uncertainty_is_an_error():
    doc = {k: v for k, v in _job().as_dict().items() if k not in ("uncertainty", "risk",
                                                                  "alpha")}
    with pytest.raises(InputError, match="job.risk: only with an \\[uncertainty\\] table"):
        job_from_mapping({**doc, "risk": "cvar"})
