"""The varied inputs of a sweep and the designs that sample them (pneumodel.sweeps.design)."""

from __future__ import annotations

import itertools
import math
import tomllib

import numpy as np
import pytest
from scipy import stats

from pneumodel.sweeps.design import (
    DESIGNS,
    DISTRIBUTIONS,
    Design,
    Variable,
    design_points,
    parse_design,
    parse_variables,
)
from pneumodel.validation import InputError

EXAMPLE = """
seed = 11
[design]
kind = "monte-carlo"
samples = 200
[variables.mass]
distribution = "uniform"
low = 0.08
high = 0.15
[variables.p_supply]
distribution = "normal"
mean = 7.0e5
std = 3.0e4
low = 6.0e5
[variables.a_valve]
distribution = "lognormal"
median = 5e-3
sigma = 0.2
[variables.omega_c]
distribution = "grid"
values = [1e4, 5e4]
"""


def _sweep(variables: dict, design: dict, seed=0):
    vs = parse_variables(variables)
    return vs, parse_design(design, seed, vs)


def _draws(spec: dict, n: int = 20_000, kind: str = "monte-carlo", seed: int = 3) -> np.ndarray:
    vs, d = _sweep({"x": spec}, {"kind": kind, "samples": n}, seed)
    return np.array([p["x"] for p in design_points(vs, d)])


def test_constants():
    assert DISTRIBUTIONS == ("uniform", "normal", "lognormal", "grid")
    assert DESIGNS == ("grid", "sobol", "monte-carlo")


def test_example_sweep_parses_and_samples():
    doc = tomllib.loads(EXAMPLE)
    vs = parse_variables(doc["variables"])
    d = parse_design(doc["design"], doc["seed"], vs)
    assert [v.name for v in vs] == ["mass", "p_supply", "a_valve", "omega_c"]
    assert d == Design("monte-carlo", 200, 11)
    assert vs[1] == Variable("p_supply", "normal", low=6.0e5, mean=7.0e5, std=3.0e4)
    points = design_points(vs, d)
    assert len(points) == 200 and all(list(p) == [v.name for v in vs] for p in points)
    assert all(type(x) is float for p in points for x in p.values())
    assert all(0.08 <= p["mass"] <= 0.15 and p["p_supply"] >= 6.0e5 for p in points)
    assert {p["omega_c"] for p in points} == {1e4, 5e4}


def test_grid_is_the_cartesian_product_last_variable_fastest():
    vs, d = _sweep({"a": {"distribution": "grid", "values": [1, 2]},
                    "b": {"distribution": "uniform", "low": 0.0, "high": 1.0, "points": 3},
                    "c": {"distribution": "grid", "values": [10.0, 20.0]}}, {"kind": "grid"})
    assert d.samples is None
    points = design_points(vs, d)
    expected = [{"a": a, "b": b, "c": c}
                for a, b, c in itertools.product([1.0, 2.0], [0.0, 0.5, 1.0], [10.0, 20.0])]
    assert points == expected and len(points) == 12
    assert points[1] == {"a": 1.0, "b": 0.0, "c": 20.0}  # c varies fastest
    assert points[2] == {"a": 1.0, "b": 0.5, "c": 10.0}


def test_uniform_points_are_linspace_low_to_high():
    vs, d = _sweep({"m": {"distribution": "uniform", "low": 0.08, "high": 0.15, "points": 8}},
                   {"kind": "grid"})
    got = [p["m"] for p in design_points(vs, d)]
    assert got == np.linspace(0.08, 0.15, 8).tolist()
    assert got[0] == 0.08 and got[-1] == 0.15


def test_sobol_is_reproducible_and_a_larger_n_extends_a_smaller_one():
    spec = {"x": {"distribution": "uniform", "low": 0.0, "high": 1.0},
            "y": {"distribution": "normal", "mean": 1.0, "std": 0.5}}
    vs = parse_variables(spec)
    small = design_points(vs, parse_design({"kind": "sobol", "samples": 10}, 5, vs))
    again = design_points(vs, parse_design({"kind": "sobol", "samples": 10}, 5, vs))
    large = design_points(vs, parse_design({"kind": "sobol", "samples": 37}, 5, vs))
    other = design_points(vs, parse_design({"kind": "sobol", "samples": 10}, 6, vs))
    assert small == again and len(large) == 37 and large[:10] == small
    assert other != small


def test_sobol_uses_scipy_scrambled_sobol_base2():
    vs, d = _sweep({"x": {"distribution": "uniform", "low": 0.0, "high": 1.0},
                    "y": {"distribution": "uniform", "low": 0.0, "high": 1.0}},
                   {"kind": "sobol", "samples": 5}, seed=42)
    u = stats.qmc.Sobol(2, scramble=True, seed=42).random_base2(3)[:5]
    assert [[p["x"], p["y"]] for p in design_points(vs, d)] == u.tolist()


def test_sobol_points_are_stratified():
    x = _draws({"distribution": "uniform", "low": 0.0, "high": 1.0}, n=16, kind="sobol")
    assert sorted(np.floor(x * 16).astype(int).tolist()) == list(range(16))
    vs, d = _sweep({"a": {"distribution": "uniform", "low": 0.0, "high": 1.0},
                    "b": {"distribution": "uniform", "low": 0.0, "high": 1.0}},
                   {"kind": "sobol", "samples": 64}, seed=9)
    points = design_points(vs, d)
    for name in "ab":  # each 1-D projection of a Sobol net is stratified too
        cells = sorted(math.floor(p[name] * 64) for p in points)
        assert cells == list(range(64))


def test_monte_carlo_is_reproducible_per_seed_and_differs_across_seeds():
    spec = {"distribution": "uniform", "low": 0.0, "high": 1.0}
    a, b, c = (_draws(spec, n=50, seed=s) for s in (7, 7, 8))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    # bit for bit the documented generator: default_rng(seed).random((samples, d))
    assert np.array_equal(a, np.random.default_rng(7).random((50, 1))[:, 0])
    assert np.array_equal(_draws(spec, n=80, seed=7)[:50], a)


def test_normal_draws_match_the_distribution():
    n, mean, std = 20_000, 7.0e5, 3.0e4
    x = _draws({"distribution": "normal", "mean": mean, "std": std}, n=n)
    assert abs(x.mean() - mean) < 3 * std / math.sqrt(n)
    assert x.std() == pytest.approx(std, rel=0.03)
    assert stats.kstest(x, "norm", args=(mean, std)).pvalue > 1e-3


def test_lognormal_draws_match_the_distribution():
    x = _draws({"distribution": "lognormal", "median": 5e-3, "sigma": 0.2})
    assert np.all(x > 0)
    assert np.median(x) == pytest.approx(5e-3, rel=0.02)
    assert np.log(x).std() == pytest.approx(0.2, rel=0.03)


@pytest.mark.parametrize("kind", ["monte-carlo", "sobol"])
def test_truncated_normal_stays_inside_and_has_the_truncnorm_mean(kind):
    n, mean, std, low, high = 20_000, 7.0e5, 3.0e4, 6.9e5, 7.6e5
    x = _draws({"distribution": "normal", "mean": mean, "std": std, "low": low, "high": high},
               n=n, kind=kind)
    assert x.min() >= low and x.max() <= high
    ref = stats.truncnorm((low - mean) / std, (high - mean) / std, loc=mean, scale=std)
    assert abs(x.mean() - ref.mean()) < 3 * ref.std() / math.sqrt(n)
    # one-sided: only low; no value below it, and far more mass than the untruncated lower tail
    y = _draws({"distribution": "normal", "mean": 0.0, "std": 1.0, "low": 1.0}, n=n)
    assert y.min() >= 1.0
    assert abs(y.mean() - stats.truncnorm(1.0, np.inf).mean()) < 3 / math.sqrt(n)


def test_truncation_far_in_the_upper_tail_is_exact():
    # cdf(10) rounds to 1: the window must be measured with the survival function
    x = _draws({"distribution": "normal", "mean": 0.0, "std": 1.0, "low": 10.0, "high": 10.5},
               n=2000)
    assert np.all(np.isfinite(x)) and x.min() >= 10.0 and x.max() <= 10.5
    assert x.mean() == pytest.approx(stats.truncnorm(10.0, 10.5).mean(), abs=0.01)
    assert np.unique(x).size > 1900  # not collapsed onto an endpoint


def test_truncated_lognormal_stays_inside():
    x = _draws({"distribution": "lognormal", "median": 5e-3, "sigma": 0.5, "low": 4e-3,
                "high": 6e-3})
    assert x.min() >= 4e-3 and x.max() <= 6e-3
    ref = stats.truncnorm((math.log(4e-3) - math.log(5e-3)) / 0.5,
                          (math.log(6e-3) - math.log(5e-3)) / 0.5, loc=math.log(5e-3), scale=0.5)
    assert abs(np.log(x).mean() - ref.mean()) < 3 * ref.std() / math.sqrt(x.size)


def test_grid_variable_in_monte_carlo_picks_its_values_equally_often():
    x = _draws({"distribution": "grid", "values": [1.0, 2.0, 3.0]}, n=9000)
    values, counts = np.unique(x, return_counts=True)
    assert values.tolist() == [1.0, 2.0, 3.0]
    assert np.all(np.abs(counts / 9000 - 1 / 3) < 0.02)


def test_ppf_directly():
    v = Variable("g", "grid", values=(5.0, 6.0))
    assert v.ppf(np.array([0.0, 0.49, 0.5, 0.999999, 1.0])).tolist() == [5.0, 5.0, 6.0, 6.0, 6.0]
    n = Variable("n", "normal", mean=1.0, std=2.0)
    assert n.ppf(np.array([0.5]))[0] == pytest.approx(1.0)
    assert n.ppf(np.array([stats.norm.cdf(1.0)]))[0] == pytest.approx(3.0)
    assert np.all(np.isfinite(n.ppf(np.array([0.0, 1.0]))))  # u clipped into (0, 1)
    ln = Variable("l", "lognormal", median=2.0, sigma=0.3)
    assert ln.ppf(np.array([0.5]))[0] == pytest.approx(2.0)


def test_as_dict_round_trips():
    doc = tomllib.loads(EXAMPLE)
    vs = parse_variables(doc["variables"])
    assert parse_variables({v.name: v.as_dict() for v in vs}) == vs
    assert vs[3].as_dict() == {"distribution": "grid", "values": [1e4, 5e4]}
    assert vs[1].as_dict() == {"distribution": "normal", "mean": 7e5, "std": 3e4, "low": 6e5}
    d = parse_design(doc["design"], doc["seed"], vs)
    assert d.as_dict() == {"kind": "monte-carlo", "samples": 200}
    assert parse_design(d.as_dict(), d.seed, vs) == d
    grid = Design("grid", None, 0)
    assert grid.as_dict() == {"kind": "grid"}


def test_largest_seed_is_accepted():
    vs = parse_variables({"x": {"distribution": "uniform", "low": 0.0, "high": 1.0}})
    for kind in ("sobol", "monte-carlo"):
        d = parse_design({"kind": kind, "samples": 4}, 2**63 - 1, vs)
        assert d.seed == 2**63 - 1 and len(design_points(vs, d)) == 4


U = {"distribution": "uniform", "low": 0.0, "high": 1.0}
BAD_VARIABLES = [
    ({}, r"^sweep\.variables = \{\}: no variables"),
    ({"m": {"distribution": "beta"}},
     r"^sweep\.variables\.m\.distribution = 'beta'; allowed 'uniform' \| 'normal'"),
    ({"m": {"low": 0.0}}, r"^sweep\.variables\.m\.distribution: missing; allowed 'uniform'"),
    ({"m": U | {"std": 1.0}},
     r"^sweep\.variables\.m\.std: unknown key for distribution 'uniform'; allowed keys low, high"),
    ({"m": {"distribution": "uniform", "low": 0.0}},
     r"^sweep\.variables\.m\.high: missing; distribution 'uniform' needs low, high"),
    ({"m": U | {"low": "0.1"}}, r"^sweep\.variables\.m\.low = '0\.1': not a number; allowed"),
    ({"m": U | {"high": True}}, r"^sweep\.variables\.m\.high = True: not a number"),
    ({"m": U | {"high": math.nan}}, r"^sweep\.variables\.m\.high = nan: allowed range \(0, inf\)"),
    ({"m": U | {"low": 1.0}}, r"^sweep\.variables\.m\.high = 1: allowed range \(1, inf\)"),
    ({"m": U | {"low": 2.0}}, r"^sweep\.variables\.m\.high = 1: allowed range \(2, inf\)"),
    ({"m": U | {"points": 1}},
     r"^sweep\.variables\.m\.points = 1: allowed range integers in \[2, 1073741824\]"),
    ({"m": U | {"points": 3.0}}, r"^sweep\.variables\.m\.points = 3\.0: allowed range integers"),
    ({"p": {"distribution": "normal", "mean": 1.0, "std": 0.0}},
     r"^sweep\.variables\.p\.std = 0: allowed range \(0, inf\)"),
    ({"p": {"distribution": "normal", "mean": 1.0, "std": -1.0}},
     r"^sweep\.variables\.p\.std = -1: allowed range \(0, inf\)"),
    ({"p": {"distribution": "normal", "mean": 1.0, "std": 1.0, "points": 3}},
     r"^sweep\.variables\.p\.points: unknown key for distribution 'normal'"),
    ({"p": {"distribution": "normal", "mean": 0.0, "std": 1.0, "low": 50.0}},
     r"^sweep\.variables\.p\.low = 50: truncation to \[50, inf\) has zero probability; allowed"),
    ({"p": {"distribution": "normal", "mean": 0.0, "std": 1.0, "high": -50.0}},
     r"^sweep\.variables\.p\.high = -50: truncation .* zero probability; allowed range"),
    ({"a": {"distribution": "lognormal", "median": 0.0, "sigma": 0.2}},
     r"^sweep\.variables\.a\.median = 0: allowed range \(0, inf\)"),
    ({"a": {"distribution": "lognormal", "median": 1.0, "sigma": -0.2}},
     r"^sweep\.variables\.a\.sigma = -0\.2: allowed range \(0, inf\)"),
    ({"a": {"distribution": "lognormal", "median": 1.0, "sigma": 0.2, "low": 0.0}},
     r"^sweep\.variables\.a\.low = 0: allowed range \(0, inf\)"),
    ({"a": {"distribution": "lognormal", "median": 1.0, "sigma": 0.01, "low": 3.0}},
     r"^sweep\.variables\.a\.low = 3: truncation .* zero probability"),
    ({"g": {"distribution": "grid", "values": []}},
     r"^sweep\.variables\.g\.values = \[\]: allowed a list of >= 1 numbers"),
    ({"g": {"distribution": "grid", "values": 3.0}},
     r"^sweep\.variables\.g\.values = 3\.0: allowed a list of >= 1 numbers"),
    ({"g": {"distribution": "grid", "values": [1.0, "x"]}},
     r"^sweep\.variables\.g\.values\[1\] = 'x': not a number"),
    ({"g": {"distribution": "grid"}}, r"^sweep\.variables\.g\.values: missing"),
    ({"g": {"distribution": "grid", "values": [1.0], "low": 0.0}},
     r"^sweep\.variables\.g\.low: unknown key for distribution 'grid'; allowed keys values$"),
]


@pytest.mark.parametrize(("table", "match"), BAD_VARIABLES)
def test_bad_variables_raise_one_line_naming_the_field(table, match):
    with pytest.raises(InputError, match=match) as info:
        parse_variables(table)
    assert "\n" not in str(info.value)


def test_variables_where_prefix_is_used():
    with pytest.raises(InputError, match=r"^tune\.robust\.variables\.m\.high: missing"):
        parse_variables({"m": {"distribution": "uniform", "low": 0.0}},
                        where="tune.robust.variables")


UNIFORM = {"m": U}
NORMAL = {"p": {"distribution": "normal", "mean": 1.0, "std": 0.1}}
BAD_DESIGNS = [
    (UNIFORM | {"g": {"distribution": "grid", "values": [1.0]}}, {"kind": "grid"}, 0,
     r"^sweep\.variables\.m\.points: missing; a grid design needs points"),
    (NORMAL, {"kind": "grid"}, 0, r"^sweep\.variables\.p\.distribution = 'normal': not allowed "
     r"in a grid design; allowed 'grid', or 'uniform' with points"),
    (UNIFORM, {"kind": "latin"}, 0,
     r"^sweep\.design\.kind = 'latin'; allowed 'grid' \| 'sobol' \| 'monte-carlo'$"),
    (UNIFORM, {"samples": 3}, 0, r"^sweep\.design\.kind: missing; allowed 'grid'"),
    (UNIFORM, {"kind": "sobol", "samples": 3, "n": 1}, 0,
     r"^sweep\.design\.n: unknown key; allowed keys kind, samples"),
    (UNIFORM, {"kind": "sobol"}, 0, r"^sweep\.design\.samples: missing; kind = 'sobol' needs"),
    (UNIFORM, {"kind": "monte-carlo", "samples": 0}, 0,
     r"^sweep\.design\.samples = 0: allowed range integers in \[1, 1073741824\]"),
    (UNIFORM, {"kind": "monte-carlo", "samples": 2.0}, 0, r"^sweep\.design\.samples = 2\.0"),
    (UNIFORM, {"kind": "monte-carlo", "samples": "5"}, 0, r"^sweep\.design\.samples = '5'"),
    ({"m": U | {"points": 3}}, {"kind": "grid", "samples": 3}, 0,
     r"^sweep\.design\.samples: not allowed for kind = 'grid' .*; allowed for 'sobol'"),
    ({"m": U | {"points": 3}}, {"kind": "sobol", "samples": 3}, 0,
     r"^sweep\.variables\.m\.points = 3: allowed only in a grid design, not kind = 'sobol'$"),
    (UNIFORM, {"kind": "sobol", "samples": 3}, -1,
     r"^sweep\.seed = -1: allowed range integers in \[0, 9223372036854775807\]$"),
    (UNIFORM, {"kind": "sobol", "samples": 3}, 2**63, r"^sweep\.seed = 9223372036854775808:"),
    (UNIFORM, {"kind": "sobol", "samples": 3}, 1.0, r"^sweep\.seed = 1\.0: allowed range"),
    (UNIFORM, {"kind": "sobol", "samples": 3}, True, r"^sweep\.seed = True: allowed range"),
    (UNIFORM, {"kind": "sobol", "samples": 3}, None, r"^sweep\.seed = None: allowed range"),
]


@pytest.mark.parametrize(("variables", "design", "seed", "match"), BAD_DESIGNS)
def test_bad_designs_raise_one_line_naming_the_field(variables, design, seed, match):
    vs = parse_variables(variables)
    with pytest.raises(InputError, match=match) as info:
        parse_design(design, seed, vs)
    assert "\n" not in str(info.value)


def test_design_needs_variables():
    with pytest.raises(InputError, match=r"^sweep\.variables: no variables"):
        parse_design({"kind": "sobol", "samples": 3}, 0, ())


def test_huge_grid_is_refused():
    vs = parse_variables({f"v{i}": U | {"points": 1000} for i in range(4)})
    with pytest.raises(InputError, match=r"^sweep\.design\.kind = 'grid': 1000000000000 points"):
        parse_design({"kind": "grid"}, 0, vs)
