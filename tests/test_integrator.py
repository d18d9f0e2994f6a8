"""Order of the plant integrator: classical RK4 (fourth order) on smooth intervals.

The RK4 substep is :func:`pneumodel.codegen.functions.rk4_substep` (RK4 + end-stop projection)
wrapped in a casadi Function with the step h as an input; the plant is the casadi VM
:func:`~pneumodel.codegen.functions.plant_rhs_function`. The reference is scipy's DOP853 at
rtol = 1e-13 on the same right-hand side.

An interval is smooth when the valve modes are held, the piston is in mid-stroke without the
wall (scenario ``free``) and no end stop is reached, and each chamber stays inside one branch
of the flow law (choked, or subsonic below the linear segment): the kinks at P_cr and at
FLOW_LINEAR_RATIO would lower the observed order. Each test asserts that its interval is.

Error norm: ``max_j |s_j - s_ref_j| / max(|s_ref_j|, floor_j)`` with floors (L, 1 m/s, 1e5 Pa,
1e5 Pa), so components that barely change (x over 20 us) do not inject round-off into the fit.
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pneumodel.codegen.functions import (
    N_PLANT,
    UNROLL_MAX,
    ModelOptions,
    layout_of,
    plant_rhs_function,
    rk4_substep,
    step_function,
)
from pneumodel.parameters import load_preset
from pneumodel.simulation.inputs import derived_constants, parameter_vector
from pneumodel.simulation.scenarios import SCENARIOS
from pneumodel.symbolic.symbols import FLOW_LINEAR_RATIO

PRESET = load_preset()
PAR = PRESET.parameters
P_CR = derived_constants(PAR)["P_cr"]
R_LIN = float(FLOW_LINEAR_RATIO)
FLOOR = np.array([PAR.stroke, 1.0, 1e5, 1e5])
NO_LEAK = [0.0, 0.0, 0.0]  # held plant inputs (leak1, leak2, f_ext): none
LAYOUT = layout_of("adrc")


def _pvec(sample_time: float | None = None) -> np.ndarray:
    """The whole parameter vector of the ADRC loop in the free scenario."""
    sim = PRESET.simulation
    if sample_time is not None:
        sim = dataclasses.replace(sim, sample_time=sample_time)
    return parameter_vector(LAYOUT, PAR, PRESET.gains["adrc"].as_dict(), sim, SCENARIOS["free"])


P_FREE = _pvec()[:N_PLANT]  # the plant part: what plant_rhs and rk4_substep read


def _rk4_function() -> ca.Function:
    s, modes, inp = ca.SX.sym("s", 4), ca.SX.sym("modes", 2), ca.SX.sym("inp", 3)
    p, h = ca.SX.sym("p", N_PLANT), ca.SX.sym("h")
    return ca.Function("rk4", [s, modes, inp, p, h], [rk4_substep(s, modes, inp, p, h)])


RK4 = _rk4_function()
RHS = plant_rhs_function()


def integrate_rk4(s0, modes, t_end: float, n: int, p=P_FREE) -> np.ndarray:
    s = np.asarray(s0, dtype=float)
    for _ in range(n):
        s = np.asarray(RK4(s, modes, NO_LEAK, p, t_end / n), dtype=float).ravel()
    return s


def reference(s0, modes, t_end: float, p=P_FREE):
    sol = solve_ivp(
        lambda t, y: np.asarray(RHS(y, modes, NO_LEAK, p), dtype=float).ravel(),
        (0.0, t_end), np.asarray(s0, dtype=float), method="DOP853", rtol=1e-13,
        atol=1e-13 * FLOOR, dense_output=True,
    )
    assert sol.success, sol.message
    return sol


def error(s, s_ref) -> float:
    return float(np.max(np.abs(s - s_ref) / np.maximum(np.abs(s_ref), FLOOR)))


def assert_smooth(sol, modes, t_end: float) -> None:
    """The reference trajectory stays in one branch of the flow law per chamber, mid-stroke."""
    y = sol.sol(np.linspace(0.0, t_end, 401))
    x, p = y[0], y[2:4]
    assert np.all((x > 0.01) & (x < PAR.x_obj - 1e-3)), "piston left mid-stroke"
    for i, mode in enumerate(modes):
        if mode > 0:
            r = p[i] / PAR.p_supply
        elif mode < 0:
            r = PAR.p_atm / p[i]
        else:
            continue
        choked, subsonic = r <= P_CR, (r > P_CR) & (r < R_LIN)
        assert np.all(choked) or np.all(subsonic & (r < 0.99)), f"chamber {i + 1} changes branch"


CASES = {
    # chamber 1 charging (choked), chamber 2 exhausting (choked), piston moving
    "charge-exhaust-choked": ([0.075, 0.5, 1.5e5, 6.0e5], [1.0, -1.0], 20e-6, [4, 8, 16, 32, 64]),
    # both valve pairs holding: the gas springs and the piston (omega ~ 220 rad/s)
    "hold": ([0.075, 0.3, 3.0e5, 4.5e5], [0.0, 0.0], 2e-3, [8, 16, 32, 64, 128]),
    # chamber 1 charging in the subsonic range (P_cr < p1/P_s < 0.99)
    "charge-subsonic": ([0.075, 0.0, 4.6e5, 4.0e5], [1.0, 0.0], 10e-6, [2, 4, 8, 16, 32]),
}


@pytest.mark.parametrize("case", list(CASES))
def test_rk4_order_is_four(case):
    s0, modes, t_end, ns = CASES[case]
    sol = reference(s0, modes, t_end)
    assert_smooth(sol, modes, t_end)
    s_ref = sol.y[:, -1]
    errors = np.array([error(integrate_rk4(s0, modes, t_end, n), s_ref) for n in ns])
    h = t_end / np.array(ns)
    slope = np.polyfit(np.log(h), np.log(errors), 1)[0]
    assert 3.7 <= slope <= 4.3, f"observed order {slope:.3f}, errors {errors}"
    # The finest error is well above the reference error (~1e-13) and round-off.
    assert errors[-1] > 1e-12, errors
    ratios = errors[:-1] / errors[1:]
    assert np.all((ratios > 12.0) & (ratios < 21.0)), ratios


def test_end_stop_projection_in_the_substep():
    """An RK4 step that would cross x = 0 ends at the stop with the velocity removed."""
    s = integrate_rk4([1e-6, -2.0, 3e5, 3e5], [0.0, 0.0], 1e-6, 1)
    assert s[0] == 0.0 and s[1] == 0.0
    s = integrate_rk4([PAR.stroke - 1e-6, 2.0, 3e5, 3e5], [0.0, 0.0], 1e-6, 1)
    assert s[0] == PAR.stroke and s[1] == 0.0


# --- the step function: controller + substeps RK4 at fixed T_s ----------------------------------

T_S = 5e-6  # omega_o T_s = 1.25: the ZOH ESO is stable at any T_s; the plant error is what counts
N_SAMPLES = 4
S0 = [0.075, 0.5, 1.5e5, 6.0e5]
# ESO states (z1_1, z2_1, u_eso_1, z1_2, z2_2, u_eso_2) at the measured pressures, at rest
X0 = np.array(S0 + [1.5e5, 0.0, 0.0, 6.0e5, 0.0, 0.0])
# far target: P1D = P_s, P2D = P_atm -> charge / exhaust; no leak, no external force
W = [PAR.stroke, 0.0, 0.0, 0.0, 0.0, 0.0]
MODE_ROWS = [LAYOUT.record_names.index("mode1"), LAYOUT.record_names.index("mode2")]


def run_steps(substeps: int):
    fn = step_function(ModelOptions("adrc", substeps=substeps))
    p = _pvec(T_S)
    X, modes = X0.copy(), []
    for _ in range(N_SAMPLES):
        X_next, rec = fn(X, W, p)
        rec = np.asarray(rec, dtype=float).ravel()
        modes.append(rec[MODE_ROWS])
        X = np.asarray(X_next, dtype=float).ravel()
    return X, np.array(modes)


def test_step_function_substep_convergence():
    """Errors at substeps 1, 2, 4, 8 against substeps 256 shrink by ~16 per halving (8 and 256
    run the plant steps as a loop in the generated code, 1 to 4 inline)."""
    assert 4 <= UNROLL_MAX < 8
    assert [s.name for s in LAYOUT.component_state] == [
        "z1_1", "z2_1", "u_eso_1", "z1_2", "z2_2", "u_eso_2"]
    X_ref, modes_ref = run_steps(256)
    assert np.all(modes_ref == [1.0, -1.0]), "the interval is not one held valve action"
    # The fine step function is itself the exact solution to ~1e-13 (DOP853 over the horizon).
    sol = reference(S0, [1.0, -1.0], N_SAMPLES * T_S, _pvec(T_S)[:N_PLANT])
    assert_smooth(sol, [1.0, -1.0], N_SAMPLES * T_S)
    assert error(X_ref[:4], sol.y[:, -1]) < 1e-12
    errors = []
    for n in (1, 2, 4, 8):
        X, modes = run_steps(n)
        assert np.array_equal(modes, modes_ref), f"valve decisions differ at substeps={n}"
        errors.append(error(X[:4], X_ref[:4]))
    errors = np.array(errors)
    ratios = errors[:-1] / errors[1:]
    assert np.all((ratios > 14.0) & (ratios < 19.0)), f"errors {errors}, ratios {ratios}"
    assert errors[-1] > 1e-11
