"""One controller sample of the closed loop: measurements -> desired pressures -> u -> modes.

The plant between samples (valve modes held) is :func:`pneumodel.symbolic.plant.plant_rhs`;
:mod:`pneumodel.codegen.functions` integrates it and chains samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from . import symbols as S
from .controllers import (
    adrc_law,
    eso_smc_law,
    eso_update,
    smc_law,
    smooth_valve_mode,
    valve_mode,
)
from .impedance import desired_force, desired_pressures
from .plant import chamber_flow, chamber_volumes, wall_force
from .program import Program

ESO_CONTROLLERS = ("adrc", "eso-smc")


@dataclass(frozen=True)
class SampleProgram:
    """Symbolic controller sample: the assignments and the named results (all intermediates)."""

    program: Program
    f_load: sp.Symbol
    p1_d: sp.Symbol
    p2_d: sp.Symbol
    u1: sp.Symbol
    u2: sp.Symbol
    mode1: sp.Symbol
    mode2: sp.Symbol
    controller_state: tuple[sp.Expr, ...]  # next value of symbols.CONTROLLER_STATE
    eso_estimate: tuple[sp.Expr, ...]  # (z1_1, z2_1, z1_2, z2_2) used at this sample

    def outputs(self) -> list[sp.Expr]:
        return [*self.controller_state, self.p1_d, self.p2_d, self.f_load, self.u1, self.u2,
                self.mode1, self.mode2, *self.eso_estimate]


def controller_sample(
    controller: str, eso_input: str = "commanded", impedance_form: str = "printed",
    valve: str = "relay",
) -> SampleProgram:
    """Build the symbolic controller sample for ``controller`` in {adrc, smc, eso-smc}.

    ``eso_input`` selects what the ESO is told was applied over the previous sample: the
    commanded u (thesis) or the valve flow delivered at the measured pressures. ``valve``
    "smooth" replaces the valve decision by its smoothed form (width ``symbols.valve_width``)
    for the tuning surrogate; the exact model is "relay".
    """
    prog = Program()
    x, v, p1, p2 = S.PLANT_STATE
    f_load = prog.let("f_load", wall_force(x))
    f_d = prog.let("f_d", desired_force(x, v, f_load, S.x_d, S.v_d, S.a_d, impedance_form))
    p1_d_expr, p2_d_expr = desired_pressures(f_d)
    p1_d, p2_d = prog.let("p1_d", p1_d_expr), prog.let("p2_d", p2_d_expr)
    z11, z21, z12, z22, ue1, ue2 = S.CONTROLLER_STATE

    if controller in ESO_CONTROLLERS:
        z = []
        for i, (z1, z2, ue, p, b_hat) in enumerate(
            ((z11, z21, ue1, p1, S.b_hat1), (z12, z22, ue2, p2, S.b_hat2)), start=1
        ):
            z1n, z2n = eso_update(z1, z2, ue, p, b_hat, S.eso_l1, S.eso_l2, S.T_s)
            z += [prog.let(f"z1_{i}_next", z1n), prog.let(f"z2_{i}_next", z2n)]
        z11n, z21n, z12n, z22n = z
        if controller == "adrc":
            u1 = adrc_law(z11n, z21n, p1_d, S.omega_c, S.b_hat1)
            u2 = adrc_law(z12n, z22n, p2_d, S.omega_c, S.b_hat2)
        else:
            u1 = eso_smc_law(z11n, z21n, p1_d, S.p_esmc, S.eta, S.b_hat1)
            u2 = eso_smc_law(z12n, z22n, p2_d, S.p_esmc, S.eta, S.b_hat2)
    elif controller == "smc":
        V1, V2 = chamber_volumes(x)
        u1 = smc_law(p1, p1_d, V1, S.A1 * v, S.eta, S.phi)
        u2 = smc_law(p2, p2_d, V2, -S.A2 * v, S.eta, S.phi)
        z11n, z21n, z12n, z22n = z11, z21, z12, z22
    else:
        raise ValueError(f"unknown controller {controller!r}")
    u1, u2 = prog.let("u1", u1), prog.let("u2", u2)
    if valve == "relay":
        m1 = prog.let("mode1_k", valve_mode(u1, S.delta))
        m2 = prog.let("mode2_k", valve_mode(u2, S.delta))
    elif valve == "smooth":  # the tuning surrogate (pneumodel.tuning.surrogate)
        m1 = prog.let("mode1_k", smooth_valve_mode(u1, S.delta, S.valve_width))
        m2 = prog.let("mode2_k", smooth_valve_mode(u2, S.delta, S.valve_width))
    else:
        raise ValueError(f"unknown valve {valve!r}")
    if eso_input == "commanded":
        ue1n, ue2n = u1, u2
    elif eso_input == "delivered":
        ue1n = prog.let("u_delivered_1", chamber_flow(m1, p1, prog, "1"))
        ue2n = prog.let("u_delivered_2", chamber_flow(m2, p2, prog, "2"))
    else:
        raise ValueError(f"unknown eso_input {eso_input!r}")
    return SampleProgram(
        program=prog, f_load=f_load, p1_d=p1_d, p2_d=p2_d, u1=u1, u2=u2, mode1=m1, mode2=m2,
        controller_state=(z11n, z21n, z12n, z22n, ue1n, ue2n),
        eso_estimate=(z11n, z21n, z12n, z22n),
    )
