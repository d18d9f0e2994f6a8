"""casadi functions of the sampled-data closed loop on the realistic valve bench.

Per sample t_k (:mod:`pneumodel.symbolic.bench` for the equations):

1. the sensors read the true state (position quantised, pressures with seeded noise,
   quantised and filtered; velocity from the filtered difference);
2. the controller (per chamber) and the valve driver run on these measurements
   (:func:`pneumodel.symbolic.closed_loop.controller_sample`);
3. the valve commands enter the dead-time buffer; the opening profile a_j(t) of each valve
   over the sample follows exactly from the delayed edges and the stroke times;
4. the continuous state (x, v, p1, p2, m_supply, m_effort) is integrated over T_s with
   ``substeps`` steps of the chosen integrator, which evaluates the openings at each stage's
   time, each step followed by the end-stop projection.

The step function has the same signature as the thesis loop's
(:func:`pneumodel.codegen.functions.step_function`): ``(X, w, p) -> (X_next, rec)``, with the
bench's states after the components' in X, the two noise deviates after the scenario inputs
in w, and the rows of :attr:`Layout.bench_record_rows` at the end of rec.
"""

from __future__ import annotations

import inspect
import sys
from functools import cache

import casadi as ca
import sympy as sp

from ..symbolic import bench as BN
from ..symbolic import symbols as S
from ..symbolic.closed_loop import controller_sample
from ..symbolic.plant import end_stop_projection
from ..symbolic.program import Program
from .integrators import CLOSED_FORMS, SERIES_RADIUS, SERIES_TERMS, etdrk4_step, rk4_step
from .sympy_to_casadi import program_to_casadi, to_casadi

__all__ = ["bench_step_function", "bench_rhs_function", "bench_fingerprint_parts",
           "N_CONTINUOUS", "N_PROFILE", "STIFF_ROWS"]

#: Continuous state of the bench integrator: x, v, p1, p2, m_supply, m_effort.
N_CONTINUOUS = 6
#: Opening profile of one sample: per valve (a0, r0, a1, r1, a2, r2).
N_PROFILE = 24
#: Rows integrated exponentially by ``etdrk4``: velocity (friction) and the two pressures.
STIFF_ROWS = (1, 2, 3)
_t = sp.Symbol("t_in_sample", real=True)
_PROFILE_SYMBOLS = tuple(sp.Symbol(f"profile_{j}_{k}", real=True)
                         for j in range(1, 5) for k in range(6))


def _bench_rhs_program():
    prog = Program()
    openings = [prog.let(f"a{j}_t", BN.opening_at(_t, *_PROFILE_SYMBOLS[6 * (j - 1):6 * j]))
                for j in range(1, 5)]
    rhs = BN.bench_rhs(BN.CONTINUOUS_STATE, openings, S.leak1, S.leak2, S.f_ext, prog)
    return prog, rhs


def _plant_mapping(pp) -> dict:
    vector = S.PLANT_VECTOR + BN.BENCH_VECTOR
    return {sym: pp[i] for i, sym in enumerate(vector)}


@cache
def bench_rhs_function() -> ca.Function:
    """``(t, y[6], profile[24], inp[3], pp[N]) -> dy[6]``: the bench plant's derivative at
    time t after the sample start, with N = len(PLANT_VECTOR + BENCH_VECTOR)."""
    n_pp = len(S.PLANT_VECTOR) + len(BN.BENCH_VECTOR)
    t, y = ca.SX.sym("t"), ca.SX.sym("y", N_CONTINUOUS)
    prof, inp, pp = ca.SX.sym("profile", N_PROFILE), ca.SX.sym("inp", 3), ca.SX.sym("pp", n_pp)
    mapping = _plant_mapping(pp)
    mapping.update({sym: y[i] for i, sym in enumerate(BN.CONTINUOUS_STATE)})
    mapping.update({sym: prof[i] for i, sym in enumerate(_PROFILE_SYMBOLS)})
    mapping.update({_t: t, S.leak1: inp[0], S.leak2: inp[1], S.f_ext: inp[2]})
    prog, rhs = _bench_rhs_program()
    out = ca.vertcat(*program_to_casadi(prog, rhs, mapping))
    return ca.Function("bench_rhs", [t, y, prof, inp, pp], [out],
                       ["t", "y", "profile", "inp", "pp"], ["dy"])


@cache
def _substep_function(integrator: str) -> ca.Function:
    """One plant step: ``(y, t0, profile, inp, pp, h) -> y`` with the end-stop projection."""
    f = bench_rhs_function()
    n_pp = f.size1_in(4)
    y, t0, h = ca.SX.sym("y", N_CONTINUOUS), ca.SX.sym("t0"), ca.SX.sym("h")
    prof, inp, pp = ca.SX.sym("profile", N_PROFILE), ca.SX.sym("inp", 3), ca.SX.sym("pp", n_pp)

    def rhs(t, yy):
        return f(t, yy, prof, inp, pp)

    if integrator == "rk4":
        y_next = rk4_step(rhs, t0, y, h)
    else:
        # Largest opening of each valve over the step: at its ends or at an event offset
        # inside it (the ramp is linear between them).
        opening = opening_function()
        most = []
        for j in range(4):
            pr = prof[6 * j:6 * j + 6]
            cands = [opening(t0, pr, pp), opening(t0 + h, pr, pp)]
            for k, tau in ((2, "tau_first"), (4, "tau_second")):
                tau_v = pp[_VECTOR_INDEX[tau]]
                inside = ca.logic_and(tau_v > t0, tau_v < t0 + h)
                cands.append(ca.if_else(inside, pr[k], 0))
            most.append(ca.mmax(ca.vertcat(*cands)))
        b1 = stiffness_bound_function(1)(y[0], y[1], most[0], most[1], pp)
        b2 = stiffness_bound_function(2)(y[0], y[1], most[2], most[3], pp)
        y_next = etdrk4_step(rhs, t0, y, h, STIFF_ROWS, {2: b1, 3: b2})
    mapping = {S.x: y_next[0], S.v: y_next[1]}
    mapping.update({sym: pp[i] for i, sym in enumerate(S.PLANT_VECTOR)})
    xs, vs = to_casadi(end_stop_projection(S.x, S.v), mapping)
    out = ca.vertcat(xs, vs, y_next[2:])
    return ca.Function(f"bench_{integrator}_substep", [y, t0, prof, inp, pp, h],
                       [ca.cse(out)], ["y", "t0", "profile", "inp", "pp", "h"], ["y_next"])


_VECTOR_INDEX = {s.name: i for i, s in enumerate(S.PLANT_VECTOR + BN.BENCH_VECTOR)}


@cache
def opening_function() -> ca.Function:
    """``(t, profile_j[6], pp) -> a_j(t)``: one valve's opening (pneumodel.symbolic.bench)."""
    n_pp = len(S.PLANT_VECTOR) + len(BN.BENCH_VECTOR)
    t, pr, pp = ca.SX.sym("t"), ca.SX.sym("profile", 6), ca.SX.sym("pp", n_pp)
    syms = _PROFILE_SYMBOLS[:6]
    mapping = _plant_mapping(pp)
    mapping.update({sym: pr[i] for i, sym in enumerate(syms)})
    mapping[_t] = t
    (a,) = to_casadi([BN.opening_at(_t, *syms)], mapping)
    return ca.Function("opening", [t, pr, pp], [a])


@cache
def stiffness_bound_function(chamber: int) -> ca.Function:
    """``(x, v, a_supply, a_exhaust, pp) -> bound`` [1/s]: the steepest pressure rate of
    chamber ``chamber`` (:func:`pneumodel.symbolic.bench.pressure_stiffness_bound`)."""
    n_pp = len(S.PLANT_VECTOR) + len(BN.BENCH_VECTOR)
    x, v, a_s, a_e = (ca.SX.sym(n) for n in ("x", "v", "a_supply", "a_exhaust"))
    pp = ca.SX.sym("pp", n_pp)
    syms = sp.symbols("a_sup a_exh", real=True)
    mapping = _plant_mapping(pp)
    mapping.update({S.x: x, S.v: v, syms[0]: a_s, syms[1]: a_e})
    (b,) = to_casadi([BN.pressure_stiffness_bound(S.x, S.v, *syms, chamber)], mapping)
    return ca.Function(f"stiffness_bound_{chamber}", [x, v, a_s, a_e, pp], [b])


def _integrate(y, prof, inp, pp, t_s, substeps: int, integrator: str):
    one = _substep_function(integrator)
    h = t_s / substeps
    if substeps <= 4:
        for k in range(substeps):
            y = one(y, k * h, prof, inp, pp, h)
        return y
    loop = one.mapaccum(f"bench_{integrator}_loop_{substeps}", substeps, [0], [0])
    rep = lambda v: ca.repmat(v, 1, substeps)  # noqa: E731
    starts = ca.DM(range(substeps)).T * h
    out = loop(y, starts, rep(prof), rep(inp), rep(pp), rep(h))
    return out[:, -1]


def _sample_program(options):
    """The symbolic sample: sensors, controller, driver, valves. Returns (program, pieces)."""
    layout = options.layout
    st = {s.name: s for s in layout.plant_states}
    prog = Program()
    x, v, p1, p2 = S.PLANT_STATE
    measured = BN.sensor_sample(prog, x, p1, p2, BN.noise1, BN.noise2, st["x_m_prev"],
                                st["v_est"], st["p1_f"], st["p2_f"])
    e = controller_sample(layout, options.eso_input, options.impedance_form,
                          pressure_split=options.pressure_split)
    commands = BN.valve_commands(e.mode1, e.mode2)
    valves = Program()
    buffers = [[st[f"cmd{j}_{i}"] for i in range(1, layout.taps + 1)] for j in range(1, 5)]
    openings = [st[f"a{j}"] for j in range(1, 5)]
    profiles, buffers_next, openings_next = BN.valve_sample(valves, commands, buffers, openings)
    return prog, measured, e, valves, profiles, buffers_next, openings_next


@cache
def bench_step_function(options) -> ca.Function:
    """One bench sample: ``(X, w, p) -> (X_next, rec)`` (see the module docstring)."""
    layout = options.layout
    nx, nc = layout.n_state, len(layout.component_state)
    X, w, p = ca.SX.sym("X", nx), ca.SX.sym("w", options.n_input), ca.SX.sym("p", layout.n_param)
    mapping = {sym: X[i] for i, sym in enumerate(S.PLANT_STATE + layout.component_state
                                                 + layout.plant_states)}
    mapping.update({sym: w[i] for i, sym in enumerate(layout.sample_input)})
    mapping.update({sym: p[i] for i, sym in enumerate(layout.parameter_vector)})
    sensors, measured, e, valves, profiles, buffers_next, openings_next = \
        _sample_program(options)
    m_values = program_to_casadi(sensors, list(measured), mapping)
    mapping.update(dict(zip(BN.MEASURED, m_values)))
    ctrl = program_to_casadi(e.program, e.outputs(), mapping)
    c_next, rec_ctrl = ctrl[:nc], ctrl[nc:]
    mapping.update({e.mode1: rec_ctrl[5], e.mode2: rec_ctrl[6]})
    flat_profiles = [q for prof in profiles for q in prof]
    flat_buffers = [q for buf in buffers_next for q in buf]
    vout = program_to_casadi(valves, [*flat_profiles, *flat_buffers, *openings_next], mapping)
    prof = ca.vertcat(*vout[:N_PROFILE])
    rest = vout[N_PROFILE:]
    buffers_n, openings_n = rest[:len(flat_buffers)], rest[len(flat_buffers):]
    names = [s.name for s in layout.plant_states]
    i_quad = names.index("m_supply")
    y0 = ca.vertcat(X[0:4], X[4 + nc + i_quad], X[4 + nc + i_quad + 1])
    n_pp = len(layout.plant_vector)
    t_s = p[layout.parameter_vector.index(S.T_s)]

    # Everything per sample in SX; the plant steps as inlined calls or a loop (MX).
    sample = ca.Function("bench_sample", [X, w, p], [
        y0, prof, ca.vertcat(*c_next) if nc else ca.SX(0, 1), ca.vertcat(*rec_ctrl),
        ca.vertcat(*buffers_n) if buffers_n else ca.SX(0, 1),
        ca.vertcat(*openings_n), ca.vertcat(*m_values)])
    Xm, wm = ca.MX.sym("X", nx), ca.MX.sym("w", options.n_input)
    pm = ca.MX.sym("p", layout.n_param)
    y0m, profm, c_n, r_c, buf, opn, meas = sample(Xm, wm, pm)
    t_sm = pm[layout.parameter_vector.index(S.T_s)]
    del t_s
    y1 = _integrate(y0m, profm, wm[3:6], pm[0:n_pp], t_sm, options.substeps, options.integrator)
    # The bench's states in their layout order (Layout._bench_states).
    state_next = ca.vertcat(y1[0:4], c_n, y1[4], y1[5], opn, buf, meas)
    openings_start = Xm[4 + nc + i_quad + 2: 4 + nc + i_quad + 6]
    rec = ca.vertcat(Xm[0:4], wm[0], r_c, c_n, openings_start, meas, y1[4], y1[5])
    return ca.Function("step", [Xm, wm, pm], [state_next, rec], ["X", "w", "p"],
                       ["X_next", "rec"])


def bench_fingerprint_parts(options) -> list[str]:
    """What identifies the bench's equations and scheme in a model hash."""
    prog, rhs = _bench_rhs_program()
    sensors, measured, e, valves, profiles, buffers_next, openings_next = \
        _sample_program(options)
    # The generators' own source (this module and the integrators): the bench's numeric
    # scheme is code, not only expressions; any edit to it must miss the cache.
    from . import integrators

    sources = [inspect.getsource(m) for m in (integrators, sys.modules[__name__])]
    parts = ["bench", f"integrator={options.integrator} stiff={STIFF_ROWS}", *sources,
             f"etd series |z|<{SERIES_RADIUS} terms={SERIES_TERMS}",
             *(f"{k}={sp.srepr(v)}" for k, v in CLOSED_FORMS.items()),
             *prog.to_strings(), *(sp.srepr(r) for r in rhs),
             *sensors.to_strings(), *valves.to_strings(),
             *(sp.srepr(q) for prof in profiles for q in prof),
             *(f"{k}={sp.srepr(v)}" for k, v in BN.BENCH_DERIVED_DEFINITIONS.items()),
             *(f"{s.name}:{layout_init}" for s, layout_init in
               zip(options.layout.plant_states, options.layout.plant_initial.values()))]
    return parts
