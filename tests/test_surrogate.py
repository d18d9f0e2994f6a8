"""The smoothed tuning surrogate: it tends to the exact model as the widths shrink, and its
forward-sensitivity gradients equal finite differences of the surrogate."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pneumodel.simulation.runner import simulate
from pneumodel.simulation.scenarios import SCENARIOS
from pneumodel.tuning.surrogate import Surrogate, SurrogateSpec

pytestmark = pytest.mark.codegen
HORIZON = 0.02  # s: the first transient of the free run (20 000 samples)


def _exact(controller, gains):
    sc = dataclasses.replace(SCENARIOS["free"], duration=HORIZON)
    return simulate(controller, sc, gains=gains).metrics


def test_surrogate_tends_to_the_exact_model_as_widths_shrink():
    gains = {"omega_c": 5e4, "valve_threshold": 0.5}
    sur = Surrogate(SurrogateSpec("adrc", tuple(gains)), ("free",), horizon=HORIZON)
    z = np.log(list(gains.values()))
    exact = _exact("adrc", gains)
    gaps = []
    for width in (1e-2, 1e-3, 1e-4, 1e-6):
        m = sur.evaluate(z, (width, 1e-9, width, width, width))[0]
        gaps.append(abs(m.switches_per_second - exact["switches_per_second"])
                    / exact["switches_per_second"])
    assert gaps == sorted(gaps, reverse=True) and gaps[0] > 0.5  # wide: far off (no chattering)
    assert gaps[-1] < 1e-5
    m = sur.evaluate(z, (1e-8, 1e-12, 1e-8, 1e-8, 1e-8))[0]
    assert m.iae_position_m_s == pytest.approx(exact["iae_position_m_s"], rel=1e-7)
    assert m.control_effort == pytest.approx(exact["control_effort"], rel=1e-6)


@pytest.mark.parametrize(
    ("controller", "gains", "widths"),
    [
        ("adrc", {"omega_c": 5e4, "valve_threshold": 0.5}, (1.0, 1e-7, 0.1, 0.01, 1e-3)),
        ("eso-smc", {"omega_o": 1.5e3, "p_esmc": 1e5, "eta": 1e8}, (0.05, 1e-7, 0.1, 1e-3, 1e-3)),
        ("smc", {"eta": 1e12, "phi": 7e6}, (0.3, 1e-7, 0.1, 0.01, 1e-3)),
    ],
)
def test_gradients_match_finite_differences(controller, gains, widths):
    sur = Surrogate(SurrogateSpec(controller, tuple(gains)), ("free",), horizon=HORIZON)
    z = np.log(list(gains.values()))
    m = sur.evaluate(z, widths)[0]
    step = 1e-5
    for i in range(len(z)):
        dz = np.zeros_like(z)
        dz[i] = step
        up, down = sur.evaluate(z + dz, widths)[0], sur.evaluate(z - dz, widths)[0]
        for key in ("iae_position_m_s", "switches_per_second", "control_effort"):
            fd = (getattr(up, key) - getattr(down, key)) / (2 * step)
            scale = max(abs(fd), 1e-3 * abs(getattr(m, key)))
            assert abs(m.gradient[key][i] - fd) <= 1e-4 * scale, (key, i)


def test_threaded_scenarios_equal_serial_bit_for_bit():
    """Scenarios run in threads, each with its own compiled caller and buffers: the metrics
    and gradients must not depend on that (shared work buffers would mix them up)."""
    gains = {"omega_c": 5e4, "valve_threshold": 0.5}
    sur = Surrogate(SurrogateSpec("adrc", tuple(gains)), ("free", "contact", "leak"),
                    horizon=HORIZON)
    z, widths = np.log(list(gains.values())), (1.0, 1e-7, 0.1, 0.01, 1e-3)
    sur.threads = 1
    serial = sur.evaluate(z, widths)
    sur.threads = 3
    threaded = sur.evaluate(z, widths)
    for a, b in zip(serial, threaded):
        assert (a.iae_position_m_s, a.switches_per_second, a.control_effort) == (
            b.iae_position_m_s, b.switches_per_second, b.control_effort)
        for key in a.gradient:
            assert np.array_equal(a.gradient[key], b.gradient[key])
    # the scenarios differ, so a mix-up could not pass unnoticed
    assert serial[0].iae_position_m_s != serial[1].iae_position_m_s


def test_a_shorter_horizon_equals_a_surrogate_built_on_it():
    """Surrogate.evaluate(..., horizon) (the early continuation stages) is the same rollout as
    a surrogate whose scenarios are cut to that horizon, and it leaves the full-horizon
    rollout unchanged."""
    gains = {"omega_c": 5e4, "valve_threshold": 0.5}
    z, widths = np.log(list(gains.values())), (1.0, 1e-7, 0.1, 0.01, 1e-3)
    full = Surrogate(SurrogateSpec("adrc", tuple(gains)), ("free", "contact"), horizon=HORIZON)
    short = Surrogate(SurrogateSpec("adrc", tuple(gains)), ("free", "contact"),
                      horizon=HORIZON / 2)
    whole = full.evaluate(z, widths)
    for a, b in zip(full.evaluate(z, widths, HORIZON / 2), short.evaluate(z, widths)):
        assert (a.iae_position_m_s, a.switches_per_second, a.control_effort) == (
            b.iae_position_m_s, b.switches_per_second, b.control_effort)
        for key in a.gradient:
            assert np.array_equal(a.gradient[key], b.gradient[key])
    again = full.evaluate(z, widths)
    for a, b in zip(whole, again):
        assert a.iae_position_m_s == b.iae_position_m_s
    # the half horizon is a different rollout (a test that cannot pass by accident)
    assert full.evaluate(z, widths, HORIZON / 2)[0].iae_position_m_s < whole[0].iae_position_m_s
