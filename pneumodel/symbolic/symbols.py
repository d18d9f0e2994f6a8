"""Every symbol of the model, declared once.

These groups fix the layout of the numeric vectors that the generated functions take:

* ``PRIMITIVE``: the physical parameters of :class:`pneumodel.parameters.Parameters`;
* ``DERIVED``: constants computed from the primitives once per run (areas, flow constants
  ...), with their defining expressions in :data:`DERIVED_DEFINITIONS`. Keeping them as
  symbols keeps pow(), sqrt() and divisions of constants out of the hot loop;
* ``SETTINGS``: sample time and scenario switches;
* states and per-sample inputs.

The components' parameters, constants and states (controller gains, ESO memory, ...) are not
here: they are declared by each component (:mod:`pneumodel.components`) and laid out after
these by :class:`pneumodel.symbolic.layout.Layout`.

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
#: expression uses them, so they are not part of any parameter vector.
b_min1, b_min2 = _syms("b_min1 b_min2", **_pos)
PREPARATION_DEFINITIONS: dict[sp.Symbol, sp.Expr] = {
    b_min1: _k * P["r_gas"] * P["temperature"] / (sp.pi * P["d_piston"] ** 2 / 4 * P["stroke"]),
    b_min2: _k
    * P["r_gas"]
    * P["temperature"]
    / ((sp.pi * P["d_piston"] ** 2 / 4 - sp.pi * P["d_rod"] ** 2 / 4) * P["stroke"]),
}

# --- settings ------------------------------------------------------------------------------------
T_s = sp.Symbol("sample_time", **_pos)
wall_on = sp.Symbol("wall_on", nonnegative=True, real=True)  # 1 with the wall, 0 without
SETTINGS: dict[str, sp.Symbol] = {s.name: s for s in (T_s, wall_on)}

#: Order of the plant part of the numeric parameter vector (the same for every controller);
#: the components' parameters and constants follow it (:class:`pneumodel.symbolic.layout.Layout`).
PLANT_VECTOR: tuple[sp.Symbol, ...] = (
    tuple(PRIMITIVE.values()) + tuple(DERIVED.values()) + tuple(SETTINGS.values())
)

# --- states and inputs ---------------------------------------------------------------------------
x, v = sp.Symbol("x", real=True), sp.Symbol("v", real=True)
p1, p2 = _syms("p1 p2", **_pos)
PLANT_STATE: tuple[sp.Symbol, ...] = (x, v, p1, p2)

# Valve modes held over a sample: +1 charge, 0 hold, -1 exhaust.
mode1, mode2 = _syms("mode1 mode2", **_real)
# Per-sample exogenous inputs: reference and its derivatives, leak flows into each chamber,
# external force on the rod (measured by the load cell together with the wall force).
x_d, v_d, a_d, leak1, leak2, f_ext = _syms("x_d v_d a_d leak1 leak2 f_ext", **_real)
SAMPLE_INPUT: tuple[sp.Symbol, ...] = (x_d, v_d, a_d, leak1, leak2, f_ext)


# --- surrogate widths (tuning only; not part of any parameter vector) ------------------------
#: Smoothing widths of the tuning surrogate: valve opening [kg/s], |x - x_d| [m], |delta mode| [-],
#: |u| [kg/s], and the relative width of the components' sign/abs/step [-]
#: (:class:`pneumodel.components.ops.Ops`).
valve_width, error_width, tv_width, effort_width, law_width = _syms(
    "valve_width error_width tv_width effort_width law_width", **_pos
)
SURROGATE_WIDTHS: tuple[sp.Symbol, ...] = (
    valve_width, error_width, tv_width, effort_width, law_width
)


def plant_symbols() -> set[sp.Symbol]:
    """The symbols a plant expression may contain (the layout adds the components')."""
    return set(PLANT_VECTOR) | set(PLANT_STATE) | {mode1, mode2} | set(SAMPLE_INPUT)
