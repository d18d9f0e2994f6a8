"""The discrete ESO and the ADRC law against pyadrc 0.6.1, an independent implementation.

pyadrc's ``StateSpace(order=1, delta=T_s, b0, w_cl, k_eso)`` is the first-order discrete LADRC
of Herbst (2013): ZOH model ``Ad = [[1, T_s], [0, 1]]``, ``Bd = [b0 T_s, 0]``, observer gains
``L = [1 - z^2, (1 - z)^2 / T_s]`` with ``z = exp(-k_eso w_cl T_s)``, the current-observer update
``xhat <- (Ad - L C Ad) xhat + (Bd - L C Bd) u[k-1] + L y[k]`` (``_update_eso(y, u[k-1])``), and
``__call__(y, u[k-1], r) = (Kp / b0) r - [Kp / b0, 1 / b0] xhat`` with ``Kp = w_cl`` when no
limits are set. That is term for term :func:`~pneumodel.symbolic.controllers.eso_update` with
:func:`~pneumodel.symbolic.controllers.eso_gains_discrete` and
:func:`~pneumodel.symbolic.controllers.adrc_law`, so the two must agree to rounding. ``zoh`` is
left False: pyadrc's ``zoh=True`` gates updates on wall-clock time.

Tolerance: ``|ours - pyadrc| <= 1e-9 |pyadrc| + 1e-9 max_k |pyadrc_k|`` per quantity (z1, z2,
u), the absolute part scaled to the quantity's magnitude over the run because z2 and u cross
zero. Measured agreement is ~1e-13.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import sympy as sp
from pyadrc import StateSpace

from pneumodel.codegen.functions import ModelOptions, controller_function, layout_of
from pneumodel.parameters import load_preset
from pneumodel.simulation.inputs import derived_constants, parameter_vector
from pneumodel.simulation.scenarios import SCENARIOS
from pneumodel.symbolic.controllers import adrc_law, eso_gains_discrete, eso_update

RTOL = 1e-9

_z1, _z2, _u, _y, _b, _l1, _l2, _ts, _w, _r = sp.symbols("z1 z2 u y b l1 l2 ts w r", real=True)
ESO = sp.lambdify((_z1, _z2, _u, _y, _b, _l1, _l2, _ts),
                  list(eso_update(_z1, _z2, _u, _y, _b, _l1, _l2, _ts)), modules="math")
GAINS = sp.lambdify((_w, _ts), list(eso_gains_discrete(_w, _ts)), modules="math")
LAW = sp.lambdify((_z1, _z2, _r, _w, _b), adrc_law(_z1, _z2, _r, _w, _b), modules="math")

PRESET = load_preset()
B_MIN1 = derived_constants(PRESET.parameters)["b_min1"]

# (omega_c, omega_o, T_s, b_hat): thesis ADRC at T_s = 0.1 us (omega_o T_s = 0.025), the
# ESO-SMC observer bandwidth at 10 us (0.015), and the edge of pyadrc's validity (0.1).
CASES = {
    "thesis": (5e4, 2.5e5, 1e-7, B_MIN1),
    "slow": (3e2, 1.5e3, 1e-5, 2.5e9),
    "edge": (2e3, 1e4, 1e-5, B_MIN1),
}


def _pyadrc(omega_c, omega_o, t_s, b_hat, z0) -> StateSpace:
    return StateSpace(order=1, delta=t_s, b0=b_hat, w_cl=omega_c, k_eso=omega_o / omega_c,
                      eso_init=tuple(z0))


def assert_close(ours: np.ndarray, theirs: np.ndarray, what: str) -> float:
    ours, theirs = np.asarray(ours, float), np.asarray(theirs, float)
    assert np.all(np.isfinite(theirs)) and np.all(np.isfinite(ours)), what
    scale = np.max(np.abs(theirs), axis=0)
    err = np.abs(ours - theirs)
    bound = RTOL * np.abs(theirs) + RTOL * scale
    worst = np.unravel_index(np.argmax(err / bound), err.shape)
    assert np.all(err <= bound), (
        f"{what}: worst at sample {worst[0]}: ours {ours[worst]!r}, pyadrc {theirs[worst]!r}"
    )
    return float(np.max(err / np.maximum(scale, 1e-300)))


def y_clean(t: np.ndarray, tau: float) -> np.ndarray:
    """A first-order pressure response [Pa]: 2e5 -> 6e5 Pa with time constant tau."""
    return 6e5 + (2e5 - 6e5) * np.exp(-t / tau)


def measurement(n: int, t_s: float, rng: np.random.Generator, tau: float) -> np.ndarray:
    """The response sampled at k T_s with Gaussian noise of 200 Pa."""
    return y_clean(np.arange(n) * t_s, tau) + rng.normal(0.0, 200.0, n)


@pytest.mark.parametrize("case", list(CASES))
def test_observer_gains_match(case):
    omega_c, omega_o, t_s, b_hat = CASES[case]
    assert omega_o * t_s <= 0.1
    l1, l2 = GAINS(omega_o, t_s)
    L = _pyadrc(omega_c, omega_o, t_s, b_hat, (0.0, 0.0)).L.ravel()
    assert math.isclose(l1, L[0], rel_tol=1e-12)
    assert math.isclose(l2, L[1], rel_tol=1e-12)
    # and both tend to T_s times the continuous gains (35) as omega_o T_s -> 0
    assert math.isclose(l1, 2 * omega_o * t_s, rel_tol=omega_o * t_s)
    assert math.isclose(l2, omega_o**2 * t_s, rel_tol=2 * omega_o * t_s)


@pytest.mark.parametrize("case", list(CASES))
def test_eso_update_matches_pyadrc(case):
    """Open loop: identical y[k] (noisy first-order response) and u[k-1] (random) sequences."""
    omega_c, omega_o, t_s, b_hat = CASES[case]
    n = 3000
    rng = np.random.default_rng(7)
    tau = 400 * t_s
    y = measurement(n, t_s, rng, tau)
    u_prev = 1e-3 + rng.uniform(-1e-4, 1e-4, n)  # kg/s, a small known inflow
    z0 = (1.9e5, 0.0)
    ref = _pyadrc(omega_c, omega_o, t_s, b_hat, z0)
    l1, l2 = GAINS(omega_o, t_s)
    z = z0
    ours, theirs = [], []
    for k in range(n):
        z = ESO(z[0], z[1], u_prev[k], y[k], b_hat, l1, l2, t_s)
        ref._update_eso(y[k], u_prev[k])
        ours.append(z)
        theirs.append(np.asarray(ref.eso_states, float).ravel())
    theirs = np.array(theirs)
    measured = assert_close(ours, theirs, f"ESO {case}")
    assert measured < 1e-11
    # Non-vacuous: after the transient z1 follows y to within the noise (sigma = 200 Pa) and
    # z2 estimates the total disturbance dp/dt - b_hat u[k-1] of the noiseless response.
    late = slice(n // 2, None)
    dpdt = (6e5 - y_clean(np.arange(n) * t_s, tau)) / tau
    f_true = dpdt - b_hat * u_prev
    assert np.std(theirs[late, 0] - y[late]) < 400.0
    assert np.max(np.abs(theirs[late, 1] - f_true[late])) < 0.05 * np.max(np.abs(f_true))


def _closed_loop(case: str):
    """ADRC on a first-order pressure plant dp/dt = b u + f with b = 1.3 b_hat and a constant
    disturbance f (a 0.5 kg/s leak); each reference step lasts 12 closed-loop time constants."""
    omega_c, omega_o, t_s, b_hat = CASES[case]
    n = 2 * math.ceil(12 / (omega_c * t_s))
    rng = np.random.default_rng(11)
    l1, l2 = GAINS(omega_o, t_s)
    b_true, f = 1.3 * b_hat, -0.5 * b_hat
    r = np.where(np.arange(n) < n // 2, 5e5, 3e5)
    p, z, u_prev = 2e5, (2e5, 0.0), 0.0
    ref = _pyadrc(omega_c, omega_o, t_s, b_hat, z)
    ours, theirs = [], []
    for k in range(n):
        y = p + rng.normal(0.0, 50.0)
        z = ESO(z[0], z[1], u_prev, y, b_hat, l1, l2, t_s)
        u = LAW(z[0], z[1], r[k], omega_c, b_hat)
        u_ref = ref(y, u_prev, r[k])
        ours.append((*z, u))
        theirs.append((*np.asarray(ref.eso_states, float).ravel(), u_ref))
        p += t_s * (b_true * u + f)  # the plant is driven by our u; both see the same y
        u_prev = u
    return np.array(ours), np.array(theirs), r


@pytest.mark.parametrize("case", list(CASES))
def test_adrc_law_matches_pyadrc_call(case):
    ours, theirs, r = _closed_loop(case)
    measured = assert_close(ours, theirs, f"closed loop {case}")
    assert measured < 1e-11
    # non-vacuous: the loop follows the reference steps and the ESO estimates the disturbance
    n = len(r)
    assert abs(np.mean(theirs[n // 2 - 100:n // 2, 0]) - 5e5) < 2e3
    assert abs(np.mean(theirs[-100:, 0]) - 3e5) < 2e3
    assert np.ptp(theirs[:, 2]) > 0


def test_controller_function_matches_pyadrc():
    """The generated ADRC sample (casadi VM, both chambers, thesis gains, b_hat = b_min) at
    T_s = 0.1 us against two pyadrc controllers fed the same measurements, previous inputs and
    the desired pressures P1D, P2D the impedance module produced at that sample.

    Component state c = (z1_1, z2_1, u_eso_1, z1_2, z2_2, u_eso_2) (the layout's order)."""
    t_s = 1e-7
    gains = PRESET.gains["adrc"]
    omega_c, omega_o = gains["omega_c"], gains["omega_o"]
    assert gains["b_hat"] == "b_min"
    assert omega_o * t_s == pytest.approx(0.025)
    sim = dataclasses.replace(PRESET.simulation, sample_time=t_s)
    layout = layout_of("adrc")
    assert [s.name for s in layout.component_state] == [
        "z1_1", "z2_1", "u_eso_1", "z1_2", "z2_2", "u_eso_2"]
    p = parameter_vector(layout, PRESET.parameters, gains.as_dict(), sim, SCENARIOS["free"])
    value = dict(zip((s.name for s in layout.parameter_vector), p))
    derived = derived_constants(PRESET.parameters)
    b1, b2 = derived["b_min1"], derived["b_min2"]
    # b_hat = "b_min" is each chamber's own kRT / (A_i L) in its slot
    assert (value["b_hat_1"], value["b_hat_2"]) == (b1, b2) and b1 != b2
    fn = controller_function(ModelOptions("adrc", "commanded", "printed"))
    rng = np.random.default_rng(5)
    n = 2000
    p1, p2 = 3.0e5, 4.5e5
    c = np.array([p1, 0.0, 0.0, p2, 0.0, 0.0])
    refs = [_pyadrc(omega_c, omega_o, t_s, b, z0) for b, z0 in ((b1, c[0:2]), (b2, c[3:5]))]
    # The run constants eso_l1, eso_l2 of the parameter vector are pyadrc's observer gains.
    L = refs[0].L.ravel()
    assert math.isclose(value["eso_l1"], L[0], rel_tol=1e-12)
    assert math.isclose(value["eso_l2"], L[1], rel_tol=1e-12)
    ours, theirs = [], []
    for k in range(n):
        x_d = 0.0399 if k < n // 2 else 0.0402  # F_D = -6 N, then +12 N: P1D, P2D unclamped
        y1, y2 = p1 + rng.normal(0.0, 50.0), p2 + rng.normal(0.0, 50.0)
        s = [0.04, 0.0, y1, y2]
        w = [x_d, 0, 0, 0, 0, 0]  # no leak, no external force
        c_next, rec = (np.asarray(o, float).ravel() for o in fn(s, c, w, p))
        p1_d, p2_d, u1, u2 = rec[0], rec[1], rec[3], rec[4]
        v1 = refs[0](y1, c[2], p1_d)
        v2 = refs[1](y2, c[5], p2_d)
        assert c_next[2] == u1 and c_next[5] == u2  # the ESO is told the commanded u
        ours.append((*c_next[0:2], *c_next[3:5], u1, u2))
        theirs.append((*np.asarray(refs[0].eso_states, float).ravel(),
                       *np.asarray(refs[1].eso_states, float).ravel(), v1, v2))
        # a first-order stand-in for the chambers, driven by our u
        p1 += t_s * (1.2 * b1 * u1 - 2e9)
        p2 += t_s * (1.2 * b2 * u2 + 1e9)
        c = c_next
    measured = assert_close(ours, theirs, "controller_function vs pyadrc")
    assert measured < 1e-11
    theirs = np.array(theirs)
    assert np.ptp(theirs[:, 4]) > 0 and np.ptp(theirs[:, 5]) > 0
    assert PRESET.parameters.p_atm < p1_d < PRESET.parameters.p_supply  # not clamped
