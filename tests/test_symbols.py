"""Every symbol of the model is declared once, and every declared parameter is used.

"The model" is everything the generated code is built from: the plant right-hand side (its
program and outputs), the end-stop projection, the controller sample of every registered
controller (with the default valve driver) x ESO input x impedance form, the derived-constant
definitions and the definitions of the components' constants (e.g. the discrete ESO gains,
:func:`pneumodel.symbolic.controllers.eso_gains_discrete`).

The plant's symbols are :func:`pneumodel.symbolic.symbols.plant_symbols`; a controller's
loop adds its :class:`~pneumodel.symbolic.layout.Layout`'s parameter slots, constants and
component states (:meth:`Layout.declared_symbols`).
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import pytest
import sympy as sp

from pneumodel.codegen.functions import N_PLANT, layout_of
from pneumodel.components import controllers
from pneumodel.parameters import (
    ESO_INPUTS,
    IMPEDANCE_FORMS,
    Parameters,
    gain_specs,
    load_preset,
)
from pneumodel.simulation.inputs import run_constants
from pneumodel.symbolic import symbols as S
from pneumodel.symbolic.closed_loop import controller_sample
from pneumodel.symbolic.controllers import eso_gains_discrete
from pneumodel.symbolic.plant import end_stop_projection, plant_rhs
from pneumodel.symbolic.program import Program

CONTROLLERS = tuple(controllers())
#: The thesis's controllers; adrc and eso-smc carry the discrete ESO.
THESIS = ("adrc", "eso-smc", "smc")
ESO_CONTROLLERS = ("adrc", "eso-smc")
COMBOS = list(itertools.product(CONTROLLERS, ESO_INPUTS, IMPEDANCE_FORMS))
MODES = (S.mode1, S.mode2)


def _plant() -> tuple[Program, list[sp.Expr]]:
    prog = Program()
    rhs = plant_rhs(*S.PLANT_STATE, S.mode1, S.mode2, S.leak1, S.leak2, prog, S.f_ext)
    return prog, list(rhs)


def _used(prog: Program, outputs: list[sp.Expr]) -> set[sp.Symbol]:
    """Free symbols of a program and its outputs, its own intermediates excluded."""
    used = prog.free_symbols()
    for o in outputs:
        used |= sp.sympify(o).free_symbols
    return used - prog.symbols()


def _depends(prog: Program, expr: sp.Expr) -> set[sp.Symbol]:
    """Input symbols ``expr`` depends on, through the program's intermediates."""
    definitions = dict(prog.assignments)
    out: set[sp.Symbol] = set()
    todo, seen = list(sp.sympify(expr).free_symbols), set()
    while todo:
        sym = todo.pop()
        if sym in seen:
            continue
        seen.add(sym)
        if sym in definitions:
            todo.extend(definitions[sym].free_symbols)
        else:
            out.add(sym)
    return out


def _with_constants(layout, used: set[sp.Symbol]) -> set[sp.Symbol]:
    """``used`` plus what the layout's constants among them are defined through."""
    used = set(used)
    for sym, definition in layout.constant_definitions().items():
        if sym in used:
            used |= definition.free_symbols
    return used


def _slot_names(controller: str) -> set[str]:
    """Parameter-slot names of ``controller``'s declared parameters (gain_specs): NAME, or
    NAME_1 and NAME_2 for a per-chamber parameter."""
    out = set()
    for name, spec in gain_specs(controller).items():
        out |= {f"{name}_1", f"{name}_2"} if spec.per_chamber else {name}
    return out


@pytest.fixture(scope="module")
def all_used(model_parts) -> set[sp.Symbol]:
    return _all_used(model_parts)


@pytest.fixture(scope="module")
def model_parts() -> dict[str, tuple[Program, list[sp.Expr]]]:
    parts = {"plant_rhs": _plant(), "end_stop": (Program(), list(end_stop_projection(S.x, S.v)))}
    for c, e, f in COMBOS:
        sample = controller_sample(layout_of(c), e, f)
        parts[f"controller {c}/{e}/{f}"] = (sample.program, sample.outputs())
    return parts


# --- free symbols -> declared ------------------------------------------------------------------


def test_plant_symbols_are_the_plant_vector_layouts():
    declared = S.plant_symbols()
    layout = list(S.PLANT_VECTOR) + list(S.PLANT_STATE) + list(MODES) + list(S.SAMPLE_INPUT)
    assert len(layout) == len(set(layout)), "a symbol appears twice in the vector layouts"
    assert declared == set(layout)
    names = [s.name for s in layout]
    assert len(names) == len(set(names)), "two declared symbols share a name"
    assert N_PLANT == len(S.PLANT_VECTOR)


def test_sample_input_and_surrogate_widths():
    assert [s.name for s in S.SAMPLE_INPUT] == ["x_d", "v_d", "a_d", "leak1", "leak2", "f_ext"]
    assert [s.name for s in S.SURROGATE_WIDTHS] == [
        "valve_width", "error_width", "tv_width", "effort_width", "law_width"]
    assert S.valve_width in S.SURROGATE_WIDTHS and S.law_width in S.SURROGATE_WIDTHS
    # The widths are tuning-only: no numeric vector of the exact model holds them.
    for c in CONTROLLERS:
        assert not set(S.SURROGATE_WIDTHS) & layout_of(c).declared_symbols(), c


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_declared_symbols_are_the_vector_layouts(controller):
    lay = layout_of(controller)
    declared = lay.declared_symbols()
    layout = (
        list(lay.parameter_vector) + list(S.PLANT_STATE) + list(lay.component_state)
        + list(MODES) + list(S.SAMPLE_INPUT)
    )
    assert len(layout) == len(set(layout)), "a symbol appears twice in the vector layouts"
    assert declared == set(layout)
    names = [s.name for s in layout]
    assert len(names) == len(set(names)), "two declared symbols share a name"
    assert declared >= S.plant_symbols()
    assert lay.n_param == len(lay.parameter_vector)
    assert lay.n_state == 4 + len(lay.component_state)
    assert lay.state_names == tuple(s.name for s in S.PLANT_STATE + lay.component_state)


def test_thesis_component_states_and_slots():
    """The thesis controllers' layouts: ESO states per chamber (chamber 1, then 2), the
    per-chamber b_hat slots, the ESO gains as constants; SMC has no memory."""
    eso = ("z1_1", "z2_1", "u_eso_1", "z1_2", "z2_2", "u_eso_2")
    for c in ESO_CONTROLLERS:
        lay = layout_of(c)
        assert tuple(s.name for s in lay.component_state) == eso, c
        assert {"b_hat_1", "b_hat_2"} <= {s.symbol.name for s in lay.slots}, c
        assert [sym.name for _, _, sym in lay.constants] == ["eso_l1", "eso_l2"], c
        assert lay.record_names[-6:] == eso
    smc = layout_of("smc")
    assert smc.component_state == () and smc.constants == ()
    assert {s.symbol.name for s in smc.slots} == {"eta", "phi", "valve_threshold"}
    for c in THESIS:
        assert layout_of(c).record_names[:12] == (
            "x", "v", "p1", "p2", "x_d", "p1_d", "p2_d", "f_l", "u1", "u2", "mode1", "mode2")


def test_plant_free_symbols_are_declared(model_parts):
    prog, outputs = model_parts["plant_rhs"]
    undeclared = _used(prog, outputs) - S.plant_symbols()
    assert not undeclared, f"plant_rhs uses undeclared symbols {sorted(map(str, undeclared))}"


def test_end_stop_free_symbols_are_declared(model_parts):
    prog, outputs = model_parts["end_stop"]
    assert _used(prog, outputs) <= S.plant_symbols()


@pytest.mark.parametrize("controller,eso_input,form", COMBOS)
def test_controller_free_symbols_are_declared(model_parts, controller, eso_input, form):
    prog, outputs = model_parts[f"controller {controller}/{eso_input}/{form}"]
    declared = layout_of(controller).declared_symbols()
    undeclared = _used(prog, outputs) - declared
    assert not undeclared, (
        f"controller_sample({controller}, {eso_input}, {form}) uses undeclared symbols "
        f"{sorted(map(str, undeclared))}"
    )
    # The outputs are expressed through the program's intermediates and declared symbols only.
    for o in outputs:
        assert sp.sympify(o).free_symbols <= declared | prog.symbols()


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_smooth_flavour_adds_only_surrogate_widths(controller):
    """The tuning surrogate's sample reads the same declared symbols plus smoothing widths."""
    lay = layout_of(controller)
    sample = controller_sample(lay, flavour="smooth")
    extra = _used(sample.program, sample.outputs()) - lay.declared_symbols()
    assert extra <= set(S.SURROGATE_WIDTHS), sorted(map(str, extra))
    assert S.valve_width in extra, "the smoothed relay reads valve_width"


def test_intermediates_do_not_shadow_declared_names(model_parts):
    """An intermediate named like a declared symbol would be a different sympy Symbol with
    the same name: the generated code would silently use the wrong one."""
    all_declared = set().union(*(layout_of(c).declared_symbols() for c in CONTROLLERS))
    declared_names = {s.name for s in all_declared | set(S.SURROGATE_WIDTHS)}
    for part, (prog, _) in model_parts.items():
        names = [s.name for s, _ in prog.assignments]
        assert len(names) == len(set(names)), part
        clash = declared_names & set(names)
        assert not clash, f"{part}: intermediates {sorted(clash)} shadow declared symbols"


def test_derived_definitions_use_primitives_only():
    primitives = set(S.PRIMITIVE.values())
    for sym, definition in S.DERIVED_DEFINITIONS.items():
        extra = definition.free_symbols - primitives
        assert not extra, f"{sym} is defined through non-primitive symbols {extra}"
    assert set(S.DERIVED.values()) == set(S.DERIVED_DEFINITIONS)
    assert list(S.DERIVED) == [s.name for s in S.DERIVED_DEFINITIONS]


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_constant_definitions_use_slots_and_sample_time_only(controller):
    lay = layout_of(controller)
    allowed = {s.symbol for s in lay.slots} | {S.T_s}
    defs = lay.constant_definitions()
    assert set(defs) == {sym for _, _, sym in lay.constants}
    for sym, definition in defs.items():
        assert definition.free_symbols <= allowed, sym


@pytest.mark.parametrize("controller", ESO_CONTROLLERS)
def test_eso_constants_are_the_discrete_eso_gains(controller):
    """The ESO controllers' constants eso_l1, eso_l2 are eso_gains_discrete(omega_o, T_s)."""
    lay = layout_of(controller)
    omega_o = next(s.symbol for s in lay.slots if s.symbol.name == "omega_o")
    l1, l2 = eso_gains_discrete(omega_o, S.T_s)
    defs = {sym.name: d for sym, d in lay.constant_definitions().items()}
    assert set(defs) == {"eso_l1", "eso_l2"}
    assert sp.simplify(defs["eso_l1"] - l1) == 0
    assert sp.simplify(defs["eso_l2"] - l2) == 0


def _slot_example(controller: str, omega_o: float) -> dict[str, float]:
    """Slot name -> a value: the defaults (b_min-like named values as 1e9), omega_o given."""
    out = {}
    for s in layout_of(controller).slots:
        v = s.parameter.default
        out[s.symbol.name] = 1e9 * s.chamber if isinstance(v, str) else float(v)
    if "omega_o" in out:
        out["omega_o"] = omega_o
    return out


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_run_constants_match_their_symbolic_definition(controller):
    """inputs.run_constants computes exactly what the symbolic definition says."""
    lay = layout_of(controller)
    for omega_o, t_s in ((2.5e5, 1e-6), (1.5e3, 1e-6), (2.5e5, 1e-7)):
        slots = _slot_example(controller, omega_o)
        numeric = run_constants(lay, slots, t_s)
        defs = lay.constant_definitions()
        assert set(numeric) == {sym.name for sym in defs}
        subs = {s.symbol: slots[s.symbol.name] for s in lay.slots} | {S.T_s: t_s}
        for sym, definition in defs.items():
            ref = float(definition.subs(subs).evalf(30))
            assert math.isclose(numeric[sym.name], ref, rel_tol=1e-13), sym
    if controller in ESO_CONTROLLERS:  # and they are the discrete ESO gains
        l1, l2 = (float(g) for g in eso_gains_discrete(sp.Float(2.5e5, 30), sp.Float(1e-6, 30)))
        numeric = run_constants(lay, _slot_example(controller, 2.5e5), 1e-6)
        assert math.isclose(numeric["eso_l1"], l1, rel_tol=1e-13)
        assert math.isclose(numeric["eso_l2"], l2, rel_tol=1e-13)


# --- declared -> used --------------------------------------------------------------------------


def _all_used(parts) -> set[sp.Symbol]:
    used: set[sp.Symbol] = set()
    for prog, outputs in parts.values():
        used |= _used(prog, outputs)
    definitions = list(S.DERIVED_DEFINITIONS.values())
    for c in CONTROLLERS:
        definitions += list(layout_of(c).constant_definitions().values())
    for definition in definitions:
        used |= definition.free_symbols
    return used


def _used_by(model_parts, controller: str) -> set[sp.Symbol]:
    """What the loop of ``controller`` reads: plant, end stop, its controller samples and
    derived and component constants."""
    lay = layout_of(controller)
    used: set[sp.Symbol] = set()
    for key in ("plant_rhs", "end_stop"):
        used |= _used(*model_parts[key])
    for e, f in itertools.product(ESO_INPUTS, IMPEDANCE_FORMS):
        used |= _used(*model_parts[f"controller {controller}/{e}/{f}"])
    for definition in S.DERIVED_DEFINITIONS.values():
        used |= definition.free_symbols
    return _with_constants(lay, used)


@pytest.mark.parametrize("symbol", S.PLANT_VECTOR, ids=lambda s: s.name)
def test_parameter_is_used(all_used, symbol):
    """Each entry of the plant parameter vector is read by some model expression or definition."""
    if symbol not in all_used:
        pytest.fail(
            f"{symbol.name} is in PLANT_VECTOR but no model expression or definition uses it"
        )


COMPONENT_ENTRIES = [(c, sym) for c in CONTROLLERS
                     for sym in layout_of(c).parameter_vector[N_PLANT:]
                     + layout_of(c).component_state]


@pytest.mark.parametrize("controller,symbol", COMPONENT_ENTRIES,
                         ids=[f"{c}-{s.name}" for c, s in COMPONENT_ENTRIES])
def test_component_entry_is_used_by_its_loop(model_parts, controller, symbol):
    """Each component slot, constant and state of a layout is read by that loop's model."""
    if symbol not in _used_by(model_parts, controller):
        pytest.fail(f"{symbol.name} is in the layout of {controller} but its model does not "
                    f"use it")


@pytest.mark.parametrize("symbol", S.PLANT_STATE + S.SAMPLE_INPUT + MODES, ids=lambda s: s.name)
def test_state_and_input_is_used(all_used, symbol):
    if symbol not in all_used:
        pytest.fail(f"{symbol.name} is declared but no model expression uses it")


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_each_gain_is_used_by_its_controller(model_parts, controller):
    """Every parameter the controller and driver declare (gain_specs) is read by the loop."""
    used = {s.name for s in _used_by(model_parts, controller)}
    for name, spec in gain_specs(controller).items():
        slots = {f"{name}_1", f"{name}_2"} if spec.per_chamber else {name}
        assert slots <= used, f"gain {name} of {controller} is not used"


def test_gain_usage_per_controller_matches_gain_specs(model_parts):
    """The slot symbols a controller reads are exactly its gains in gain_specs (b_hat ->
    b_hat_1/2), and each chamber's u reads only its own chamber's slots and states."""
    every_slot = set().union(*({s.symbol.name for s in layout_of(c).slots}
                               for c in CONTROLLERS))
    for c in CONTROLLERS:
        lay = layout_of(c)
        expected = _slot_names(c)
        assert {s.symbol.name for s in lay.slots} == expected, c
        prog, outputs = model_parts[f"controller {c}/commanded/printed"]
        used = {s.name for s in _with_constants(lay, _used(prog, outputs))}
        assert used & every_slot == expected, c
        sample = controller_sample(lay)
        for i, u in ((1, sample.u1), (2, sample.u2)):
            own = {s.name for s in _with_constants(lay, _depends(sample.program, u))}
            other = {s.symbol.name for s in lay.slots if s.chamber not in (None, i)}
            other |= {sym.name for _, j, sym in lay.controller_states if j != i}
            assert not own & other, f"{c}: u{i} reads {sorted(own & other)}"
    assert _slot_names("adrc") == {"omega_c", "omega_o", "b_hat_1", "b_hat_2", "valve_threshold"}
    assert _slot_names("eso-smc") == {"omega_o", "p_esmc", "eta", "b_hat_1", "b_hat_2",
                                      "valve_threshold"}
    assert _slot_names("smc") == {"eta", "phi", "valve_threshold"}


# --- primitive names ----------------------------------------------------------------------------


def test_primitive_names_equal_parameters_fields():
    fields = tuple(f.name for f in dataclasses.fields(Parameters))
    assert S.PRIMITIVE_NAMES == fields
    assert tuple(S.PRIMITIVE) == fields
    assert tuple(s.name for s in S.PRIMITIVE.values()) == fields
    assert tuple(s.name for s in S.PLANT_VECTOR[: len(fields)]) == fields
    for c in CONTROLLERS:
        assert layout_of(c).parameter_vector[:N_PLANT] == S.PLANT_VECTOR, c
    assert set(load_preset().parameters.as_dict()) == set(fields)


def test_spec_param_names_are_the_primitives():
    """SPEC section 7 lists the --param names; they are the Parameters fields."""
    spec = {
        "k_tilde", "m_tilde", "b_tilde", "mass", "beta", "f_coulomb", "p_atm", "p_sum",
        "p_supply", "d_piston", "d_rod", "k_gas", "r_gas", "temperature", "c_f", "a_valve",
        "stroke", "x_inact", "k_obj", "x_obj",
    }
    assert set(S.PRIMITIVE_NAMES) == spec


def test_declared_names_are_unique_across_groups():
    groups = [S.PRIMITIVE, S.DERIVED, S.SETTINGS]
    names = [n for g in groups for n in g]
    assert len(names) == len(set(names))
    assert [s.name for s in S.PLANT_VECTOR] == names
    for c in CONTROLLERS:
        lay = layout_of(c)
        slots = [s.symbol.name for s in lay.slots]
        consts = [sym.name for _, _, sym in lay.constants]
        states = [s.name for s in lay.component_state]
        every = names + slots + consts + states
        assert len(every) == len(set(every)), c
        assert [s.name for s in lay.parameter_vector] == names + slots + consts, c
