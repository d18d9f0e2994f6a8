"""ESO-based sliding-mode control (thesis (88)-(102)):
u = (-z2 - P_ESMC (z1 - P_D) - eta sgn(z1 - P_D)) / b_hat."""

from __future__ import annotations

from ...symbolic.controllers import eso_smc_law
from ..blocks import ESO_CONSTANTS, ESO_STATES, eso_step
from ..declare import NONNEGATIVE, POSITIVE, Controller, Parameter


def law(ch, p, s, ops):
    """ESO update, then the ESO-SMC law (102) on the estimated sliding variable."""
    z1, z2, next_states = eso_step(ch, p, s)
    return eso_smc_law(z1, z2, ch.p_d, p.p_esmc, p.eta, p.b_hat, ops,
                       scale=ch.pressure_scale), next_states


COMPONENTS = (
    Controller(
        name="eso-smc",
        label="ESO-SMC",
        description="sliding-mode control on the states of a discrete linear ESO",
        parameters=(
            Parameter("omega_o", "rad/s", "observer bandwidth (thesis: 5 x 3e2)", POSITIVE,
                      default=1.5e3, thesis=1.5e3, tuning=(1.5e2, 1.5e4)),
            Parameter("p_esmc", "1/s", "linear gain P_ESMC on the estimated sliding variable",
                      NONNEGATIVE, default=1.0e5, thesis=1.0e5, tuning=(1.0e4, 1.0e6)),
            Parameter("eta", "Pa/s", "switching gain eta_ESMC", POSITIVE, default=1.0e-5,
                      thesis=1.0e-5, tuning=(1.0e-5, 1.0e9)),
            Parameter("b_hat", "Pa/kg", "input-gain estimate b^_ESMC", POSITIVE,
                      default=2.5e9, thesis=2.5e9, named=("b_min",)),
        ),
        states=ESO_STATES,
        constants=ESO_CONSTANTS,
        law=law,
        pressure_estimate="z1",
        style={"color": "C1", "lw": 1.5},
        reference_results={
            "sse_free_m": 2.5e-8,
            "chamber1_excitations": {"free": 910, "contact": 493, "leak": 2712},
        },
    ),
)
