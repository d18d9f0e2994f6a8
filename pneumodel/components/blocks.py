"""Building blocks shared by component laws (written once, used by several components).

The discrete linear ESO of thesis (34): states, run constants and one update, for any
controller that estimates its chamber's pressure and total disturbance (ADRC, ESO-SMC, and
plugins that want the same observer).
"""

from __future__ import annotations

from ..symbolic.controllers import eso_gains_discrete, eso_update
from .declare import Constant, State

__all__ = ["ESO_STATES", "ESO_CONSTANTS", "eso_step"]

#: States of the ESO of one chamber: estimates and the input held over the last sample.
ESO_STATES = (
    State("z1", "Pa", "ESO estimate of the chamber pressure", initial="pressure"),
    State("z2", "Pa/s", "ESO estimate of the total disturbance f", initial=0.0),
    State("u_eso", "kg/s", "ESO input over the previous sample (commanded or delivered)",
          initial=0.0),
)

#: Discrete ESO gains (exact-ZOH current observer, both poles at exp(-omega_o T_s)).
ESO_CONSTANTS = (
    Constant("eso_l1", "discrete ESO gain l1 = 1 - beta^2, beta = exp(-omega_o T_s)",
             lambda p, t_s: eso_gains_discrete(p.omega_o, t_s)[0]),
    Constant("eso_l2", "discrete ESO gain l2 = (1 - beta)^2 / T_s [1/s]",
             lambda p, t_s: eso_gains_discrete(p.omega_o, t_s)[1]),
)


def eso_step(ch, p, s):
    """One ESO sample of chamber ``ch``: (z1, z2) after the correction, and the next states.

    Needs parameters ``omega_o`` (through the constants ``eso_l1``, ``eso_l2``) and ``b_hat``.
    The estimates are bound as named intermediates so that the law and the recorded states
    share them.
    """
    z1n, z2n = eso_update(s.z1, s.z2, s.u_eso, ch.p, p.b_hat, p.eso_l1, p.eso_l2, ch.t_s)
    z1, z2 = ch.let("z1_next", z1n), ch.let("z2_next", z2n)
    return z1, z2, {"z1": z1, "z2": z2, "u_eso": ch.u_applied}
