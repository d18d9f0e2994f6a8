"""Example plugin: a PI pressure controller with back-calculation anti-windup ("pi-example").

Copy this file to start your own controller. A plugin is one Python file that

1. imports the declarations from ``pneumodel.components`` (the public API: ``Controller``,
   ``Parameter``, ``State``, ``Constant``, bounds ``POSITIVE``, ``NONNEGATIVE``, ``Bound``),
2. writes the law as a function ``law(ch, p, s, ops) -> (u, {state: next value})``, called
   once per chamber with sympy symbols: ``ch`` the chamber (``ch.p`` measured and ``ch.p_d``
   desired pressure [Pa], ``ch.t_s`` sample time [s], ``ch.b`` = kRT/V [Pa/kg] ...), ``p``
   the parameters by name, ``s`` this chamber's states by name, ``ops`` the operations for
   anything discontinuous (``ops.sign``, ``ops.abs``, ``ops.step``, ``ops.clamp`` ...), so
   that the same law runs exactly in ``simulate`` and smoothed in the tuning surrogate;
   ``u`` is the chamber's mass flow [kg/s] (the valve driver turns it into valve openings),
3. lists its components in ``COMPONENTS = (...)``.

Every parameter is validated against its ``bound`` wherever it is set; its name is the
``--gain NAME=VALUE`` of the command line and the key of a tuning job's ``[variables]``.

Run it (from the repository root)::

    pneumodel simulate --plugin examples/pi_antiwindup.py --controller pi-example --scenario free
    pneumodel compare --plugin examples/pi_antiwindup.py --controllers pi-example,adrc \\
        --scenario free --sweep-times none
    pneumodel tune --plugin examples/pi_antiwindup.py examples/pi_tune.toml

The law, per chamber, with e = P_D - P [Pa] and the integral term q kept in flow units::

    u_pi   = k_p e + q                                  [kg/s]
    u      = clamp(u_pi, -u_max, u_max)                 (what a valve can deliver)
    q_next = q + T_s (k_i e + (u - u_pi) / t_t)         (back-calculation)

While the output is clamped, the back-calculation term pulls q back with the tracking time
t_t instead of letting it integrate an error the valves cannot remove (Astrom & Hagglund,
*Advanced PID Control*, 2006, section 3.5); it is zero while u is inside the limits.
"""

from __future__ import annotations

from types import SimpleNamespace

import sympy as sp

from pneumodel.components import POSITIVE, Bound, ChamberView, Controller, Parameter, State
from pneumodel.components.ops import Ops


def law(ch: ChamberView, p: SimpleNamespace, s: SimpleNamespace,
        ops: Ops) -> tuple[sp.Expr, dict[str, sp.Expr]]:
    """PI output u [kg/s] and the next integral term q [kg/s] of one chamber (sympy)."""
    e = ch.let("pix_e", ch.p_d - ch.p)  # a named intermediate: computed once in the C code
    u_pi = ch.let("pix_u_pi", p.k_p * e + s.q)
    u = ops.clamp(u_pi, -p.u_max, p.u_max)
    q_next = s.q + ch.t_s * (p.k_i * e + (u - u_pi) / p.t_t)
    return u, {"q": q_next}  # exactly the declared states, by name


COMPONENTS = (
    Controller(
        name="pi-example",  # unique among all controllers: the --controller NAME
        label="PI (example)",  # figures and reports
        description="PI pressure control with back-calculation anti-windup (example plugin)",
        parameters=(
            # k_p = omega_c / b_min of the thesis ADRC: 5e4 rad/s / 2.5e9 Pa/kg.
            Parameter("k_p", "kg/(s Pa)", "proportional gain", POSITIVE, default=2.0e-5,
                      tuning=(1.0e-7, 1.0e-3)),
            # k_i = k_p / T_i, integral time T_i = 2 ms.
            Parameter("k_i", "kg/(s^2 Pa)", "integral gain", POSITIVE, default=1.0e-2,
                      tuning=(1.0e-4, 1.0)),
            # The choked flow of the thesis valve at supply pressure.
            Parameter("u_max", "kg/s", "largest valve flow (output clamp)",
                      Bound(0.0, 100.0, lo_open=True), default=2.2),
            # Must exceed T_s (1 us in the thesis) for the discrete back-calculation to be
            # stable; a fraction of T_i is the usual choice.
            Parameter("t_t", "s", "back-calculation tracking time", POSITIVE, default=1.0e-3),
        ),
        states=(State("q", "kg/s", "integral term of the PI output", initial=0.0),),
        law=law,
        style={"color": "C5", "lw": 1.2, "ls": ":"},
    ),
)
