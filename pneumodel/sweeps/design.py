"""The varied inputs of a sweep (and of robust tuning) and the designs that sample them.

Sobol and Monte-Carlo designs draw points in the unit cube and map each coordinate through its
variable's inverse CDF (:meth:`Variable.ppf`): one seed gives the same points bit for bit, and a
larger ``samples`` extends a smaller one (the first n points are shared).
"""

from __future__ import annotations

import itertools
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from reprlib import repr as _show  # short, one-line reprs for messages
from typing import Any

import numpy as np
from scipy.stats import norm, qmc

from ..validation import POSITIVE, Bound, InputError, as_number, check_in

__all__ = ["DISTRIBUTIONS", "DESIGNS", "Variable", "Design", "parse_variables", "parse_design",
           "design_points"]

DISTRIBUTIONS = ("uniform", "normal", "lognormal", "grid")
DESIGNS = ("grid", "sobol", "monte-carlo")

# (required, optional) keys of each distribution, besides ``distribution`` itself
_KEYS = {
    "uniform": (("low", "high"), ("points",)),
    "normal": (("mean", "std"), ("low", "high")),
    "lognormal": (("median", "sigma"), ("low", "high")),
    "grid": (("values",), ()),
}
_MAX_POINTS = 2**30  # scipy's Sobol engine ends at 2**30 points; also caps a grid's size
_MAX_SEED = 2**63 - 1
_ANY = Bound()  # any finite number
# rng.random() may return exactly 0.0, whose normal ppf is -inf: keep u strictly inside (0, 1)
_U_LO, _U_HI = float(np.nextafter(0.0, 1.0)), float(np.nextafter(1.0, 0.0))


@dataclass(frozen=True)
class Variable:
    """One varied input of a sweep and the distribution it is drawn from.

    Parameters
    ----------
    name : str
        The input's name (the parameter or field the sweep sets).
    distribution : str
        One of :data:`DISTRIBUTIONS`. All values below are in the input's unit unless noted.
    low, high : float or None
        ``uniform``: the interval. ``normal``/``lognormal``: optional truncation bounds.
    mean, std, median, sigma : float or None
        ``normal``: mean, standard deviation (> 0); ``lognormal``: median (> 0) and the
        standard deviation of its natural log (> 0, dimensionless).
    values : tuple of float
        ``grid``: the values to take.
    points : int or None
        ``uniform`` in a grid design: the number (>= 2) of evenly spaced values low..high.
    """

    name: str
    distribution: str
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    std: float | None = None
    median: float | None = None
    sigma: float | None = None
    values: tuple[float, ...] = ()
    points: int | None = None

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """The inverse CDF.

        Parameters
        ----------
        u : numpy.ndarray
            Probabilities in (0, 1); 0 and 1 are nudged inside so the result stays finite.

        Returns
        -------
        numpy.ndarray
            Values in the input's unit. Truncated normals/lognormals map ``u`` onto
            ``[F(low), F(high)]``, so all lie in ``[low, high]``; grid: ``values[floor(u*len)]``.
        """
        u = np.clip(np.asarray(u, dtype=float), _U_LO, _U_HI)
        if self.distribution == "uniform":
            return self.low + u * (self.high - self.low)
        if self.distribution == "grid":
            index = np.minimum((u * len(self.values)).astype(np.intp), len(self.values) - 1)
            return np.asarray(self.values, dtype=float)[index]
        mu, s, pa, pb, mirrored = _window(self)
        z = norm.ppf(pa + u * (pb - pa))
        x = mu + s * (-z if mirrored else z)
        if self.distribution == "lognormal":
            x = np.exp(x)
        # rounding in ppf/exp may step just outside the truncation interval
        return np.clip(x, -np.inf if self.low is None else self.low,
                       np.inf if self.high is None else self.high)

    def as_dict(self) -> dict:
        """The ``[variables.NAME]`` table (without the name); round-trips via parse_variables."""
        required, optional = _KEYS[self.distribution]
        table: dict[str, Any] = {"distribution": self.distribution}
        for key in required + optional:
            value = getattr(self, key)
            if value is not None:
                table[key] = list(value) if key == "values" else value
        return table


@dataclass(frozen=True)
class Design:
    """How a sweep samples its variables.

    Parameters
    ----------
    kind : str
        One of :data:`DESIGNS`.
    samples : int or None
        The number of points of a sobol or monte-carlo design; ``None`` for a grid.
    seed : int
        The random seed (>= 0) of the Sobol scrambling or the Monte-Carlo generator.
    """

    kind: str
    samples: int | None
    seed: int

    def as_dict(self) -> dict:
        """The ``[design]`` table; ``seed`` lives at the sweep's top level, not in it."""
        return {"kind": self.kind} | ({} if self.samples is None else {"samples": self.samples})


def _number(where: str, value: Any, bound: Bound = _ANY) -> float:
    """``value`` as a finite float in ``bound``; bools and strings are not numbers."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputError(f"{where} = {_show(value)}: not a number; allowed range "
                         f"{bound.describe()}")
    try:
        number = as_number(where, value)
    except OverflowError:  # an int beyond float range: let check_in report it as infinite
        number = math.inf if value > 0 else -math.inf
    check_in(where, number, bound)
    return number


def _integer(where: str, value: Any, lo: int, hi: int) -> int:
    """``value`` as an int in ``[lo, hi]`` (exact bounds: ``:g`` would round a 19-digit seed)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not lo <= value <= hi:
        raise InputError(f"{where} = {_show(value)}: allowed range integers in [{lo}, {hi}]")
    return int(value)


def _choice(where: str, table: Any, key: str, allowed: tuple[str, ...]) -> str:
    """``table[key]`` if it is one of ``allowed``, else InputError naming ``{where}.{key}``."""
    given = isinstance(table, Mapping) and key in table
    if not given or table[key] not in allowed:
        got = f" = {_show(table[key])}" if given else ": missing"
        raise InputError(f"{where}.{key}{got}; allowed {' | '.join(map(repr, allowed))}")
    return table[key]


def _window(v: Variable) -> tuple[float, float, float, float, bool]:
    """(mu, s) of the normal under ``v`` (of ln x), its window [pa, pb] on [low, high], mirrored?"""
    log = v.distribution == "lognormal"
    mu, s = (math.log(v.median), v.sigma) if log else (v.mean, v.std)
    a = -math.inf if v.low is None else ((math.log(v.low) if log else v.low) - mu) / s
    b = math.inf if v.high is None else ((math.log(v.high) if log else v.high) - mu) / s
    # far in the upper tail cdf rounds to 1 and the window collapses: an interval wholly above
    # the mean is measured on the mirror image -x, through the survival function
    if a > 0:
        return mu, s, float(norm.sf(b)), float(norm.sf(a)), True
    return mu, s, float(norm.cdf(a)), float(norm.cdf(b)), False


def _parse_variable(name: Any, spec: Any, where: str) -> Variable:
    """One ``[variables.NAME]`` table, every value checked."""
    kind = _choice(where, spec, "distribution", DISTRIBUTIONS)
    required, optional = _KEYS[kind]
    for key in spec:
        if key != "distribution" and key not in required + optional:
            raise InputError(f"{where}.{key}: unknown key for distribution '{kind}'; allowed keys "
                             f"{', '.join(required + optional)}")
    for key in required:
        if key not in spec:
            raise InputError(f"{where}.{key}: missing; distribution '{kind}' needs "
                             f"{', '.join(required)}")
    fields: dict[str, Any] = {}
    if kind == "grid":
        values = spec["values"]
        if not isinstance(values, (list, tuple)) or not values:
            raise InputError(f"{where}.values = {_show(values)}: allowed a list of >= 1 numbers")
        fields["values"] = tuple(_number(f"{where}.values[{i}]", v) for i, v in enumerate(values))
    else:
        # lognormal truncation bounds are values of x > 0, so they must be positive too
        bound = POSITIVE if kind == "lognormal" else _ANY
        low = fields["low"] = _number(f"{where}.low", spec["low"], bound) if "low" in spec else None
        if "high" in spec:
            above = bound if low is None else Bound(low, None, lo_open=True)  # high > low
            fields["high"] = _number(f"{where}.high", spec["high"], above)
        if kind == "uniform" and "points" in spec:
            fields["points"] = _integer(f"{where}.points", spec["points"], 2, _MAX_POINTS)
        for key in required if kind != "uniform" else ():  # mean | std | median | sigma
            fields[key] = _number(f"{where}.{key}", spec[key], _ANY if key == "mean" else POSITIVE)
    variable = Variable(name, kind, **fields)
    if kind in ("normal", "lognormal") and (variable.low, variable.high) != (None, None):
        pa, pb = _window(variable)[2:4]
        if not pb - pa > 0:
            key = "low" if variable.high is None else "high"
            window = Bound(variable.low, variable.high).describe()
            raise InputError(f"{where}.{key} = {getattr(variable, key):g}: truncation to {window} "
                             "has zero probability; allowed range an interval the distribution "
                             "reaches (within ~37 std)")
    return variable


def parse_variables(table: Mapping[str, Any],
                    where: str = "sweep.variables") -> tuple[Variable, ...]:
    """The variables of a sweep's ``[variables.NAME]`` tables.

    Parameters
    ----------
    table : Mapping
        ``{NAME: {"distribution": ..., KEY: value}}``, e.g. the parsed TOML ``variables`` table.
    where : str
        The table's field path, prefixed to error messages.

    Returns
    -------
    tuple of Variable
        In declaration order.

    Raises
    ------
    InputError
        One line naming ``{where}.NAME.KEY`` and its allowed range, on any bad value.
    """
    if not isinstance(table, Mapping) or not table:
        raise InputError(f"{where} = {_show(table)}: no variables; allowed at least one "
                         "[variables.NAME] table")
    return tuple(_parse_variable(name, spec, f"{where}.{name}") for name, spec in table.items())


def _grid_values(variable: Variable, where: str) -> tuple[float, ...]:
    """The values a grid design gives ``variable``, or InputError if it has none."""
    if variable.distribution == "grid":
        return tuple(map(float, variable.values))
    if variable.distribution == "uniform" and variable.points is not None:
        return tuple(float(x) for x in np.linspace(variable.low, variable.high, variable.points))
    if variable.distribution == "uniform":
        raise InputError(f"{where}.points: missing; a grid design needs points (integers in "
                         f"[2, {_MAX_POINTS}]) for a uniform variable")
    raise InputError(f"{where}.distribution = '{variable.distribution}': not allowed in a grid "
                     "design; allowed 'grid', or 'uniform' with points")


def parse_design(table: Mapping[str, Any], seed: Any, variables: tuple[Variable, ...],
                 where: str = "sweep.design") -> Design:
    """The design of a sweep's ``[design]`` table and top-level ``seed``.

    Parameters
    ----------
    table : Mapping
        ``{"kind": ..., "samples": n}``; ``samples`` only (and always) for sobol, monte-carlo.
    seed : int
        The random seed, an integer in [0, 2**63 - 1].
    variables : tuple of Variable
        Checked against the kind: a grid needs grid values for each (``grid``, or ``uniform``
        with ``points``), and ``points`` belongs to a grid only.
    where : str
        The table's field path; the seed and variables are its siblings (``sweep.seed``).

    Returns
    -------
    Design

    Raises
    ------
    InputError
        One line naming the field and its allowed range, on any bad value.
    """
    parent = where.rpartition(".")[0]
    seed = _integer(f"{parent}.seed" if parent else "seed", seed, 0, _MAX_SEED)
    vwhere = f"{parent}.variables" if parent else "variables"
    kind = _choice(where, table, "kind", DESIGNS)
    for key in table:
        if key not in ("kind", "samples"):
            raise InputError(f"{where}.{key}: unknown key; allowed keys kind, samples")
    if not variables:
        raise InputError(f"{vwhere}: no variables; allowed at least one")
    if kind == "grid":
        if "samples" in table:
            raise InputError(f"{where}.samples: not allowed for kind = 'grid' (the values set its "
                             "size); allowed for 'sobol', 'monte-carlo'")
        size = math.prod(len(_grid_values(v, f"{vwhere}.{v.name}")) for v in variables)
        if size > _MAX_POINTS:
            raise InputError(f"{where}.kind = 'grid': {size} points; allowed range "
                             f"[1, {_MAX_POINTS}]")
        return Design(kind, None, seed)
    if "samples" not in table:
        raise InputError(f"{where}.samples: missing; kind = '{kind}' needs samples (integers in "
                         f"[1, {_MAX_POINTS}])")
    samples = _integer(f"{where}.samples", table["samples"], 1, _MAX_POINTS)
    for v in variables:
        if v.points is not None:
            raise InputError(f"{vwhere}.{v.name}.points = {v.points}: allowed only in a grid "
                             f"design, not kind = '{kind}'")
    return Design(kind, samples, seed)


def design_points(variables: tuple[Variable, ...], design: Design) -> list[dict[str, float]]:
    """The input points of a design.

    A grid is the Cartesian product in declaration order, the last variable varying fastest.
    Sobol takes the first ``samples`` points of ``random_base2(ceil(log2 samples))`` of a
    scrambled Sobol engine (any n; a larger n extends a smaller one); monte-carlo takes
    ``default_rng(seed).random((samples, d))``. Both map each coordinate through ``ppf``.

    Parameters
    ----------
    variables : tuple of Variable
        The varied inputs, as from :func:`parse_variables`.
    design : Design
        As from :func:`parse_design`.

    Returns
    -------
    list of dict
        One ``{name: value}`` (Python floats, input units) per run, in run order.
    """
    names = [v.name for v in variables]
    if design.kind == "grid":
        axes = [_grid_values(v, f"sweep.variables.{v.name}") for v in variables]
        return [dict(zip(names, point)) for point in itertools.product(*axes)]
    if design.kind == "sobol":
        m = (design.samples - 1).bit_length()  # exact ceil(log2 n), no float rounding
        sobol = qmc.Sobol(len(variables), scramble=True, seed=design.seed)
        u = sobol.random_base2(m)[: design.samples]
    else:
        u = np.random.default_rng(design.seed).random((design.samples, len(variables)))
    columns = [v.ppf(u[:, j]).tolist() for j, v in enumerate(variables)]  # tolist: Python floats
    return [dict(zip(names, row)) for row in zip(*columns)]
