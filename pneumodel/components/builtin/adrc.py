"""Linear ADRC (thesis (34)-(42)): a discrete linear ESO per chamber and the control law
u = (-z2 + omega_c (P_D - z1)) / b_hat."""

from __future__ import annotations

from ...symbolic.controllers import adrc_law
from ..blocks import ESO_CONSTANTS, ESO_STATES, eso_step
from ..declare import POSITIVE, Controller, Parameter


def law(ch, p, s, ops):
    """ESO update with this sample's measured pressure, then the ADRC law (36), (38)."""
    z1, z2, next_states = eso_step(ch, p, s)
    return adrc_law(z1, z2, ch.p_d, p.omega_c, p.b_hat), next_states


COMPONENTS = (
    Controller(
        name="adrc",
        label="ADRC",
        description="linear active disturbance rejection control with a discrete linear ESO",
        parameters=(
            Parameter("omega_c", "rad/s", "controller bandwidth", POSITIVE, default=5.0e4,
                      thesis=5.0e4, tuning=(5.0e3, 2.0e5)),
            Parameter("omega_o", "rad/s", "observer bandwidth (both ESO poles at -omega_o)",
                      POSITIVE, default=2.5e5, thesis=2.5e5, tuning=(2.5e4, 1.0e6)),
            Parameter("b_hat", "Pa/kg", "input-gain estimate b^ of dP/dt = b u + f",
                      POSITIVE, default="b_min", thesis="b_min", named=("b_min",)),
        ),
        states=ESO_STATES,
        constants=ESO_CONSTANTS,
        law=law,
        pressure_estimate="z1",
        style={"color": "C0", "lw": 3.2, "alpha": 0.55},
        reference_results={
            "sse_free_m": 4.2e-9,
            "chamber1_excitations": {"free": 833, "contact": 981, "leak": 2379},
        },
    ),
)
