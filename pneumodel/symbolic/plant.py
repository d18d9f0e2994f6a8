"""Chapter II: piston-load dynamics (1), chamber pressures (21), valve flows (22)-(25), wall.

Signs follow SPEC section 2: atmosphere pushes on the rod end against extension
(``- P_atm A_p``), the wall is a penetration spring, chamber volumes include the dead length.
"""

from __future__ import annotations

import sympy as sp

from .program import Program
from .symbols import (
    A1,
    A2,
    C1,
    C2,
    FLOW_LINEAR_RATIO,
    Ap,
    P,
    P_cr,
    flow_coeff,
    km1_k,
    kRT,
    psi_lin,
    wall_on,
)

__all__ = [
    "chamber_volumes", "orifice_flow", "valve_ports", "chamber_flow", "plant_rhs",
    "pressure_rate", "wall_force", "load_force", "friction_force", "piston_acceleration",
    "end_stop_projection", "clamp",
]


def clamp(value: sp.Expr, lo: sp.Expr, hi: sp.Expr) -> sp.Expr:
    """``value`` limited to [lo, hi], written with comparisons so that NaN propagates.

    casadi's ``fmin``/``fmax`` return the non-NaN argument, which would hide a diverged state.
    """
    return sp.Piecewise((lo, value < lo), (hi, value > hi), (value, True))


def chamber_volumes(x: sp.Expr) -> tuple[sp.Expr, sp.Expr]:
    """Chamber volumes V1, V2 [m^3] at piston position ``x`` [m], dead length included."""
    return A1 * (x + P["x_inact"]), A2 * (P["stroke"] - x + P["x_inact"])


def _psi(r: sp.Expr, prog: Program | None = None, tag: str = "") -> sp.Expr:
    """Flow function of the pressure ratio r = P_down/P_up in [0, 1] (24), regularised at 1.

    Uses r^(1/k) = r / r^((k-1)/k) (an exact identity, checked in derivations/) so that the hot
    loop evaluates one pow() per flow; with ``prog`` the power is bound as ``ratio_pow{tag}``
    so that sympy cannot merge it back into two powers.
    """
    y = r**km1_k
    if prog is not None:
        # Generated code evaluates every Piecewise branch, but this power is used only on the
        # subsonic one. Elsewhere the ratio is replaced by 1, and the power is written as
        # exp((k-1)/k log r): libm returns log(1) = 0 and exp(0) = 1 at once, whereas a pow()
        # costs ~30 ns on every RK4 stage. (Bound as intermediates so sympy cannot fold the
        # exp-log back into a power.)
        subsonic_range = sp.And(r > P_cr, r <= FLOW_LINEAR_RATIO)
        r_used = prog.let(f"ratio_used{tag}", sp.Piecewise((r, subsonic_range), (1, True)))
        log_r = prog.let(f"log_ratio{tag}", sp.log(r_used))
        y = prog.let(f"ratio_pow{tag}", sp.exp(km1_k * log_r))
    subsonic = C2 * r / y * sp.sqrt(1 - y)
    linear = psi_lin * (1 - r) / (1 - FLOW_LINEAR_RATIO)
    return sp.Piecewise((C1, r <= P_cr), (subsonic, r <= FLOW_LINEAR_RATIO), (linear, True))


def subsonic_flow_function(r: sp.Expr) -> sp.Expr:
    """The subsonic branch of (24) as printed: C2 r^(1/k) sqrt(1 - r^((k-1)/k))."""
    k = P["k_gas"]
    return C2 * r ** (1 / k) * sp.sqrt(1 - r ** ((k - 1) / k))


def orifice_flow(p_a: sp.Expr, p_b: sp.Expr, prog: Program | None = None, tag: str = "") -> sp.Expr:
    """Signed mass flow [kg/s] from port a to port b through one open valve, (24)-(25).

    For ``p_a >= p_b`` this is q_m(p_a, p_b) of (24); for ``p_a < p_b`` the flow reverses,
    ``-q_m(p_b, p_a)``, so the law is antisymmetric and zero at equal pressures. With ``prog``
    the upstream pressure and the ratio are bound as intermediates.
    """
    forward = p_a >= p_b
    p_up = sp.Piecewise((p_a, forward), (p_b, True))
    direction = sp.Piecewise((1, forward), (-1, True))
    # The ratio is divided out in each branch: p / p is exactly 1 in floating point, so the
    # flow is exactly zero at equal pressures (p * (1/p) need not be).
    ratio = sp.Piecewise((p_b / p_a, forward), (p_a / p_b, True))
    if prog is not None:
        p_up = prog.let(f"p_up{tag}", p_up)
        ratio = prog.let(f"ratio{tag}", ratio)
    return direction * flow_coeff * p_up * _psi(ratio, prog, tag)


def valve_ports(mode: sp.Expr, p: sp.Expr) -> tuple[sp.Expr, sp.Expr]:
    """Ports (a, b) of the open valve of a chamber at pressure ``p`` for a valve-pair mode.

    ``mode`` is +1 (supply valve open: supply -> chamber), -1 (exhaust valve open:
    chamber -> atmosphere) or 0 (both closed; the ports are then irrelevant).
    """
    charging = mode > 0
    return (
        sp.Piecewise((P["p_supply"], charging), (p, True)),
        sp.Piecewise((p, charging), (P["p_atm"], True)),
    )


def chamber_flow(mode: sp.Expr, p: sp.Expr, prog: Program | None = None, tag: str = "",
                 closed_branch: bool = True) -> sp.Expr:
    """Valve mass flow into a chamber [kg/s] for a valve-pair mode, (22)-(23).

    Only one orifice law is evaluated: the open valve's ports are selected first (bound as
    intermediates ``port_a{tag}``, ``port_b{tag}`` when a program is given). A closed valve
    pair passes no flow: written as its own branch (rather than ``mode * law``, which is the
    same number, 0 * finite = 0), so that branch-aware code computes no flow law for a
    closed chamber. ``closed_branch=False`` keeps the product alone: for the smoothed
    surrogate, whose continuous opening needs d(flow)/d(mode) = law also at mode = 0.
    """
    port_a, port_b = valve_ports(mode, p)
    if prog is not None:
        port_a, port_b = prog.let(f"port_a{tag}", port_a), prog.let(f"port_b{tag}", port_b)
    flow = mode * orifice_flow(port_a, port_b, prog, tag)
    return sp.Piecewise((0, sp.Eq(mode, 0)), (flow, True)) if closed_branch else flow


def pressure_rate(mdot: sp.Expr, p: sp.Expr, volume: sp.Expr, dvolume: sp.Expr) -> sp.Expr:
    """Chamber pressure derivative [Pa/s], (21): kRT/V mdot - k p dV/dt / V."""
    return (kRT * mdot - P["k_gas"] * p * dvolume) / volume


def wall_force(x: sp.Expr) -> sp.Expr:
    """Wall force F_L [N] on the piston: penetration spring k_obj (x - x_obj) beyond x_obj."""
    return wall_on * sp.Piecewise((P["k_obj"] * (x - P["x_obj"]), x > P["x_obj"]), (0, True))


def friction_force(v: sp.Expr) -> sp.Expr:
    """Coulomb friction F_f [N] (sign(0) = 0)."""
    return P["f_coulomb"] * sp.sign(v)


def load_force(x: sp.Expr, f_ext: sp.Expr = 0) -> sp.Expr:
    """Load force F_L [N] on the rod, as the load cell measures it: wall plus external force."""
    return wall_force(x) + f_ext


def piston_acceleration(x, v, p1, p2, f_ext=0) -> sp.Expr:
    """Piston acceleration [m/s^2] from (1) with the physical sign of the rod term.

    ``f_ext`` [N] is an external force on the rod, counted like the wall force (positive
    opposes extension)."""
    net = (p1 * A1 - p2 * A2 - P["p_atm"] * Ap - P["beta"] * v - friction_force(v)
           - load_force(x, f_ext))
    return net / P["mass"]


def plant_rhs(
    x, v, p1, p2, mode1, mode2, leak1, leak2, prog: Program | None = None, f_ext=0,
    closed_branch: bool = True,
) -> tuple[sp.Expr, ...]:
    """Time derivative of the plant state (x, v, p1, p2) with the valve modes held.

    With ``prog`` the chamber flows are bound as intermediates ``mdot1``, ``mdot2``;
    ``f_ext`` [N] is the external force on the rod (held over the sample);
    ``closed_branch`` as in :func:`chamber_flow`.
    """
    prog = prog if prog is not None else Program()
    V1, V2 = chamber_volumes(x)
    mdot1 = prog.let("mdot1", chamber_flow(mode1, p1, prog, "1", closed_branch) + leak1)
    mdot2 = prog.let("mdot2", chamber_flow(mode2, p2, prog, "2", closed_branch) + leak2)
    return (
        v,
        piston_acceleration(x, v, p1, p2, f_ext),
        pressure_rate(mdot1, p1, V1, A1 * v),
        pressure_rate(mdot2, p2, V2, -A2 * v),
    )


def end_stop_projection(x: sp.Expr, v: sp.Expr) -> tuple[sp.Expr, sp.Expr]:
    """Inelastic end stops at x = 0 and x = L: position clamped, velocity into the stop removed."""
    at_low, at_high = x < 0, x > P["stroke"]
    x_new = sp.Piecewise((0, at_low), (P["stroke"], at_high), (x, True))
    v_new = sp.Piecewise(
        (sp.Piecewise((0, v < 0), (v, True)), at_low),
        (sp.Piecewise((0, v > 0), (v, True)), at_high),
        (v, True),
    )
    return x_new, v_new

