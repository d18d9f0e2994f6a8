"""The four scenarios of thesis chapter IV (SPEC section 5)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..parameters import InputError

#: Reference steps (start time [s], x_d [m]) shared by every scenario.
REFERENCE_STEPS: tuple[tuple[float, float], ...] = ((0.0, 0.10), (0.2, 0.01), (0.4, 0.03))


@dataclass(frozen=True)
class Scenario:
    """A test case: reference, wall, leak, impedance-parameter changes, duration.

    Attributes
    ----------
    duration : s. x0 : initial piston position [m] (at rest, zero-force desired pressures).
    wall : whether the wall at x_obj is present.
    leak_start : s, time the chamber-1 leak starts (None: no leak). leak_flow : kg/s (signed,
    added to chamber 1's mass flow). parameter_overrides : parameter name -> value.
    """

    name: str
    description: str
    duration: float = 0.6
    x0: float = 0.01
    reference_steps: tuple[tuple[float, float], ...] = REFERENCE_STEPS
    wall: bool = False
    leak_start: float | None = None
    leak_flow: float = 0.0
    parameter_overrides: tuple[tuple[str, float], ...] = field(default_factory=tuple)

    def reference(self, t: np.ndarray) -> np.ndarray:
        """x_d(t) [m]: piecewise constant steps (x_d' = x_d'' = 0)."""
        starts = np.array([s for s, _ in self.reference_steps])
        values = np.array([v for _, v in self.reference_steps])
        return values[np.searchsorted(starts, t, side="right") - 1]

    def leak(self, t: np.ndarray) -> np.ndarray:
        """Leak flow into chamber 1 [kg/s] at times t."""
        if self.leak_start is None:
            return np.zeros_like(t)
        return np.where(t >= self.leak_start, self.leak_flow, 0.0)


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("free", "free motion, no wall"),
        Scenario("contact", "unexpected wall at x_obj = 0.08 m", wall=True),
        Scenario(
            "impedance-variation",
            "free motion with M~ -80 %, K~ +1 %, B~ +124 %",
            parameter_overrides=(("m_tilde", 0.02), ("k_tilde", 6.3125e4), ("b_tilde", 1120.0)),
        ),
        Scenario(
            "leak", "free motion, -2 kg/s leak from chamber 1 from t = 0.5 s",
            leak_start=0.5, leak_flow=-2.0,
        ),
    )
}


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name``; :class:`InputError` naming the allowed ones otherwise."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise InputError(
            f"scenario: '{name}' is unknown; allowed: {', '.join(SCENARIOS)}"
        ) from None
