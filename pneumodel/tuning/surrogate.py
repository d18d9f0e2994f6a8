"""Smoothed surrogate of the closed loop for gradient-based gain tuning.

Through valves that follow the sign of u the sampled closed loop is piecewise constant in the
gains: its gradient is exactly zero. The surrogate is generated from the same symbolic source
(:func:`pneumodel.symbolic.closed_loop.controller_sample` with ``flavour="smooth"``: every law
of the controller and the valve driver written with the smoothed operations of
:class:`pneumodel.components.ops.Ops`; the same plant, RK4 substeps and end stops) with three
smoothed cost integrands
(:func:`pneumodel.symbolic.controllers.smooth_abs`):

* tracking: sum over samples of smooth_abs(x - x_d, error_width) T_s  ->  IAE [m s];
* switching: total variation of the valve openings, sum of smooth_abs(m_k - m_{k-1}, tv_width)
  over both chambers, divided by 2 x duration -> switches per second (for relay openings in
  {-1, 0, 1} every valve opening and closing adds 1, so TV = 2 x on-switches);
* effort: sum of (smooth_abs(u1) + smooth_abs(u2)) T_s -> control effort [kg].

As all widths go to 0 the surrogate's trajectory and metrics tend to the exact model's.
Gradients with respect to the decision variables z = log(gains) are exact forward
sensitivities: the state carries S = dX/dz, propagated by S' = F_X S + F_z through the same
compiled chunked loop (``mapaccum`` -> C), so no trajectory is stored.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from functools import cache

import casadi as ca
import numpy as np
import sympy as sp

from ..codegen import c_loop
from ..codegen.compile import NativeCaller, build
from ..codegen.functions import (
    HELD_INPUTS,
    N_INPUT,
    CasadiSymbols,
    ModelOptions,
    integrate_sample,
    model_fingerprint,
)
from ..codegen.sympy_to_casadi import program_to_casadi, to_casadi
from ..components.registry import DEFAULT_DRIVER
from ..parameters import InputError, Preset, gain_specs, load_preset
from ..simulation.inputs import initial_state, parameter_vector, sample_inputs
from ..simulation.scenarios import Scenario, get_scenario
from ..symbolic import symbols as S
from ..symbolic.closed_loop import controller_sample
from ..symbolic.controllers import smooth_abs
from ..symbolic.plant import plant_rhs
from ..symbolic.program import Program

#: Widths of the smoothed model (:data:`pneumodel.symbolic.symbols.SURROGATE_WIDTHS`).
N_WIDTHS = len(S.SURROGATE_WIDTHS)


@dataclass(frozen=True)
class SurrogateSpec:
    """Structure of a surrogate: controller, decision variables (log scale), model options."""

    controller: str
    variables: tuple[str, ...]
    eso_input: str = "commanded"
    impedance_form: str = "printed"
    substeps: int = 2
    driver: str = DEFAULT_DRIVER
    pressure_split: str = "independent"

    def __post_init__(self) -> None:
        allowed = gain_specs(self.controller, self.driver)
        for v in self.variables:
            if v not in allowed:
                raise InputError(f"variables.{v}: not a gain of {self.controller}; allowed: "
                                 f"{', '.join(allowed)}")

    def model_options(self) -> ModelOptions:
        """The exact model's options this surrogate smooths."""
        return ModelOptions(self.controller, self.eso_input, self.impedance_form, self.substeps,
                            self.driver, self.pressure_split)

    @property
    def layout(self):
        return self.model_options().layout

    @property
    def n_state(self) -> int:
        """Surrogate state: loop state, previous valve openings (2), and the accumulated
        tracking, total-variation and effort integrals (3)."""
        return self.layout.n_state + 5

    def tag(self) -> str:
        return f"surrogate-{self.model_options().tag()}-{'-'.join(self.variables)}"


def _parameters_of(p_fixed: ca.SX, z: ca.SX, spec: SurrogateSpec) -> ca.SX:
    """The parameter vector with the decision variables exp(z) in place; the components'
    constants (e.g. discrete ESO gains) are recomputed from them."""
    layout = spec.layout
    vec = layout.parameter_vector
    entries = [p_fixed[j] for j in range(layout.n_param)]
    for i, name in enumerate(spec.variables):
        for slot in layout.slots:
            if slot.parameter.name == name:
                entries[vec.index(slot.symbol)] = ca.exp(z[i])
    mapping = {sym: entries[j] for j, sym in enumerate(vec)}
    for sym, definition in layout.constant_definitions().items():
        entries[vec.index(sym)] = to_casadi([definition], mapping)[0]
    return ca.vertcat(*entries)


def _step_expressions(spec: SurrogateSpec, Xs: ca.SX, w: ca.SX, p: ca.SX, q: ca.SX) -> ca.SX:
    """One surrogate sample as SX: controller (smoothed laws), costs, RK4 substeps."""
    layout = spec.layout
    z = CasadiSymbols(layout)
    mapping = dict(z.mapping)
    for k, sym in enumerate(S.SURROGATE_WIDTHS):
        mapping[sym] = q[k]
    # The controller sample and the costs are written in sympy (the one symbolic source).
    m_prev = sp.symbols("m1_prev m2_prev", real=True)
    e = controller_sample(layout, spec.eso_input, spec.impedance_form, flavour="smooth",
                          pressure_split=spec.pressure_split)
    prog = e.program
    tracking = prog.let("cost_tracking", smooth_abs(S.x - S.x_d, S.error_width) * S.T_s)
    variation = prog.let("cost_variation", smooth_abs(e.mode1 - m_prev[0], S.tv_width)
                         + smooth_abs(e.mode2 - m_prev[1], S.tv_width))
    effort = prog.let("cost_effort", (smooth_abs(e.u1, S.effort_width)
                                      + smooth_abs(e.u2, S.effort_width)) * S.T_s)
    nx, nc = layout.n_state, len(layout.component_state)
    mapping.update({sym: Xs[nx + k] for k, sym in enumerate(m_prev)})
    s, c = Xs[0:4], Xs[4:nx]
    mapping.update({sym: s[i] for i, sym in enumerate(S.PLANT_STATE)})
    mapping.update({sym: c[i] for i, sym in enumerate(layout.component_state)})
    mapping.update({sym: w[i] for i, sym in enumerate(S.SAMPLE_INPUT)})
    mapping.update({sym: p[i] for i, sym in enumerate(layout.parameter_vector)})
    out = program_to_casadi(prog, [*e.component_state, e.mode1, e.mode2, tracking, variation,
                                   effort], mapping)
    c_next = ca.vertcat(*out[:nc]) if nc else ca.SX(0, 1)
    modes = ca.vertcat(*out[nc:nc + 2])
    t_s = p[layout.parameter_vector.index(S.T_s)]
    s_next = integrate_sample(s, modes, w[HELD_INPUTS], p, t_s, spec.substeps, smooth=True)
    costs = Xs[nx + 2:nx + 5] + ca.vertcat(*out[nc + 2:nc + 5])
    return ca.vertcat(s_next, c_next, modes, costs)


@cache
def surrogate_fingerprint(spec: SurrogateSpec) -> str:
    """Hash of what the surrogate's code is made of (cache key of its library): the exact
    model's hash, the spec, and the surrogate's own symbolic parts (the smoothed controller
    sample and the plant without the closed-valve branch)."""
    import hashlib

    e = controller_sample(spec.layout, spec.eso_input, spec.impedance_form, flavour="smooth",
                          pressure_split=spec.pressure_split)
    plant = Program()
    rhs = plant_rhs(*S.PLANT_STATE, S.mode1, S.mode2, S.leak1, S.leak2, plant, S.f_ext,
                    closed_branch=False)
    parts = [model_fingerprint(spec.model_options()), spec.tag(), *e.program.to_strings(),
             *(sp.srepr(o) for o in e.outputs()), *plant.to_strings(),
             *(sp.srepr(r) for r in rhs)]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


@cache
def sensitivity_step(spec: SurrogateSpec) -> ca.Function:
    """One surrogate sample with forward sensitivities, SX:
    ``(Y[NS (1 + nz)], w[6], p_fixed[NP], z[nz], q[5]) -> Y_next``."""
    nz, ns, n_param = len(spec.variables), spec.n_state, spec.layout.n_param
    Xs = ca.SX.sym("Xs", ns)
    Sm = ca.SX.sym("S", ns, nz)
    w, p_fixed = ca.SX.sym("w", N_INPUT), ca.SX.sym("p", n_param)
    zs, q = ca.SX.sym("z", nz), ca.SX.sym("q", N_WIDTHS)
    nxt = _step_expressions(spec, Xs, w, _parameters_of(p_fixed, zs, spec), q)
    seeds = ca.vertcat(Sm, ca.SX.eye(nz))
    s_next = ca.jtimes(nxt, ca.vertcat(Xs, zs), seeds)  # forward mode: nz directions
    Y = ca.vertcat(Xs, ca.vec(Sm))
    return ca.Function("surrogate_step", [Y, w, p_fixed, zs, q],
                       [ca.cse(ca.vertcat(nxt, ca.vec(s_next)))])


@cache
def sensitivity_chunk(spec: SurrogateSpec, n: int) -> ca.Function:
    """``n`` surrogate samples with forward sensitivities to the decision variables.

    ``chunk(Y0[NS (1 + nz)], W[6 x n], p_fixed[NP], z[nz], q[5]) -> Y_end``, with
    Y = (Xs, vec(dXs/dz)) and NS = ``spec.n_state``.
    """
    nz, n_param = len(spec.variables), spec.layout.n_param
    step = sensitivity_step(spec)
    Y = ca.SX.sym("Y", step.size1_in(0))
    acc = step.mapaccum("surrogate_acc", n, [0], [0])
    Y0, Wm = ca.MX.sym("Y0", Y.shape[0]), ca.MX.sym("W", N_INPUT, n)
    pm, zm, qm = ca.MX.sym("p", n_param), ca.MX.sym("z", nz), ca.MX.sym("q", N_WIDTHS)
    Ys = acc(Y0, Wm, ca.repmat(pm, 1, n), ca.repmat(zm, 1, n), ca.repmat(qm, 1, n))
    name = f"pneumodel_{spec.tag().replace('-', '_')}_{n}"
    return ca.Function(name, [Y0, Wm, pm, zm, qm], [Ys[:, -1]], ["Y0", "W", "p", "z", "q"],
                       ["Y_end"])


@dataclass(frozen=True)
class SurrogateMetrics:
    """Surrogate metrics of one scenario and their gradients with respect to z = log(gains)."""

    iae_position_m_s: float
    switches_per_second: float
    control_effort: float
    gradient: dict[str, np.ndarray]  # metric name -> d metric / dz


class Surrogate:
    """Evaluate the surrogate metrics and their exact gradients for one controller.

    Parameters
    ----------
    spec : structure (controller, decision variables, model options).
    scenarios : scenario names, files or Scenarios, or (scenario, parameter overrides) pairs
        (the plants of a robust job); ``horizon`` [s] truncates them.
    preset : base configuration (default: thesis); ``fixed`` gains override its gains.
    chunk : samples per compiled call.
    """

    def __init__(self, spec: SurrogateSpec, scenarios: tuple,
                 horizon: float | None = None, preset: Preset | None = None,
                 fixed: dict | None = None, sample_time: float | None = None,
                 chunk: int = 2000) -> None:
        self.spec = spec
        base = preset or load_preset()
        settings = {"substeps": spec.substeps, "eso_input": spec.eso_input,
                    "impedance_form": spec.impedance_form, "driver": spec.driver,
                    "pressure_split": spec.pressure_split}
        if sample_time is not None:
            settings["sample_time"] = sample_time
        self.scenarios: list[Scenario] = []
        self._inputs = []
        layout = spec.layout
        for entry in scenarios:
            name, plant = entry if isinstance(entry, tuple) else (entry, {})
            sc = get_scenario(name)
            if horizon is not None:
                sc = replace(sc, duration=min(horizon, sc.duration))
            cfg = base.with_overrides(spec.controller, {**sc.plant_overrides(), **plant}, fixed,
                                      settings)
            p = parameter_vector(layout, cfg.parameters, cfg.gains[spec.controller].as_dict(),
                                 cfg.simulation, sc)
            self.scenarios.append(sc)
            self._inputs.append((cfg, p, initial_state(layout, cfg.parameters, sc)))
        self.chunk = chunk
        fn = sensitivity_chunk(spec, chunk)
        # The same SX step printed with its constant expressions hoisted out of the sample
        # loop: the same numbers bit for bit (tested), 0.82 s against 1.83 s for casadi's C
        # per ADRC free-run rollout (measured for issue #11).
        built = build(fn, surrogate_fingerprint(spec), source=c_loop.generated(
            lambda: c_loop.accumulate_source(sensitivity_step(spec), chunk, fn.name())))
        # One caller per scenario: a NativeCaller owns its work buffers, so the scenarios can
        # run in threads at once (ctypes releases the GIL for the duration of the C call).
        self._callers = [
            NativeCaller(built.function, built.path) if built.path else
            (lambda *a, f=built.function: [np.asarray(o) for o in f(*a)])
            for _ in self.scenarios]
        self.backend = built.origin
        # One thread per scenario (up to twice the cores): three equal rollouts on two cores
        # finish in 1.5 rollout times, not the 2 of a two-thread pool.
        self.threads = max(1, min(len(self.scenarios), 2 * (os.cpu_count() or 1))) \
            if built.path else 1

    def evaluate(self, z: np.ndarray, widths: tuple[float, ...],
                 horizon: float | None = None) -> list[SurrogateMetrics]:
        """Surrogate metrics and gradients per scenario at decision vector ``z`` (log gains).

        ``widths`` = (valve [kg/s], error [m], total variation [-], effort [kg/s], law [-]).
        ``horizon`` [s] (optional) cuts every scenario shorter than its (job) duration: the
        metrics are then those of the first ``horizon`` seconds (rates per second of it).
        """
        z = np.asarray(z, dtype=float)
        q = np.asarray(widths, dtype=float)
        jobs = range(len(self.scenarios))
        if self.threads == 1:
            return [self._rollout(i, z, q, horizon) for i in jobs]
        # Scenarios are independent rollouts: the result does not depend on the threads.
        with ThreadPoolExecutor(max_workers=self.threads) as pool:
            return list(pool.map(lambda i: self._rollout(i, z, q, horizon), jobs))

    def _rollout(self, i: int, z: np.ndarray, q: np.ndarray,
                 horizon: float | None = None) -> SurrogateMetrics:
        """Surrogate metrics and gradients of scenario ``i`` (its own compiled caller)."""
        nz, ns, nx = len(self.spec.variables), self.spec.n_state, self.spec.layout.n_state
        sc, (cfg, p, x0), fn = self.scenarios[i], self._inputs[i], self._callers[i]
        ts = cfg.simulation.sample_time
        duration = sc.duration if horizon is None else min(horizon, sc.duration)
        n = max(1, int(round(duration / ts)))
        Y = np.concatenate([x0, np.zeros(2), np.zeros(3), np.zeros(ns * nz)])
        for k0 in range(0, n, self.chunk):
            t = (k0 + np.arange(self.chunk)) * ts
            W = sample_inputs(sc, t)
            if n - k0 < self.chunk:  # hold the tail: padded samples add nothing
                Y = self._tail(Y, W, p, z, q, n - k0)
                break
            (Y,) = [np.asarray(v).ravel().copy() for v in fn(Y, W, p, z, q)]
            if not np.all(np.isfinite(Y)):
                t_end = (k0 + self.chunk) * ts
                raise FloatingPointError(f"surrogate diverged before t = {t_end:g} s")
        duration = n * ts
        Sz = Y[ns:].reshape(nz, ns).T  # column-major vec -> ns x nz
        k = nx + 2  # the three accumulated costs follow the state and the valve openings
        grad = {"iae_position_m_s": Sz[k], "switches_per_second": Sz[k + 1] / (2 * duration),
                "control_effort": Sz[k + 2]}
        return SurrogateMetrics(Y[k], Y[k + 1] / (2 * duration), Y[k + 2],
                                {key: v.copy() for key, v in grad.items()})

    def _tail(self, Y, W, p, z, q, n_left):
        """Run the last, partial chunk sample by sample through the VM step (rarely large)."""
        fn = sensitivity_chunk(self.spec, 1)
        for k in range(n_left):
            Y = np.asarray(fn(Y, W[:, k], p, z, q)).ravel()
        return Y
