"""Chapter III-A: impedance module (26)-(30) -> desired force and desired chamber pressures."""

from __future__ import annotations

import sympy as sp

from .plant import clamp, friction_force
from .symbols import A1, A2, Ap, P

__all__ = ["desired_force", "desired_pressures_unclamped", "desired_pressures",
           "PRESSURE_SPLITS"]

#: How the desired pressures are kept in [P_atm, P_s] (see :func:`desired_pressures`); the
#: setting is validated with the other simulation settings in :mod:`pneumodel.parameters`.
from ..parameters import PRESSURE_SPLITS  # noqa: E402


def desired_force(x, v, f_load, x_d, v_d, a_d, form: str = "printed",
                  friction=None) -> sp.Expr:
    """Desired piston force F_D [N], (28).

    ``form="printed"`` uses the target (27) as printed, ``+F_L`` on the right-hand side (the
    thesis preset); ``form="passive"`` uses ``-F_L``, for which F_L cancels when M = M~.
    ``friction(v)`` is the friction law compensated (default: the thesis's Coulomb term).
    """
    friction = friction_force if friction is None else friction
    sign = {"printed": 1, "passive": -1}[form]
    m, m_t = P["mass"], P["m_tilde"]
    target = sign * f_load - P["b_tilde"] * (v - v_d) - P["k_tilde"] * (x - x_d)
    return m / m_t * (target + m_t * a_d) + P["beta"] * v + friction(v) + f_load


def desired_pressures_unclamped(f_d) -> tuple[sp.Expr, sp.Expr]:
    """P1D, P2D [Pa] solving (29) F_D = P1D A1 - P2D A2 - P_atm A_p and (30) P1D + P2D = P_sum."""
    p1d = (f_d + P["p_atm"] * Ap + P["p_sum"] * A2) / (A1 + A2)
    return p1d, P["p_sum"] - p1d


def desired_pressures(f_d, split: str = "independent") -> tuple[sp.Expr, sp.Expr]:
    """Desired pressures kept in the reachable range [P_atm, P_s].

    The thesis does not say how (29)-(30) are saturated. ``split="independent"`` (default,
    the thesis preset) clamps P1D and P2D = P_sum - P1D separately, so under saturation
    P1D + P2D != P_sum and (30) is dropped. ``split="sum"`` keeps (30): P1D is clamped to
    [max(P_atm, P_sum - P_s), min(P_s, P_sum - P_atm)] and P2D = P_sum - P1D, so both stay in
    [P_atm, P_s] (P_sum is validated to lie in [2 P_atm, 2 P_s]) and F_D is what saturates.
    """
    p1d, p2d = desired_pressures_unclamped(f_d)
    if split == "independent":
        return (
            clamp(p1d, P["p_atm"], P["p_supply"]),
            clamp(p2d, P["p_atm"], P["p_supply"]),
        )
    if split == "sum":
        lo = sp.Max(P["p_atm"], P["p_sum"] - P["p_supply"])
        hi = sp.Min(P["p_supply"], P["p_sum"] - P["p_atm"])
        p1d_kept = clamp(p1d, lo, hi)
        return p1d_kept, P["p_sum"] - p1d_kept
    raise ValueError(f"unknown pressure split {split!r}")
