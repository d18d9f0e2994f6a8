"""Every symbol of the model is declared once, and every declared parameter is used.

"The model" is everything the generated code is built from: the plant right-hand side (its
program and outputs), the end-stop projection, the controller sample of every controller x ESO
input x impedance form, the derived-constant definitions and the definitions of the run
constants (the discrete ESO gains, :func:`pneumodel.symbolic.controllers.eso_gains_discrete`).
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import pytest
import sympy as sp

from pneumodel.parameters import CONTROLLERS, ESO_INPUTS, IMPEDANCE_FORMS, Parameters, load_preset
from pneumodel.simulation.inputs import run_constants
from pneumodel.symbolic import symbols as S
from pneumodel.symbolic.closed_loop import controller_sample
from pneumodel.symbolic.controllers import eso_gains_discrete
from pneumodel.symbolic.plant import end_stop_projection, plant_rhs
from pneumodel.symbolic.program import Program

COMBOS = list(itertools.product(CONTROLLERS, ESO_INPUTS, IMPEDANCE_FORMS))


def _plant() -> tuple[Program, list[sp.Expr]]:
    prog = Program()
    rhs = plant_rhs(*S.PLANT_STATE, S.mode1, S.mode2, S.leak1, S.leak2, prog)
    return prog, list(rhs)


def _used(prog: Program, outputs: list[sp.Expr]) -> set[sp.Symbol]:
    """Free symbols of a program and its outputs, its own intermediates excluded."""
    used = prog.free_symbols()
    for o in outputs:
        used |= sp.sympify(o).free_symbols
    return used - prog.symbols()


def _run_constant_definitions() -> dict[sp.Symbol, sp.Expr]:
    l1, l2 = eso_gains_discrete(S.omega_o, S.T_s)
    return {S.eso_l1: l1, S.eso_l2: l2}


@pytest.fixture(scope="module")
def all_used(model_parts) -> set[sp.Symbol]:
    return _all_used(model_parts)


@pytest.fixture(scope="module")
def model_parts() -> dict[str, tuple[Program, list[sp.Expr]]]:
    parts = {"plant_rhs": _plant(), "end_stop": (Program(), list(end_stop_projection(S.x, S.v)))}
    for c, e, f in COMBOS:
        sample = controller_sample(c, e, f)
        parts[f"controller {c}/{e}/{f}"] = (sample.program, sample.outputs())
    return parts


# --- free symbols -> declared ------------------------------------------------------------------


def test_declared_symbols_are_the_vector_layouts():
    declared = S.declared_symbols()
    layout = (
        list(S.PARAMETER_VECTOR) + list(S.PLANT_STATE) + list(S.CONTROLLER_STATE)
        + [S.mode1, S.mode2] + list(S.SAMPLE_INPUT)
    )
    assert len(layout) == len(set(layout)), "a symbol appears twice in the vector layouts"
    assert declared == set(layout)
    names = [s.name for s in layout]
    assert len(names) == len(set(names)), "two declared symbols share a name"


def test_plant_free_symbols_are_declared(model_parts):
    prog, outputs = model_parts["plant_rhs"]
    undeclared = _used(prog, outputs) - S.declared_symbols()
    assert not undeclared, f"plant_rhs uses undeclared symbols {sorted(map(str, undeclared))}"


def test_end_stop_free_symbols_are_declared(model_parts):
    prog, outputs = model_parts["end_stop"]
    assert _used(prog, outputs) <= S.declared_symbols()


@pytest.mark.parametrize("controller,eso_input,form", COMBOS)
def test_controller_free_symbols_are_declared(model_parts, controller, eso_input, form):
    prog, outputs = model_parts[f"controller {controller}/{eso_input}/{form}"]
    undeclared = _used(prog, outputs) - S.declared_symbols()
    assert not undeclared, (
        f"controller_sample({controller}, {eso_input}, {form}) uses undeclared symbols "
        f"{sorted(map(str, undeclared))}"
    )
    # The outputs are expressed through the program's intermediates and declared symbols only.
    for o in outputs:
        assert sp.sympify(o).free_symbols <= S.declared_symbols() | prog.symbols()


def test_intermediates_do_not_shadow_declared_names(model_parts):
    """An intermediate named like a declared symbol would be a different sympy Symbol with
    the same name: the generated code would silently use the wrong one."""
    declared_names = {s.name for s in S.declared_symbols()}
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


def test_run_constant_definitions_use_gains_and_settings_only():
    allowed = set(S.GAINS.values()) | set(S.SETTINGS.values())
    defs = _run_constant_definitions()
    assert set(defs) == set(S.RUN_CONSTANTS.values())
    for sym, definition in defs.items():
        assert definition.free_symbols <= allowed, sym


def test_run_constants_match_their_symbolic_definition():
    """inputs.run_constants computes exactly what the symbolic definition says."""
    for omega_o, t_s in ((2.5e5, 1e-6), (1.5e3, 1e-6), (2.5e5, 1e-7)):
        numeric = run_constants(omega_o, t_s)
        for sym, definition in _run_constant_definitions().items():
            ref = float(definition.subs({S.omega_o: omega_o, S.T_s: t_s}).evalf(30))
            assert math.isclose(numeric[sym.name], ref, rel_tol=1e-13), sym


# --- declared -> used --------------------------------------------------------------------------


def _all_used(parts) -> set[sp.Symbol]:
    used: set[sp.Symbol] = set()
    for prog, outputs in parts.values():
        used |= _used(prog, outputs)
    for definition in (*S.DERIVED_DEFINITIONS.values(), *_run_constant_definitions().values()):
        used |= definition.free_symbols
    return used


@pytest.mark.parametrize("symbol", S.PARAMETER_VECTOR, ids=lambda s: s.name)
def test_parameter_is_used(all_used, symbol):
    """Each entry of the parameter vector is read by some model expression or definition."""
    if symbol not in all_used:
        pytest.fail(
            f"{symbol.name} is in PARAMETER_VECTOR but no model expression or definition uses it"
        )


@pytest.mark.parametrize("symbol", S.PLANT_STATE + S.CONTROLLER_STATE + S.SAMPLE_INPUT
                         + (S.mode1, S.mode2), ids=lambda s: s.name)
def test_state_and_input_is_used(all_used, symbol):
    if symbol not in all_used:
        pytest.fail(f"{symbol.name} is declared but no model expression uses it")


@pytest.mark.parametrize("gain", list(S.GAINS.values()), ids=lambda s: s.name)
def test_each_gain_is_used_by_some_controller(model_parts, gain):
    users = []
    for c in CONTROLLERS:
        for e, f in itertools.product(ESO_INPUTS, IMPEDANCE_FORMS):
            prog, outputs = model_parts[f"controller {c}/{e}/{f}"]
            used = _used(prog, outputs)
            # The ESO gains are run constants defined through omega_o.
            for rc, definition in _run_constant_definitions().items():
                if rc in used:
                    used |= definition.free_symbols
            if gain in used:
                users.append(c)
    assert users, f"gain {gain.name} is used by no controller"


def test_gain_usage_per_controller_matches_gain_specs(model_parts):
    """The symbols a controller reads are exactly its gains in GAIN_SPECS (b_hat -> b_hat1/2)."""
    from pneumodel.parameters import GAIN_SPECS

    for c in CONTROLLERS:
        expected = set()
        for name in GAIN_SPECS[c]:
            expected |= {S.b_hat1, S.b_hat2} if name == "b_hat" else {S.GAINS[name]}
        prog, outputs = model_parts[f"controller {c}/commanded/printed"]
        used = _used(prog, outputs)
        for rc, definition in _run_constant_definitions().items():
            if rc in used:
                used |= definition.free_symbols
        assert used & set(S.GAINS.values()) == expected, c


# --- primitive names ----------------------------------------------------------------------------


def test_primitive_names_equal_parameters_fields():
    fields = tuple(f.name for f in dataclasses.fields(Parameters))
    assert S.PRIMITIVE_NAMES == fields
    assert tuple(S.PRIMITIVE) == fields
    assert tuple(s.name for s in S.PRIMITIVE.values()) == fields
    assert tuple(s.name for s in S.PARAMETER_VECTOR[: len(fields)]) == fields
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
    groups = [S.PRIMITIVE, S.DERIVED, S.GAINS, S.SETTINGS, S.RUN_CONSTANTS]
    names = [n for g in groups for n in g]
    assert len(names) == len(set(names))
    assert [s.name for s in S.PARAMETER_VECTOR] == names
