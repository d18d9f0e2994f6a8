"""Numeric inputs of the generated functions: parameter vector, initial state, sample inputs."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import sympy as sp

from ..parameters import Gains, Parameters, SimulationSettings
from ..symbolic import symbols as S
from ..symbolic.controllers import eso_gains_discrete
from ..symbolic.impedance import desired_pressures_unclamped
from .scenarios import Scenario

_DEFINITIONS = {**S.DERIVED_DEFINITIONS, **S.PREPARATION_DEFINITIONS}


@cache
def _derived_evaluator():
    prim = list(S.PRIMITIVE.values())
    return sp.lambdify(prim, list(_DEFINITIONS.values()), modules="math")


def derived_constants(parameters: Parameters) -> dict[str, float]:
    """Derived constants (areas, flow constants ...) and b_min1, b_min2 for ``parameters``."""
    vals = _derived_evaluator()(*(getattr(parameters, n) for n in S.PRIMITIVE_NAMES))
    return {s.name: float(v) for s, v in zip(_DEFINITIONS, vals)}


def resolved_gains(gains: Gains, derived: dict[str, float]) -> dict[str, float]:
    """Gain symbol name -> value; ``b_hat = "b_min"`` becomes per-chamber b_min1, b_min2.

    Gains the controller does not use are NaN, so that an accidental use shows as a NaN run.
    """
    out = {name: float("nan") for name in S.GAINS}
    for name, value in gains.values:
        if name == "b_hat":
            if value == "b_min":
                out["b_hat1"], out["b_hat2"] = derived["b_min1"], derived["b_min2"]
            else:
                out["b_hat1"] = out["b_hat2"] = float(value)
        else:
            out[name] = float(value)
    return out


@cache
def _eso_gain_evaluator():
    w, t = sp.symbols("w t", positive=True)
    return sp.lambdify((w, t), list(eso_gains_discrete(w, t)), modules="math")


def run_constants(omega_o: float, sample_time: float) -> dict[str, float]:
    """Discrete ESO gains for this run (NaN when the controller has no ESO)."""
    if not math.isfinite(omega_o):
        return {"eso_l1": float("nan"), "eso_l2": float("nan")}
    l1, l2 = _eso_gain_evaluator()(omega_o, sample_time)
    return {"eso_l1": float(l1), "eso_l2": float(l2)}


def parameter_vector(
    parameters: Parameters, gains: Gains, settings: SimulationSettings, scenario: Scenario
) -> np.ndarray:
    """The numeric vector in the order of :data:`pneumodel.symbolic.symbols.PARAMETER_VECTOR`."""
    derived = derived_constants(parameters)
    values = {**parameters.as_dict(), **derived, **resolved_gains(gains, derived)}
    values["sample_time"] = settings.sample_time
    values["wall_on"] = 1.0 if scenario.wall else 0.0
    values.update(run_constants(values["omega_o"], settings.sample_time))
    return np.array([values[s.name] for s in S.PARAMETER_VECTOR], dtype=float)


def zero_force_pressures(parameters: Parameters) -> tuple[float, float]:
    """Desired pressures for F_D = 0 [Pa]: the initial chamber pressures of every scenario."""
    p1d, p2d = desired_pressures_unclamped(sp.Integer(0))
    subs = {**{S.PRIMITIVE[n]: v for n, v in parameters.as_dict().items()},
            **{S.DERIVED[n]: v for n, v in derived_constants(parameters).items()
               if n in S.DERIVED}}
    return float(p1d.subs(subs)), float(p2d.subs(subs))


def initial_state(parameters: Parameters, scenario: Scenario) -> np.ndarray:
    """(x, v, p1, p2, z1_1, z2_1, z1_2, z2_2, u_eso_1, u_eso_2) at t = 0."""
    p1, p2 = zero_force_pressures(parameters)
    return np.array([scenario.x0, 0.0, p1, p2, p1, 0.0, p2, 0.0, 0.0, 0.0])


def sample_inputs(scenario: Scenario, t: np.ndarray) -> np.ndarray:
    """Per-sample inputs (x_d, v_d, a_d, leak1, leak2) as a 5 x len(t) array."""
    w = np.zeros((5, t.size))
    w[0] = scenario.reference(t)
    w[3] = scenario.leak(t)
    return w
