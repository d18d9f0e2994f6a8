"""Numeric inputs of the generated functions: parameter vector, initial state, sample inputs."""

from __future__ import annotations

import math
from collections.abc import Mapping
from functools import cache, lru_cache

import numpy as np
import sympy as sp

from ..parameters import BenchParameters, Parameters, SimulationSettings
from ..symbolic import symbols as S
from ..symbolic.impedance import desired_pressures_unclamped
from ..symbolic.layout import Layout
from .scenarios import Scenario

_DEFINITIONS = {**S.DERIVED_DEFINITIONS, **S.PREPARATION_DEFINITIONS}
#: Per-chamber values of the named parameter values (``b_hat = "b_min"``).
_NAMED = {"b_min": ("b_min1", "b_min2")}


@cache
def _derived_evaluator():
    prim = list(S.PRIMITIVE.values())
    return sp.lambdify(prim, list(_DEFINITIONS.values()), modules="math")


def derived_constants(parameters: Parameters) -> dict[str, float]:
    """Derived constants (areas, flow constants ...) and b_min1, b_min2 for ``parameters``."""
    vals = _derived_evaluator()(*(getattr(parameters, n) for n in S.PRIMITIVE_NAMES))
    return {s.name: float(v) for s, v in zip(_DEFINITIONS, vals)}


def slot_values(layout: Layout, gains: Mapping[str, float | str],
                derived: Mapping[str, float]) -> dict[str, float]:
    """Parameter-slot symbol name -> value for the component parameters ``gains``.

    A named value (``b_hat = "b_min"``) becomes the chamber's own value in each slot; a number
    goes to both slots of a per-chamber parameter.
    """
    out: dict[str, float] = {}
    for slot in layout.slots:
        value = gains[slot.parameter.name]
        if isinstance(value, str):
            out[slot.symbol.name] = derived[_NAMED[value][slot.chamber - 1]]
        else:
            out[slot.symbol.name] = float(value)
    return out


@cache
def _constant_evaluator(layout: Layout):
    defs = layout.constant_definitions()
    args = [s.symbol for s in layout.slots] + [S.T_s]
    return sp.lambdify(args, list(defs.values()), modules="math"), tuple(defs)


def run_constants(layout: Layout, slots: Mapping[str, float], sample_time: float
                  ) -> dict[str, float]:
    """The components' constants (e.g. discrete ESO gains) for this run."""
    if not layout.constants:
        return {}
    fn, names = _constant_evaluator(layout)
    vals = fn(*(slots[s.symbol.name] for s in layout.slots), sample_time)
    return {sym.name: float(v) for sym, v in zip(names, vals)}


@cache
def _bench_evaluator():
    from ..symbolic import bench as BN

    args = [*BN.B.values(), S.PRIMITIVE["temperature"], S.T_s]
    return sp.lambdify(args, list(BN.BENCH_DERIVED_DEFINITIONS.values()), modules="math")


def bench_constants(parameters: Parameters, bench: BenchParameters,
                    sample_time: float) -> dict[str, float]:
    """The bench's parameters and per-run constants (ISO flow coefficient, filter gains,
    dead-time taps and offsets) by symbol name (:data:`pneumodel.symbolic.bench.BENCH_VECTOR`)."""
    from ..symbolic import bench as BN

    raw = bench.as_dict()
    args = [raw[n] for n in BN.BENCH_NAMES] + [parameters.temperature, sample_time]
    values = {n: float(raw[n]) for n in BN.BENCH_NAMES}
    for sym, v in zip(BN.BENCH_DERIVED_DEFINITIONS, _bench_evaluator()(*args)):
        values[sym.name] = float(v)
    return values


def parameter_vector(
    layout: Layout, parameters: Parameters, gains: Mapping[str, float | str],
    settings: SimulationSettings, scenario: Scenario, bench: BenchParameters | None = None,
) -> np.ndarray:
    """The numeric vector in the order of ``layout.parameter_vector``.

    ``gains`` maps every parameter of the layout's controller and driver to its value;
    ``bench`` is required on the bench layout.
    """
    derived = derived_constants(parameters)
    values = {**parameters.as_dict(), **derived}
    if layout.bench:
        if bench is None:
            raise ValueError("the bench layout needs the preset's bench parameters")
        values.update(bench_constants(parameters, bench, settings.sample_time))
    values["sample_time"] = settings.sample_time
    values["wall_on"] = 1.0 if scenario.wall_on else 0.0
    slots = slot_values(layout, gains, derived)
    values.update(slots)
    values.update(run_constants(layout, slots, settings.sample_time))
    return np.array([values[s.name] for s in layout.parameter_vector], dtype=float)


@lru_cache(maxsize=256)
def zero_force_pressures(parameters: Parameters) -> tuple[float, float]:
    """Desired pressures for F_D = 0 [Pa]: the initial chamber pressures of every scenario."""
    # sympy's exact substitution (~10 ms) is kept, not a lambdified float formula, so the
    # initial states stay bit for bit what they were; repeated plants (batches, tuning,
    # sweeps) are answered from the cache.
    p1d, p2d = desired_pressures_unclamped(sp.Integer(0))
    subs = {**{S.PRIMITIVE[n]: v for n, v in parameters.as_dict().items()},
            **{S.DERIVED[n]: v for n, v in derived_constants(parameters).items()
               if n in S.DERIVED}}
    return float(p1d.subs(subs)), float(p2d.subs(subs))


def initial_state(layout: Layout, parameters: Parameters, scenario: Scenario,
                  bench: BenchParameters | None = None) -> np.ndarray:
    """Loop state at t = 0: piston at rest at x0, zero-force pressures, component states at
    their declared initial values (``"pressure"``: the chamber's initial pressure).

    On the bench: valves shut with no command pending, quadratures 0, the sensor filters at
    the initial readings (quantised position, pressures) and zero estimated velocity."""
    p = zero_force_pressures(parameters)
    comp = []
    for st, chamber, _ in layout.controller_states + layout.driver_states:
        if st.initial == "pressure":
            comp.append(p[chamber - 1] if chamber else p[0])
        else:
            comp.append(float(st.initial))
    for init in layout.plant_initial.values():
        if init == "position":
            q = bench.position_resolution
            comp.append(q * math.floor(scenario.x0 / q + 0.5))
        elif init in ("pressure1", "pressure2"):
            comp.append(p[int(init[-1]) - 1])
        else:
            comp.append(float(init))
    return np.array([scenario.x0, 0.0, p[0], p[1], *comp])


def sample_inputs(scenario: Scenario, t: np.ndarray) -> np.ndarray:
    """Per-sample inputs (x_d, v_d, a_d, leak1, leak2, f_ext) as a 6 x len(t) array."""
    return scenario.sample_inputs(t)


def sensor_noise(bench: BenchParameters, n_samples: int) -> np.ndarray:
    """Standard normal deviates of the two pressure sensors, 2 x n_samples, from
    ``bench.noise_seed`` (numpy's PCG64, one stream per sensor seeded (seed, sensor)): the
    same seed gives the same noise, so every controller of a comparison sees the same sensor
    noise, and a sensor's first samples do not depend on the length of the run."""
    return np.vstack([np.random.default_rng([bench.noise_seed, i]).standard_normal(n_samples)
                      for i in (1, 2)])
