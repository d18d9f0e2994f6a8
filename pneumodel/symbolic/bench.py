r"""The realistic valve bench: valve motion, ISO 6358 flow, Stribeck friction, sensors.

The thesis plant (:mod:`pneumodel.symbolic.plant`) has valves that switch in zero time and
ideal sensors; it stays the reproduction. This module is the second plant model, selected by
the ``plant_model = "bench"`` setting; every expression here is written once in sympy and
exported like the thesis plant.

**Valves** (each of the four 2/2 valves, j = 1..4: V1 supply->1, V2 1->atm, V3 supply->2,
V4 2->atm). The command c_j in {0, 1} (from the driver's chamber modes) reaches the valve after
a dead time (d_on for an opening command, d_off for a closing one); the valve then moves its
opening fraction a_j in [0, 1] at constant speed (stroke times t_open, t_close: the discrete
ramp valve of Modelica.Fluid), so a short pulse opens it only partly and a stroke reverses
wherever it is. Both are exact in the sampled-data loop:

* the commands of the last ``taps`` samples are kept in a buffer (states ``cbuf{j}_{i}``); a
  dead time d = n T_s + tau takes its edge from tap n at the sample offset tau, so a switch
  of the delayed signal y_j happens exactly at t_k + tau (no smearing);
* within a sample a_j(t) is piecewise linear between the (at most two) event offsets and the
  limits 0 and 1 (:func:`opening_at`): the integrator evaluates it exactly at each stage.

**Flow** through an open fraction, ISO 6358-1:2013 with sonic conductance C, critical
pressure ratio b, subsonic index m and its laminar tail above r_lam = 0.999 (finite slope at
equal pressures), scaled by the opening (flow area proportional to a_j; b is taken as
independent of the opening):

.. math::

    \dot m = a\,C \rho_0 p_{up}\sqrt{T_0/T}\;\psi(r), \quad
    \psi = 1 \;(r \le b), \quad
    \left[1 - \left(\frac{r-b}{1-b}\right)^2\right]^m \;(b < r \le r_{lam}), \quad
    \psi(r_{lam})\frac{1 - r}{1 - r_{lam}} \;(r > r_{lam})

with r = p_down/p_up, antisymmetric in the ports (back-flow reverses it), rho_0 = 1.185 kg/m^3,
T_0 = 293.15 K (ANR reference, ISO 8778). Both valves of a chamber contribute (during a
reversal the closing and the opening valve overlap).

**Friction** (Stribeck + Coulomb + viscous, smooth regularisation):
F_f(v) = [F_c + (F_s - F_c) exp(-(v/v_s)^2)] tanh(v/v_reg) + beta v.

**Sensors.** Position quantised to q_x (encoder counts); velocity from the filtered difference
of the quantised position (first order, f_v); pressures with seeded Gaussian noise (sigma,
a per-sample input), quantised to q_p and filtered (first order, f_p) in the controller. The
controller and the impedance module read these; the load cell is ideal.

**Air.** The mass drawn from the supply and the delivered-flow effort are integrated with the
plant (quadrature states ``m_supply``, ``m_effort``), so they are as exact as the trajectory.
"""

from __future__ import annotations

import sympy as sp

from .plant import chamber_volumes, clamp, load_force, pressure_rate
from .program import Program
from .symbols import A1, A2, PLANT_STATE, Ap, P, T_s, kRT

__all__ = [
    "BENCH_NAMES", "B", "BENCH_DERIVED_DEFINITIONS", "BENCH_VECTOR", "RHO_ANR", "T_ANR",
    "iso6358_flow", "iso6358_psi", "stribeck_friction", "opening_at", "bench_rhs",
    "MEASURED", "BENCH_INPUT", "quantise", "VALVE_NAMES", "CONTINUOUS_STATE",
]

#: ANR reference conditions of ISO 8778 (used by ISO 6358): density [kg/m^3], temperature [K].
RHO_ANR = 1.185
T_ANR = 293.15

#: Valve names, in the order of every per-valve quantity.
VALVE_NAMES: tuple[str, ...] = ("v1", "v2", "v3", "v4")

_pos = {"positive": True, "real": True}

#: Names of the bench parameters that enter the model (the fields of
#: :class:`pneumodel.parameters.BenchParameters` except the noise seed).
BENCH_NAMES: tuple[str, ...] = (
    "dead_time_on", "dead_time_off", "stroke_time_open", "stroke_time_close",
    "sonic_conductance", "critical_ratio", "subsonic_index", "laminar_ratio",
    "position_resolution", "pressure_resolution", "pressure_noise", "pressure_filter_hz",
    "velocity_filter_hz", "f_static", "v_stribeck", "v_friction_smooth", "v_compensation",
)
_NONNEG = {"dead_time_on", "dead_time_off", "pressure_noise", "f_static"}
B: dict[str, sp.Symbol] = {
    n: sp.Symbol(n, **({"nonnegative": True, "real": True} if n in _NONNEG else _pos))
    for n in BENCH_NAMES
}

# Constants per run (from the bench parameters and T_s; evaluated once, kept out of the loop).
iso_coeff, psi_lam, alpha_p, alpha_v, rate_open, rate_close = (
    sp.Symbol(n, **_pos) for n in
    ("iso_coeff", "psi_lam", "alpha_p", "alpha_v", "rate_open", "rate_close"))
n_slow, n_fast, tau_slow, tau_fast, on_slower, tau_first, tau_second = (
    sp.Symbol(n, nonnegative=True, real=True) for n in
    ("n_slow", "n_fast", "tau_slow", "tau_fast", "on_slower", "tau_first", "tau_second"))


def _floor_samples(d):
    # Number of whole samples in a dead time; the 1e-9 keeps d = 2 T_s from flooring to 1
    # when d / T_s rounds to 1.9999999999.
    return sp.floor(d / T_s + sp.Rational(1, 10**9))


_d_slow = sp.Max(B["dead_time_on"], B["dead_time_off"])
_d_fast = sp.Min(B["dead_time_on"], B["dead_time_off"])
_n_slow, _n_fast = _floor_samples(_d_slow), _floor_samples(_d_fast)
_b, _m, _rl = B["critical_ratio"], B["subsonic_index"], B["laminar_ratio"]
#: Definitions of the per-run bench constants (printed in the derivation record).
BENCH_DERIVED_DEFINITIONS: dict[sp.Symbol, sp.Expr] = {
    iso_coeff: B["sonic_conductance"] * RHO_ANR * sp.sqrt(T_ANR / P["temperature"]),
    psi_lam: (1 - ((_rl - _b) / (1 - _b)) ** 2) ** _m,
    alpha_p: 1 - sp.exp(-2 * sp.pi * B["pressure_filter_hz"] * T_s),
    alpha_v: 1 - sp.exp(-2 * sp.pi * B["velocity_filter_hz"] * T_s),
    rate_open: 1 / B["stroke_time_open"],
    rate_close: 1 / B["stroke_time_close"],
    n_slow: _n_slow, n_fast: _n_fast,
    tau_slow: _d_slow - _n_slow * T_s, tau_fast: _d_fast - _n_fast * T_s,
    on_slower: sp.Piecewise((1, B["dead_time_on"] >= B["dead_time_off"]), (0, True)),
    tau_first: sp.Min(_d_slow - _n_slow * T_s, _d_fast - _n_fast * T_s),
    tau_second: sp.Max(_d_slow - _n_slow * T_s, _d_fast - _n_fast * T_s),
}
#: Order of the bench part of the parameter vector (after the thesis plant's).
BENCH_VECTOR: tuple[sp.Symbol, ...] = tuple(B.values()) + tuple(BENCH_DERIVED_DEFINITIONS)

# Measurements the controller reads on the bench (they replace the true state in its laws).
x_m, v_m, p1_m, p2_m = (sp.Symbol(n, real=True) for n in ("x_m", "v_m", "p1_m", "p2_m"))
MEASURED: tuple[sp.Symbol, ...] = (x_m, v_m, p1_m, p2_m)
#: Extra per-sample inputs of the bench: standard normal deviates of the two pressure sensors.
noise1, noise2 = sp.Symbol("noise1", real=True), sp.Symbol("noise2", real=True)
BENCH_INPUT: tuple[sp.Symbol, ...] = (noise1, noise2)

# Continuous state of the bench integrator: the thesis plant's, then the two quadratures.
m_supply, m_effort = sp.Symbol("m_supply", real=True), sp.Symbol("m_effort", real=True)
CONTINUOUS_STATE_NAMES = ("x", "v", "p1", "p2", "m_supply", "m_effort")
CONTINUOUS_STATE: tuple[sp.Symbol, ...] = (*PLANT_STATE, m_supply, m_effort)


def quantise(value, step):
    """``value`` rounded to the nearest multiple of ``step`` (a sensor's resolution)."""
    return step * sp.floor(value / step + sp.Rational(1, 2))


def iso6358_psi(r):
    """The ISO 6358 flow function of the pressure ratio r = p_down/p_up in [0, 1] [-]."""
    subsonic = (1 - ((r - _b) / (1 - _b)) ** 2) ** _m
    laminar = psi_lam * (1 - r) / (1 - _rl)
    return sp.Piecewise((1, r <= _b), (subsonic, r <= _rl), (laminar, True))


def iso6358_flow(p_a, p_b, prog: Program | None = None, tag: str = ""):
    """Signed mass flow [kg/s] from port a to port b through one fully open valve (ISO 6358).

    Antisymmetric (``-flow(p_b, p_a)`` for p_a < p_b) and exactly zero at equal pressures."""
    forward = p_a >= p_b
    p_up = sp.Piecewise((p_a, forward), (p_b, True))
    direction = sp.Piecewise((1, forward), (-1, True))
    ratio = sp.Piecewise((p_b / p_a, forward), (p_a / p_b, True))
    if prog is not None:
        p_up = prog.let(f"iso_p_up{tag}", p_up)
        ratio = prog.let(f"iso_ratio{tag}", ratio)
    return direction * iso_coeff * p_up * iso6358_psi(ratio)


def stribeck_friction(v, smoothing=None):
    """Friction force F_f(v) [N] without the viscous part beta v (in the piston equation):
    Coulomb F_c plus the Stribeck excess (F_s - F_c) exp(-(v/v_s)^2), regularised by
    tanh(v / v_reg) so that it is smooth at v = 0 (``smoothing``: another v_reg [m/s])."""
    magnitude = P["f_coulomb"] + (B["f_static"] - P["f_coulomb"]) * sp.exp(
        -(v / B["v_stribeck"]) ** 2)
    v_reg = B["v_friction_smooth"] if smoothing is None else smoothing
    return magnitude * sp.tanh(v / v_reg)


def friction_compensation(v_estimate):
    """The friction the impedance module compensates [N]: the bench's law at the estimated
    velocity, with the sign smoothed over ``v_compensation`` (an estimate from 1 um counts
    at 1 kHz jumps by 1 mm/s: the plant's v_reg = 0.1 mm/s would make the compensation a
    +-F_s relay on sensor noise)."""
    return stribeck_friction(v_estimate, B["v_compensation"])


def opening_at(t, a0, r0, a1, r1, a2, r2):
    """Opening fraction a(t) [-] at time ``t`` [s] after the sample start.

    The sample is cut at the event offsets tau_first <= tau_second; on each piece the valve
    moves at the rate r [1/s] (+1/t_open, -1/t_close) from the value at its start (a0 at 0,
    a1 at tau_first, a2 at tau_second), limited to [0, 1]: exact for the ramp valve."""
    seg0 = clamp(a0 + r0 * t, 0, 1)
    seg1 = clamp(a1 + r1 * (t - tau_first), 0, 1)
    seg2 = clamp(a2 + r2 * (t - tau_second), 0, 1)
    return sp.Piecewise((seg0, t < tau_first), (seg1, t < tau_second), (seg2, True))


def bench_rhs(state, openings, leak1, leak2, f_ext, prog: Program | None = None):
    """Time derivative of (x, v, p1, p2, m_supply, m_effort) with the valve openings given.

    ``openings`` = (a1, a2, a3, a4) at the evaluation time. With ``prog`` the flows are bound
    as intermediates."""
    prog = prog if prog is not None else Program()
    x, v, p1, p2 = state[:4]
    a1, a2, a3, a4 = openings
    # The end stops as constraints inside the step, not only as the projection after it: an
    # integrator stage may put the piston beyond a stop (h v > x_inact at impact speed), where
    # the volume would shrink to nothing or below, and at rest on a stop a stage's virtual
    # motion into it would pump the chamber above its port pressure. On a stop and moving (or
    # pushed) into it, the piston's volumes stay at the stop's, their rate is 0 and the stop
    # takes the force.
    at_low = sp.And(x <= 0, v <= 0)
    at_high = sp.And(x >= P["stroke"], v >= 0)
    x_c = prog.let("x_in_stroke", clamp(x, 0, P["stroke"]))
    v_c = prog.let("v_free", sp.Piecewise((0, at_low), (0, at_high), (v, True)))
    V1, V2 = chamber_volumes(x_c)
    q1 = prog.let("q_v1", a1 * iso6358_flow(P["p_supply"], p1, prog, "_v1"))
    q2 = prog.let("q_v2", a2 * iso6358_flow(p1, P["p_atm"], prog, "_v2"))
    q3 = prog.let("q_v3", a3 * iso6358_flow(P["p_supply"], p2, prog, "_v3"))
    q4 = prog.let("q_v4", a4 * iso6358_flow(p2, P["p_atm"], prog, "_v4"))
    valves1, valves2 = prog.let("mdot_valves1", q1 - q2), prog.let("mdot_valves2", q3 - q4)
    mdot1, mdot2 = valves1 + leak1, valves2 + leak2
    net = prog.let("net_force", p1 * A1 - p2 * A2 - P["p_atm"] * Ap - P["beta"] * v_c
                   - stribeck_friction(v_c) - load_force(x_c, f_ext))
    pushed_low = sp.And(x <= 0, v <= 0, net <= 0)
    pushed_high = sp.And(x >= P["stroke"], v >= 0, net >= 0)
    accel = sp.Piecewise((0, pushed_low), (0, pushed_high), (net / P["mass"], True))
    return (
        v_c,
        accel,
        pressure_rate(mdot1, p1, V1, A1 * v_c),
        pressure_rate(mdot2, p2, V2, -A2 * v_c),
        q1 + q3,  # drawn from the supply (negative: back-flow into it)
        sp.Abs(valves1) + sp.Abs(valves2),  # delivered-flow effort
    )


def sensor_sample(prog: Program, x, p1, p2, n1, n2, x_prev, v_prev, p1_prev, p2_prev):
    """What the controller reads at a sample: (x_m, v_m, p1_m, p2_m), bound in ``prog``.

    x_m: the position quantised to ``position_resolution``; v_m: the first-order filtered
    difference of x_m (cut-off ``velocity_filter_hz``); p_m: the pressure plus
    ``pressure_noise`` times a standard normal deviate, quantised to
    ``pressure_resolution`` and first-order filtered (``pressure_filter_hz``). The filters are
    the exact discretisation of a first-order lag at T_s (alpha = 1 - exp(-2 pi f T_s)). The
    measurements are also the next sensor states (x_m_prev, v_est, p1_f, p2_f)."""
    xm = prog.let("x_m", quantise(x, B["position_resolution"]))
    v_raw = prog.let("v_raw", (xm - x_prev) / T_s)
    vm = prog.let("v_m", v_prev + alpha_v * (v_raw - v_prev))
    out = []
    for i, (p, n, prev) in enumerate(((p1, n1, p1_prev), (p2, n2, p2_prev)), start=1):
        read = prog.let(f"p{i}_read", quantise(p + B["pressure_noise"] * n,
                                               B["pressure_resolution"]))
        out.append(prog.let(f"p{i}_m", prev + alpha_p * (read - prev)))
    return xm, vm, out[0], out[1]


def valve_commands(mode1, mode2):
    """Valve commands (c1, c2, c3, c4) in {0, 1} from the chamber modes (+1 charge, -1
    exhaust, 0 hold)."""
    on = lambda c: sp.Piecewise((1, c), (0, True))  # noqa: E731
    return on(mode1 > sp.Rational(1, 2)), on(mode1 < -sp.Rational(1, 2)), \
        on(mode2 > sp.Rational(1, 2)), on(mode2 < -sp.Rational(1, 2))


def _window_level(history, lo, hi):
    """The delayed command from the commands ``lo`` .. ``hi`` samples back (per-run constant
    tap indices; ``history[j]`` is the command j samples back): all of them on (AND) when the
    opening delay is the slower, any of them on (OR) when the closing delay is."""
    inside = [sp.And(lo < j + sp.Rational(1, 2), hi > j - sp.Rational(1, 2))
              for j in range(len(history))]
    all_on = sp.Mul(*[sp.Piecewise((c, w), (1, True)) for c, w in zip(history, inside)])
    none_on = sp.Mul(*[sp.Piecewise((1 - c, w), (1, True)) for c, w in zip(history, inside)])
    return sp.Piecewise((all_on, on_slower > sp.Rational(1, 2)), (1 - none_on, True))


def valve_sample(prog: Program, commands, buffers, openings):
    """The four valves over one sample: dead times (exact, from the command buffer) and the
    ramp of the opening fraction.

    The valve's delayed command y(t) with an opening delay d_on and a closing delay d_off is
    on at time t iff the command was on throughout [t - d_on, t - d_off] (d_on >= d_off) or at
    some time of [t - d_off, t - d_on] (d_on < d_off): an opening takes effect d_on after the
    command, a closing d_off after it, and a pulse shorter than |d_on - d_off| never reaches
    the valve (as a real valve swallows it), whatever the order of the events. With the
    command constant over each sample, the window covers whole buffer taps that change only
    at the sample offsets tau_first, tau_second: y is constant on the three pieces.

    Parameters
    ----------
    commands : (c1..c4) of this sample. buffers : per valve the commands 1..taps samples back.
    openings : the opening fractions a at the sample start.

    Returns
    -------
    profiles : per valve (a0, r0, a1, r1, a2, r2) for :func:`opening_at`.
    next_buffers, next_openings : the states at the next sample.
    """
    rate = lambda y: y * rate_open - (1 - y) * rate_close  # noqa: E731
    # Tap ranges of the window on each piece: the slower delay's end of the window is one
    # sample further back until the sample offset tau_slow is reached (likewise the faster).
    slow_first = sp.Piecewise((1, tau_slow < tau_fast), (0, True))
    pieces = (
        (n_fast + 1, n_slow + 1),                                    # [0, tau_first)
        (n_fast + slow_first, n_slow + 1 - slow_first),              # [tau_first, tau_second)
        (n_fast, n_slow),                                            # [tau_second, T_s)
    )
    profiles, next_buffers, next_openings = [], [], []
    for j, (c, buf, a0) in enumerate(zip(commands, buffers, openings), start=1):
        c = prog.let(f"c{j}", c)
        history = [c, *buf]
        levels = [prog.let(f"y{j}_{k}", _window_level(history, lo, hi))
                  for k, (lo, hi) in enumerate(pieces)]
        r0, r1, r2 = (prog.let(f"r{j}_{k}", rate(y)) for k, y in enumerate(levels))
        a1 = prog.let(f"a{j}_1", clamp(a0 + r0 * tau_first, 0, 1))
        a2 = prog.let(f"a{j}_2", clamp(a1 + r1 * (tau_second - tau_first), 0, 1))
        profiles.append((a0, r0, a1, r1, a2, r2))
        next_buffers.append([c, *buf[:-1]] if buf else [])
        next_openings.append(prog.let(f"a{j}_end", clamp(a2 + r2 * (T_s - tau_second), 0, 1)))
    return profiles, next_buffers, next_openings


def pressure_stiffness_bound(x, v, a_supply, a_exhaust, chamber: int):
    """The most negative value d(dp_i/dt)/dp_i can take [1/s] with the chamber's valves open
    at most ``a_supply``, ``a_exhaust``: the ISO 6358 law is steepest in its laminar tail
    (slope iso_coeff psi_lam / (1 - r_lam) for either valve; with m = 0.5 the subsonic branch
    reaches half of it), plus the volume term -k dV/dt / V. The exponential integrator's
    linear part must be at least this stiff over a step in which the pressure may reach the
    tail (an underestimate is unstable, an overestimate is not)."""
    x_c = clamp(x, 0, P["stroke"])
    at_stop = sp.Or(sp.And(x <= 0, v <= 0), sp.And(x >= P["stroke"], v >= 0))
    v_c = sp.Piecewise((0, at_stop), (v, True))
    volume = chamber_volumes(x_c)[chamber - 1]
    dvolume = (A1 * v_c, -A2 * v_c)[chamber - 1]
    slope = iso_coeff * psi_lam / (1 - _rl)
    return -(kRT * slope * (a_supply + a_exhaust) + P["k_gas"] * dvolume) / volume
