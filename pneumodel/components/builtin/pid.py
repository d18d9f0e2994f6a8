"""Discrete PI(D) pressure control, the industrial baseline, with conditional integration.

Per chamber, with e = P_D - P [Pa]::

    D      = a D - (1 - a) (P - P_prev) / T_s,   a = exp(-T_s / t_f)   (filtered -dP/dt)
    u_pid  = k_p e + k_i I + k_d D                                       [kg/s]
    u      = clamp(u_pid, -u_max, u_max)
    I_next = I + T_s e   unless u_pid is beyond +-u_max and e pushes it further

Choices, and why:

* **Gains in SI**, on the mass flow: k_p [kg/(s Pa)], k_i [kg/(s^2 Pa)], k_d [kg/Pa].
  k_p = omega_c / b_min = 5e4 / 2.5e9 = 2e-5 kg/(s Pa): the proportional part is the ADRC
  law of the thesis without the observer (same bandwidth on the slowest chamber).
  k_i = k_p / T_i = 1e-2 kg/(s^2 Pa) with T_i = 2 ms: a few times faster than the
  impedance target's slow pole (1 / (128 rad/s) ~ 8 ms), so a pressure offset (valve
  asymmetry, the volume term at rest, a leak) is removed within one step of the reference
  without slowing the impedance response (thesis free run: k_i = 0 gives a mean position
  error of 2.8e-5 m, k_i = 1e-2 gives -2.0e-6 m, as ADRC). k_d = 0 by default: the measured
  pressure jumps every sample (on/off valves), so a derivative amplifies that chatter
  (k_d = 1e-9 kg/Pa: RMS pressure error 20 -> 31 kPa); it is kept, on the measurement
  (-dP/dt: no kick when P_D jumps with the reference) and filtered (t_f = 20 us), for
  users of drivers that use the magnitude of u.
* **u_max = 2.2 kg/s**, the choked flow C_f A_v C1 P_s / sqrt(T) of the thesis valve (80 mm
  orifice at 758 kPa): the largest flow a valve can deliver, so a command beyond it is not
  delivered and must not be integrated. (With the relay driver only sgn(u) reaches the
  valves; the clamp then bounds the integral, and the magnitude for other drivers.)
* **Anti-windup by conditional integration** (clamping; Astrom & Hagglund 2006, 3.5):
  integration stops while the unclamped output is beyond +-u_max *and* e has its sign. The
  desired pressures are clamped to [P_atm, P_s] and a chamber only approaches those limits,
  so e keeps its sign for tens of ms after every large step; without the stop, I would grow
  until k_i I alone held the valve open after P_D left the limit. The gate is written with
  ops.step (exact: 0/1; smoothed in the tuning surrogate).
"""

from __future__ import annotations

from types import SimpleNamespace

import sympy as sp

from ..declare import (
    NONNEGATIVE,
    POSITIVE,
    Bound,
    ChamberView,
    Constant,
    Controller,
    Parameter,
    State,
)
from ..ops import Ops


def law(ch: ChamberView, p: SimpleNamespace, s: SimpleNamespace,
        ops: Ops) -> tuple[sp.Expr, dict[str, sp.Expr]]:
    """One PI(D) sample of chamber ``ch``.

    Returns
    -------
    u : clamped mass flow command [kg/s].
    next states : ``i_e`` [Pa s] (integrated unless the output is saturated and e pushes it
        further), ``p_prev`` [Pa] and ``d_f`` [Pa/s] for the filtered derivative.
    """
    e = ch.let("pi_e", ch.p_d - ch.p)
    d = ch.let("pi_d", p.pi_a * s.d_f - (1 - p.pi_a) * (ch.p - s.p_prev) / ch.t_s)
    u_pid = ch.let("u_pid", p.k_p * e + p.k_i * s.i_e + p.k_d * d)
    flow_scale = p.u_max  # natural scale of the flow comparisons (smooth flavour)
    beyond = ops.step(ops.abs(u_pid, flow_scale) - p.u_max, flow_scale)
    pushing = ops.step(e * u_pid, ch.pressure_scale * flow_scale)
    integrate = 1 - beyond * pushing
    return ops.clamp(u_pid, -p.u_max, p.u_max), {
        "i_e": s.i_e + integrate * ch.t_s * e, "p_prev": ch.p, "d_f": d}


COMPONENTS = (
    Controller(
        name="pi",
        label="PI",
        description="discrete PI(D) pressure control with output clamp and conditional "
                    "integration (anti-windup)",
        parameters=(
            Parameter("k_p", "kg/(s Pa)", "proportional gain (omega_c / b_min)", POSITIVE,
                      default=2.0e-5, tuning=(1.0e-7, 1.0e-3)),
            Parameter("k_i", "kg/(s^2 Pa)", "integral gain (k_p / T_i, T_i = 2 ms)",
                      NONNEGATIVE, default=1.0e-2, tuning=(1.0e-4, 1.0)),
            Parameter("k_d", "kg/Pa", "derivative gain (0: PI)", NONNEGATIVE, default=0.0),
            Parameter("t_f", "s", "time constant of the derivative filter", POSITIVE,
                      default=2.0e-5),
            Parameter("u_max", "kg/s", "largest valve flow (choked, thesis valve)",
                      Bound(0.0, 100.0, lo_open=True), default=2.2),
        ),
        states=(
            State("i_e", "Pa s", "integral of the pressure error", initial=0.0),
            State("p_prev", "Pa", "measured pressure of the previous sample",
                  initial="pressure"),
            State("d_f", "Pa/s", "filtered -dP/dt (derivative term)", initial=0.0),
        ),
        constants=(
            Constant("pi_a", "pole exp(-T_s / t_f) of the derivative filter",
                     lambda p, t_s: sp.exp(-t_s / p.t_f)),
        ),
        law=law,
        style={"color": "C4", "lw": 1.3, "ls": "--"},
    ),
)
