"""Property tests of the orifice flow law (24)-(25) and the valve-pair chamber flow (22)-(23).

The law is evaluated as the code runs it: the sympy expression of
:func:`pneumodel.symbolic.plant.orifice_flow` converted with
:func:`pneumodel.codegen.sympy_to_casadi.to_casadi` into a casadi VM Function, with the thesis
preset values for the primitives and :func:`pneumodel.simulation.inputs.derived_constants` for
the derived constants. Derivatives are casadi's exact (algorithmic) Jacobian.

Tolerances:
* identities that hold by construction (q(p, p) = 0, antisymmetry, mode 0) are checked
  exactly or to 1e-15 relative;
* reformulation checks (our r / r^((k-1)/k) against the printed r^(1/k)) to 1e-12 relative;
* continuity at the branch points: one-sided limits, estimated in double precision by first
  order extrapolation from r0 (1 -/+ 1e-8), agree to 1e-9 relative (the kink at
  FLOW_LINEAR_RATIO has a relative slope of ~1e3, so a naive difference at that distance would
  be 2e-5; the extrapolation error is ~1e-11), and in 50-digit mpmath at r0 (1 -/+ 1e-30) to
  1e-14 relative (limited by the double-precision constants C1, C2, P_cr);
* monotonicity allows rounding noise of 1e-13 relative to the flow magnitude.
"""

from __future__ import annotations

import math
import warnings

import casadi as ca
import mpmath
import numpy as np
import pytest
import sympy as sp
from hypothesis import example, given, settings
from hypothesis import strategies as st

from pneumodel.codegen.sympy_to_casadi import to_casadi
from pneumodel.parameters import load_preset
from pneumodel.simulation.inputs import derived_constants
from pneumodel.symbolic import symbols as S
from pneumodel.symbolic.plant import chamber_flow, orifice_flow, subsonic_flow_function

# When a test fails, hypothesis' pytest plugin imports libcst (to suggest an @example patch);
# that import emits a DeprecationWarning from mypy_extensions, which filterwarnings = error turns
# into an INTERNALERROR aborting the whole session. Import it once here with the warning muted.
with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)
    try:
        import hypothesis.extra._patching  # noqa: F401
    except ImportError:  # libcst not installed: the plugin then skips the patch
        pass

PAR = load_preset().parameters
DERIVED = derived_constants(PAR)
P_ATM, P_S = PAR.p_atm, PAR.p_supply
P_CR = DERIVED["P_cr"]
R_LIN = float(S.FLOW_LINEAR_RATIO)
EPS = float(np.finfo(float).eps)
K_FLOW = PAR.c_f * PAR.a_valve / math.sqrt(PAR.temperature)  # q = K_FLOW p_up psi(r)

CONSTANTS: dict[sp.Symbol, float] = {
    **{S.PRIMITIVE[n]: v for n, v in PAR.as_dict().items()},
    **{S.DERIVED[n]: v for n, v in DERIVED.items() if n in S.DERIVED},
}

_pa, _pb, _p, _mode = sp.symbols("p_a p_b p mode", real=True)
_ca_pa, _ca_pb, _ca_p, _ca_mode = (ca.SX.sym(n) for n in ("p_a", "p_b", "p", "mode"))
_MAPPING = {**{s: ca.SX(v) for s, v in CONSTANTS.items()}, _pa: _ca_pa, _pb: _ca_pb,
            _p: _ca_p, _mode: _ca_mode}


def _flow_function() -> ca.Function:
    (q,) = to_casadi([orifice_flow(_pa, _pb)], _MAPPING)
    jac = ca.jacobian(q, ca.vertcat(_ca_pa, _ca_pb))
    return ca.Function("q", [_ca_pa, _ca_pb], [q, jac])


Q_FN = _flow_function()
(_cf,) = to_casadi([chamber_flow(_mode, _p)], _MAPPING)
CHAMBER_FN = ca.Function("chamber_flow", [_ca_mode, _ca_p], [_cf, ca.jacobian(_cf, _ca_p)])
(_sub,) = to_casadi([subsonic_flow_function(_pb / _pa)], _MAPPING)
PRINTED_SUBSONIC = ca.Function("psi_printed", [_ca_pa, _ca_pb], [_sub])


def q(a: float, b: float) -> float:
    return float(Q_FN(a, b)[0])


def dq(a: float, b: float) -> np.ndarray:
    return np.asarray(Q_FN(a, b)[1], dtype=float).ravel()


PRESSURE = st.floats(min_value=1e3, max_value=1e7, allow_nan=False, allow_infinity=False)
RATIO = st.floats(min_value=1e-4, max_value=1.0, allow_nan=False)
HYP = settings(deadline=None, max_examples=200, derandomize=True)


# --- identities ---------------------------------------------------------------------------------


@HYP
@given(PRESSURE)
@example(1e3)
@example(1e7)
@example(P_S)
@example(P_ATM)
def test_zero_at_equal_pressures(p):
    assert q(p, p) == 0.0
    assert np.all(np.isfinite(dq(p, p)))


@HYP
@given(PRESSURE, PRESSURE)
@example(P_S, P_ATM)
@example(P_S, P_S * P_CR)
@example(P_S, P_S * R_LIN)
def test_antisymmetric(a, b):
    assert abs(q(a, b) + q(b, a)) <= 1e-15 * abs(q(a, b))
    assert np.sign(q(a, b)) == np.sign(a - b)


def test_choked_value_table_i():
    """SPEC 2: q_m(P_s, P_atm) = 2.235 kg/s (choked: P_atm / P_s = 0.134 < P_cr)."""
    assert math.isclose(q(P_S, P_ATM), 2.235, rel_tol=1e-3)
    assert math.isclose(q(P_S, P_ATM), K_FLOW * P_S * DERIVED["C1"], rel_tol=1e-15)
    assert math.isclose(q(P_ATM, P_S), -2.235, rel_tol=1e-3)


def test_derived_flow_constants_spec_values():
    """SPEC 2: C1 = 0.040418, C2 = 0.156174, P_cr = 0.52828."""
    assert math.isclose(DERIVED["C1"], 0.040418, rel_tol=2e-5)
    assert math.isclose(DERIVED["C2"], 0.156174, rel_tol=2e-6)
    assert math.isclose(P_CR, 0.52828, rel_tol=1e-5)


@HYP
@given(PRESSURE, RATIO)
def test_branches_equal_the_printed_law(p_up, r):
    """Choked: K p_up C1; subsonic: the printed C2 r^(1/k) sqrt(1 - r^((k-1)/k)) (our code
    uses the identity r^(1/k) = r / r^((k-1)/k)); linear segment: psi_lin (1 - r) / (1 - 0.999)."""
    p_down = p_up * r
    r = p_down / p_up  # the ratio the code sees
    got = q(p_up, p_down)
    if r <= P_CR:
        ref = K_FLOW * p_up * DERIVED["C1"]
    elif r <= R_LIN:
        ref = K_FLOW * p_up * float(PRINTED_SUBSONIC(p_up, p_down))
    else:
        ref = K_FLOW * p_up * DERIVED["psi_lin"] * (1 - r) / (1 - R_LIN)
    # (1 - r) near r = 1 is ill-conditioned: one rounding of r (|dr| <= 2 eps r) moves the
    # linear-segment value by K p_up psi_lin 2 eps r / (1 - 0.999); allow that on top.
    ill = K_FLOW * p_up * DERIVED["psi_lin"] * 2 * EPS * r / (1 - R_LIN)
    assert abs(got - ref) <= 1e-12 * abs(ref) + ill


def test_linear_segment_constant_matches_subsonic_value():
    """psi_lin is the printed subsonic flow function at FLOW_LINEAR_RATIO (value continuity):
    the double constant against the definition in 50 digits, and against the double subsonic
    branch. Both double evaluations contain 1 - 0.999^(2/7) = 2.9e-4, which costs 3.5 digits,
    hence 1e-12."""
    k, R = sp.Rational(7, 5), sp.Integer(287)
    r = S.FLOW_LINEAR_RATIO
    exact = sp.sqrt(2 * k / (R * (k - 1))) * r ** (1 / k) * sp.sqrt(1 - r ** ((k - 1) / k))
    assert PAR.k_gas == 1.4 and PAR.r_gas == 287.0
    assert math.isclose(DERIVED["psi_lin"], float(exact.evalf(50)), rel_tol=1e-12)
    assert math.isclose(DERIVED["psi_lin"], float(PRINTED_SUBSONIC(1.0, R_LIN)), rel_tol=1e-12)


# --- continuity at the branch points ------------------------------------------------------------


def _one_sided_limits(p_up: float, r0: float, delta: float = 1e-8) -> tuple[float, float]:
    lo, hi = p_up * r0 * (1 - delta), p_up * r0 * (1 + delta)
    step = p_up * r0 * delta
    left = q(p_up, lo) + step * dq(p_up, lo)[1]
    right = q(p_up, hi) - step * dq(p_up, hi)[1]
    return left, right


@HYP
@given(PRESSURE)
@example(P_S)
@example(1e3)
@example(1e7)
def test_continuous_at_critical_ratio(p_up):
    left, right = _one_sided_limits(p_up, P_CR)
    assert abs(left - right) <= 1e-9 * abs(q(p_up, p_up * P_CR))


@HYP
@given(PRESSURE)
@example(P_S)
@example(1e3)
@example(1e7)
def test_continuous_at_linear_segment_ratio(p_up):
    left, right = _one_sided_limits(p_up, R_LIN)
    assert abs(left - right) <= 1e-9 * abs(q(p_up, p_up * R_LIN))


def test_kink_is_a_kink_not_a_jump():
    """Guard for the two continuity tests: at FLOW_LINEAR_RATIO the slope does jump (so the
    tests would see a jump of this size in the value) while the value does not."""
    d_sub = dq(P_S, P_S * R_LIN * (1 - 1e-8))[1]
    d_lin = dq(P_S, P_S * R_LIN * (1 + 1e-8))[1]
    assert abs(d_sub - d_lin) > 0.1 * abs(d_lin)


@pytest.mark.parametrize("r0,tol", [(P_CR, 1e-14), (R_LIN, 1e-12)], ids=["P_cr", "linear"])
def test_continuity_high_precision(r0, tol):
    """The sympy law in 50-digit mpmath at r0 (1 -/+ 1e-30), with the double constants: the
    jump left is the inconsistency of the double constants (C1 vs C2, P_cr, km1_k at P_cr;
    psi_lin, which loses 3.5 digits to 1 - 0.999^(2/7), vs C2 at 0.999)."""
    expr = orifice_flow(_pa, _pb).xreplace({s: sp.Float(v, 50) for s, v in CONSTANTS.items()})
    fn = sp.lambdify([_pa, _pb], expr, modules="mpmath")
    with mpmath.workdps(50):
        r = mpmath.mpf(P_CR) if r0 == P_CR else mpmath.mpf(999) / 1000
        for p_up in (mpmath.mpf(1e3), mpmath.mpf(P_S), mpmath.mpf(1e7)):
            left = fn(p_up, p_up * r * (1 - mpmath.mpf("1e-30")))
            right = fn(p_up, p_up * r * (1 + mpmath.mpf("1e-30")))
            assert abs(left - right) <= tol * abs(left)


# --- monotonicity -------------------------------------------------------------------------------


def _noise(*values: float) -> float:
    return 1e-13 * max(abs(v) for v in values) + 1e-300


@HYP
@given(PRESSURE, PRESSURE, PRESSURE)
@example(P_S * 0.6, P_S, P_S * 0.6)
@example(P_S * R_LIN, P_S, P_S * 0.5)
def test_forward_flow_non_decreasing_in_upstream(b, a1, a2):
    """Forward flow (upstream a >= downstream b) grows with the upstream pressure."""
    a1, a2 = sorted((max(a1, b), max(a2, b)))
    q1, q2 = q(a1, b), q(a2, b)
    assert q1 <= q2 + _noise(q1, q2)
    assert dq(a2, b)[0] >= 0.0


@HYP
@given(PRESSURE, PRESSURE, PRESSURE)
@example(P_ATM, P_S * 0.2, P_S)
def test_reverse_flow_non_decreasing_in_upstream(a, b1, b2):
    """Reverse flow (upstream b >= downstream a) grows in magnitude with the upstream b."""
    b1, b2 = sorted((max(b1, a), max(b2, a)))
    m1, m2 = -q(a, b1), -q(a, b2)
    assert m1 <= m2 + _noise(m1, m2)
    assert dq(a, b2)[1] <= 0.0


@HYP
@given(PRESSURE, PRESSURE, PRESSURE)
def test_monotone_in_each_port_everywhere(a1, a2, b):
    """q(a, b) is non-decreasing in a and non-increasing in b, across the sign change."""
    a1, a2 = sorted((a1, a2))
    assert q(a1, b) <= q(a2, b) + _noise(q(a1, b), q(a2, b))
    assert q(b, a1) >= q(b, a2) - _noise(q(b, a1), q(b, a2))


# --- finiteness ---------------------------------------------------------------------------------


@HYP
@given(PRESSURE, PRESSURE)
@example(P_S, P_S)
@example(1e3, 1e3)
@example(1e7, 1e7)
@example(1e7, 1e3)
@example(1e3, 1e7)
@example(P_S, P_S * P_CR)
@example(P_S, P_S * R_LIN)
@example(P_S, float(np.nextafter(P_S, 0)))
@example(float(np.nextafter(P_S, 0)), P_S)
def test_finite_value_and_derivative(a, b):
    value, jac = Q_FN(a, b)
    assert math.isfinite(float(value))
    jac = np.asarray(jac, dtype=float).ravel()
    assert np.all(np.isfinite(jac)), (a, b, jac)


def test_derivative_at_equal_pressure_is_the_linear_slope():
    """At p_a = p_b the slope is that of the linear segment (not the infinite printed slope)."""
    for p in (1e3, P_ATM, P_S, 1e7):
        slope = K_FLOW * DERIVED["psi_lin"] / (1 - R_LIN)
        assert np.allclose(dq(p, p), [slope, -slope], rtol=1e-12)


# --- chamber flow (valve pair) ------------------------------------------------------------------


def chamber(mode: float, p: float) -> tuple[float, float]:
    value, slope = CHAMBER_FN(mode, p)
    return float(value), float(slope)


@HYP
@given(PRESSURE)
def test_chamber_flow_hold_is_zero(p):
    value, slope = chamber(0.0, p)
    assert value == 0.0 and slope == 0.0


@HYP
@given(st.floats(min_value=1e3, max_value=P_S))
@example(P_S)
def test_chamber_flow_charging_is_inflow(p):
    value, slope = chamber(1.0, p)
    assert value >= 0.0
    assert math.isclose(value, q(P_S, p), rel_tol=1e-15, abs_tol=0.0)
    assert math.isfinite(slope)


@HYP
@given(st.floats(min_value=P_ATM, max_value=1e7))
@example(P_ATM)
def test_chamber_flow_exhausting_is_outflow(p):
    value, slope = chamber(-1.0, p)
    assert value <= 0.0
    assert math.isclose(value, -q(p, P_ATM), rel_tol=1e-15, abs_tol=0.0)
    assert math.isfinite(slope)


def test_simulated_flow_is_exactly_zero_at_equal_pressures():
    """What the simulation runs (plant_rhs, ports and ratio bound as Program intermediates, so
    the ratio is a division by a symbol) gives exactly zero flow at equal pressures."""
    from pneumodel.codegen.functions import N_PLANT, layout_of, plant_rhs_function
    from pneumodel.simulation.inputs import parameter_vector
    from pneumodel.simulation.scenarios import SCENARIOS

    preset = load_preset()
    p = parameter_vector(layout_of("adrc"), PAR, preset.gains["adrc"].as_dict(),
                         preset.simulation, SCENARIOS["free"])[:N_PLANT]  # the plant part
    f = plant_rhs_function()
    for mode1, p1, mode2, p2 in ((1, P_S, -1, P_ATM), (-1, P_ATM, 1, P_S)):
        # inp = (leak1, leak2, f_ext): no leak, no external force
        ds = np.asarray(f([0.05, 0.0, p1, p2], [mode1, mode2], [0, 0, 0], p),
                        dtype=float).ravel()
        assert ds[2] == 0.0 and ds[3] == 0.0, ds


def test_chamber_flow_reverses_outside_the_supply_range():
    """Charging above P_s or exhausting below P_atm drives flow backwards (no check valves)."""
    assert chamber(1.0, 1.2 * P_S)[0] < 0.0
    assert chamber(-1.0, 0.8 * P_ATM)[0] > 0.0
