"""Every symbol of the model, declared once.

These groups fix the layout of the numeric vectors that the generated functions take:

* ``PRIMITIVE``: the physical parameters of :class:`pneumodel.parameters.Parameters`;
* ``DERIVED``: constants computed from the primitives once per run (areas, flow constants
  ...), with their defining expressions in :data:`DERIVED_DEFINITIONS`. Keeping them as
  symbols keeps pow(), sqrt() and divisions of constants out of the hot loop;
* ``GAINS``: the controller gains (the union over controllers; unused ones are NaN);
* ``SETTINGS``: sample time and scenario switches;
* ``RUN_CONSTANTS``: functions of gains and settings (discrete ESO gains);
* states and per-sample inputs.

``PREPARATION_DEFINITIONS`` (b_min1, b_min2) are read only while preparing the inputs.
"""

from __future__ import annotations

import sympy as sp

from ..parameters import Parameters

_pos = {"positive": True, "real": True}
_real = {"real": True}


def _syms(names: str, **assumptions) -> tuple[sp.Symbol, ...]:
    return tuple(sp.Symbol(n, **assumptions) for n in names.split())


# --- primitive parameters (names equal the Parameters fields) ----------------------------------
PRIMITIVE_NAMES: tuple[str, ...] = tuple(Parameters.__dataclass_fields__)
PRIMITIVE: dict[str, sp.Symbol] = {n: sp.Symbol(n, **_pos) for n in PRIMITIVE_NAMES}
P = PRIMITIVE  # short alias used in the model modules

# --- derived constants ---------------------------------------------------------------------------
#: Upper end of the textbook subsonic flow law; above it the flow is linear in (1 - ratio).
#: The textbook law has an infinite slope at ratio 1 (NaN Jacobian, stalled integrators); the
#: linear segment matches value at FLOW_LINEAR_RATIO and goes to zero at ratio 1.
FLOW_LINEAR_RATIO = sp.Rational(999, 1000)

A1, A2, Ap, kRT, C1, C2, P_cr, km1_k, psi_lin, flow_coeff, p_avg = _syms(
    "A1 A2 Ap kRT C1 C2 P_cr km1_k psi_lin flow_coeff p_avg", **_pos
)
_k = P["k_gas"]
DERIVED_DEFINITIONS: dict[sp.Symbol, sp.Expr] = {
    A1: sp.pi * P["d_piston"] ** 2 / 4,
    Ap: sp.pi * P["d_rod"] ** 2 / 4,
    A2: sp.pi * P["d_piston"] ** 2 / 4 - sp.pi * P["d_rod"] ** 2 / 4,
    kRT: _k * P["r_gas"] * P["temperature"],
    C1: sp.sqrt(_k / P["r_gas"] * (2 / (_k + 1)) ** ((_k + 1) / (_k - 1))),
    C2: sp.sqrt(2 * _k / (P["r_gas"] * (_k - 1))),
    P_cr: (2 / (_k + 1)) ** (_k / (_k - 1)),
    km1_k: (_k - 1) / _k,
    psi_lin: sp.sqrt(2 * _k / (P["r_gas"] * (_k - 1)))
    * FLOW_LINEAR_RATIO ** (1 / _k)
    * sp.sqrt(1 - FLOW_LINEAR_RATIO ** ((_k - 1) / _k)),
    flow_coeff: P["c_f"] * P["a_valve"] / sp.sqrt(P["temperature"]),  # C_f A_v / sqrt(T) of (24)
    p_avg: (P["p_atm"] + P["p_sum"]) / 2,
}
DERIVED: dict[str, sp.Symbol] = {s.name: s for s in DERIVED_DEFINITIONS}

#: Constants that only the input preparation reads (``b_hat = "b_min"``, thesis (42)); no model
#: expression uses them, so they are not part of PARAMETER_VECTOR.
b_min1, b_min2 = _syms("b_min1 b_min2", **_pos)
PREPARATION_DEFINITIONS: dict[sp.Symbol, sp.Expr] = {
    b_min1: _k * P["r_gas"] * P["temperature"] / (sp.pi * P["d_piston"] ** 2 / 4 * P["stroke"]),
    b_min2: _k
    * P["r_gas"]
    * P["temperature"]
    / ((sp.pi * P["d_piston"] ** 2 / 4 - sp.pi * P["d_rod"] ** 2 / 4) * P["stroke"]),
}

# --- gains ---------------------------------------------------------------------------------------
omega_c, omega_o, b_hat1, b_hat2, eta, phi, p_esmc = _syms(
    "omega_c omega_o b_hat1 b_hat2 eta phi p_esmc", **_pos
)
delta = sp.Symbol("valve_threshold", nonnegative=True, real=True)
GAINS: dict[str, sp.Symbol] = {
    s.name: s for s in (omega_c, omega_o, b_hat1, b_hat2, eta, phi, p_esmc, delta)
}

# --- settings ------------------------------------------------------------------------------------
T_s = sp.Symbol("sample_time", **_pos)
wall_on = sp.Symbol("wall_on", nonnegative=True, real=True)  # 1 with the wall, 0 without
SETTINGS: dict[str, sp.Symbol] = {s.name: s for s in (T_s, wall_on)}

# --- run constants: functions of gains and settings, computed once per run -----------------------
# Discrete ESO gains (see controllers.eso_gains_discrete, which defines them).
eso_l1, eso_l2 = _syms("eso_l1 eso_l2", **_real)
RUN_CONSTANTS: dict[str, sp.Symbol] = {s.name: s for s in (eso_l1, eso_l2)}

#: Order of the numeric parameter vector that every generated function takes.
PARAMETER_VECTOR: tuple[sp.Symbol, ...] = (
    tuple(PRIMITIVE.values()) + tuple(DERIVED.values()) + tuple(GAINS.values())
    + tuple(SETTINGS.values()) + tuple(RUN_CONSTANTS.values())
)

# --- states and inputs ---------------------------------------------------------------------------
x, v = sp.Symbol("x", real=True), sp.Symbol("v", real=True)
p1, p2 = _syms("p1 p2", **_pos)
PLANT_STATE: tuple[sp.Symbol, ...] = (x, v, p1, p2)

# Controller memory: ESO states per chamber and the ESO input of the previous sample.
z11, z21, z12, z22, ue1, ue2 = _syms("z1_1 z2_1 z1_2 z2_2 u_eso_1 u_eso_2", **_real)
CONTROLLER_STATE: tuple[sp.Symbol, ...] = (z11, z21, z12, z22, ue1, ue2)

# Valve modes held over a sample: +1 charge, 0 hold, -1 exhaust.
mode1, mode2 = _syms("mode1 mode2", **_real)
# Per-sample exogenous inputs: reference and its derivatives, leak flows into each chamber.
x_d, v_d, a_d, leak1, leak2 = _syms("x_d v_d a_d leak1 leak2", **_real)
SAMPLE_INPUT: tuple[sp.Symbol, ...] = (x_d, v_d, a_d, leak1, leak2)


# --- surrogate widths (tuning only; not part of PARAMETER_VECTOR) -----------------------------
#: Smoothing widths of the tuning surrogate: valve opening [kg/s], |x - x_d| [m], |delta mode| [-],
#: |u| [kg/s].
valve_width, error_width, tv_width, effort_width = _syms(
    "valve_width error_width tv_width effort_width", **_pos
)
SURROGATE_WIDTHS: tuple[sp.Symbol, ...] = (valve_width, error_width, tv_width, effort_width)


def declared_symbols() -> set[sp.Symbol]:
    """All symbols a model expression may contain."""
    return (
        set(PARAMETER_VECTOR) | set(PLANT_STATE) | set(CONTROLLER_STATE)
        | {mode1, mode2} | set(SAMPLE_INPUT)
    )
