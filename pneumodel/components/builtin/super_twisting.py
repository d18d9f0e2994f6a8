"""Super-twisting pressure control (second-order sliding mode; Levant 1993, Moreno & Osorio 2008).

Per chamber, with the sliding variable s = P - P_D [Pa] and dP/dt = b u + f::

    u      = (-k1 |s|^(1/2) sgn(s) + w) / b                 [kg/s]
    w_next = clamp(w - T_s k2 sgn(s), -w_max, w_max)         [Pa/s]

Choices, and why:

* **s = P - P_D, unfiltered.** ds/dt = b u + d with d = f - dP_D/dt, relative degree one in u:
  the case the STA is made for; a filter would add a lag the 1 us loop does not need.
* **b = ch.b = kRT/V, the real-time input gain**, not an estimate b_hat = b_min. It is
  computed from the measured x, so the closed loop is the normalised STA
  ds/dt = -k1 |s|^(1/2) sgn(s) + w + d, whose gain conditions do not depend on the piston
  position (with b_min the effective gains would grow by b/b_min, up to L/x_inact ~ 1500).
  With the relay driver only sgn(u) reaches the valves, so b scales u for a threshold or
  another driver, never the valve decision at delta = 0.
* **Gains** from the standard choice k2 = 1.1 L, k1 = 1.5 sqrt(L) (Levant 1998) for
  |dd/dt| <= L. The disturbance is dominated by the volume term f = -k P dV/dt / V; its
  rate k P (a/x - v^2/x^2) with P ~ 5e5 Pa, a ~ 2e3 m/s^2, v ~ 4 m/s at x ~ 0.03 m is
  ~ 5e10 Pa/s^2 (99th percentile of |df/dt| in the thesis ADRC free run: 7e10).
  L = 5e10 Pa/s^2: k2 = 5.5e10 Pa/s^2, k1 = 1.5 sqrt(L) = 3.4e5 Pa^(1/2)/s.
* **w is saturated** (saturated super-twisting, Seeber & Horn, IEEE L-CSS 2019). P_D is
  clamped to [P_atm, P_s], which a chamber only approaches asymptotically, so sgn(s) keeps
  one sign for tens of ms and an unbounded w winds up (k2 x 20 ms ~ 1e9 Pa/s). Under the
  relay, w shifts the switching surface to s = sgn(w) (w/k1)^2; w_max = 1e8 Pa/s keeps that
  shift below (w_max/k1)^2 ~ 9e4 Pa, one sample's pressure step at small volumes, and still
  covers the volume term in slow motion (|f| < 2e7 Pa/s for v < 2 m/s at mid-stroke).
  Measured on the thesis free run: w_max >= 1e9 drives the piston into the end stop
  (failure at t = 0.23 s), 3e8 doubles the RMS pressure error, 1e7 raises the mean position
  error eightfold (-3.8e-6 -> 2.9e-5 m).
* **|s|^(1/2) sgn(s)** is exact in the exact flavour. In the smooth flavour it is
  s / (s^2 + eps^2)^(1/4), eps = law_width * pressure_scale: analytic, odd, increasing, with
  the finite slope eps^(-1/2) at 0 (sqrt(ops.abs(s)) would have an infinite slope at 0 and
  a 0 * inf = NaN gradient there; ops.abs(s)/sqrt(ops.abs(s) + c) would be flat, ~ s^2, so
  the linearised surrogate would lose the STA's damping term), and it tends to the exact
  form as law_width -> 0 (tested for every component).
"""

from __future__ import annotations

from types import SimpleNamespace

import sympy as sp

from ...symbolic.symbols import law_width
from ..declare import POSITIVE, ChamberView, Controller, Parameter, State
from ..ops import Ops


def signed_sqrt(s: sp.Expr, scale: sp.Expr, ops: Ops) -> sp.Expr:
    """|s|^(1/2) sgn(s) [Pa^(1/2)] of a pressure ``s`` [Pa].

    Exact with ``ops`` exact; smoothed, s / (s^2 + eps^2)^(1/4) with eps = law_width * scale
    [Pa], with ``ops`` smooth (see the module docstring)."""
    if ops.smooth:
        eps = law_width * scale
        return s / (s**2 + eps**2) ** sp.Rational(1, 4)
    return ops.sign(s) * sp.sqrt(ops.abs(s))


def law(ch: ChamberView, p: SimpleNamespace, s: SimpleNamespace,
        ops: Ops) -> tuple[sp.Expr, dict[str, sp.Expr]]:
    """One STA sample of chamber ``ch``.

    Returns
    -------
    u : mass flow command [kg/s] from this sample's s = P - P_D.
    next states : ``{"w": ...}`` [Pa/s], the saturated Euler step of the integral.
    """
    sigma = ch.let("sta_s", ch.p - ch.p_d)
    u = (-p.k1 * signed_sqrt(sigma, ch.pressure_scale, ops) + s.w) / ch.b
    w_next = ops.clamp(s.w - ch.t_s * p.k2 * ops.sign(sigma, ch.pressure_scale),
                       -p.w_max, p.w_max)
    return u, {"w": w_next}


COMPONENTS = (
    Controller(
        name="super-twisting",
        label="STA",
        description="super-twisting (second-order sliding-mode) pressure control, saturated "
                    "integral, real-time input gain kRT/V",
        parameters=(
            Parameter("k1", "Pa^(1/2)/s", "gain of the |s|^(1/2) sgn(s) term (1.5 sqrt(L))",
                      POSITIVE, default=3.4e5, tuning=(1.0e4, 1.0e7)),
            Parameter("k2", "Pa/s^2", "gain of the integral of sgn(s) (1.1 L)", POSITIVE,
                      default=5.5e10, tuning=(1.0e8, 1.0e13)),
            Parameter("w_max", "Pa/s", "saturation of the integral state w", POSITIVE,
                      default=1.0e8, tuning=(1.0e6, 3.0e8)),
        ),
        states=(
            State("w", "Pa/s", "integral term of the STA (estimate of -d, d = f - dP_D/dt)",
                  initial=0.0),
        ),
        law=law,
        style={"color": "C3", "lw": 1.2, "ls": "-."},
    ),
)
