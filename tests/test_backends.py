"""Backend agreement: sympy (mpmath, 30 digits) == casadi VM == compiled C, to 1e-12.

One symbolic model, three ways to evaluate it:

(a) the sympy reference, :meth:`Program.evaluate` semantics with ``modules="mpmath"`` at
    ``mp.dps = 30`` (the inputs are converted to ``mpf`` exactly);
(b) the casadi VM functions of :mod:`pneumodel.codegen.functions`;
(c) the same functions compiled with :func:`pneumodel.codegen.compile.build` and called both
    through ``casadi.external`` and through :class:`~pneumodel.codegen.compile.NativeCaller`.

Every registered controller is checked (with the default valve driver), each in its own
:class:`~pneumodel.symbolic.layout.Layout` (parameter vector, component states, record).

Tolerance (all comparisons): ``|got - ref| <= RTOL |ref| + ATOL_j`` with ``RTOL = 1e-12`` and,
per output component j, ``ATOL_j = 1e-12 * max(1, max_k |ref_kj|)`` over the sample points k.
The absolute part is scaled to the magnitude of that output because several outputs are small
differences of large terms (dp/dt ~ 1e10 Pa/s out of kRT/V mdot - k p dV/V, the ADRC u out of
-z2 + w_c (P_D - z1)); an output that cancels to 0 at one point still carries the rounding of
its large terms. Valve modes are compared exactly.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import casadi as ca
import mpmath
import numpy as np
import pytest
import sympy as sp

from pneumodel.codegen.compile import BuildResult, NativeCaller, build
from pneumodel.codegen.functions import (
    N_INPUT,
    N_PLANT,
    UNROLL_MAX,
    ModelOptions,
    chunk_function,
    controller_function,
    layout_of,
    model_fingerprint,
    plant_rhs_function,
    rk4_substep,
    step_function,
)
from pneumodel.codegen.sympy_to_casadi import UnsupportedExpression, to_casadi
from pneumodel.components import controllers
from pneumodel.parameters import ESO_INPUTS, IMPEDANCE_FORMS, load_preset
from pneumodel.simulation.inputs import initial_state, parameter_vector, sample_inputs
from pneumodel.simulation.scenarios import SCENARIOS
from pneumodel.symbolic import symbols as S
from pneumodel.symbolic.closed_loop import controller_sample
from pneumodel.symbolic.plant import end_stop_projection, plant_rhs
from pneumodel.symbolic.program import Program

RTOL = 1e-12
ATOL_FACTOR = 1e-12
DPS = 30
N_RANDOM = 50
SEED = 20240601
CONTROLLERS = tuple(controllers())
COMBOS = list(itertools.product(CONTROLLERS, ESO_INPUTS, IMPEDANCE_FORMS))

PRESET = load_preset()
SCENARIO = SCENARIOS["contact"]  # wall_on = 1: points with x > x_obj = 0.08 m touch the wall
# The plant of the contact scenario (its wall's x_obj and k_obj; the thesis preset has the same).
PAR = dataclasses.replace(PRESET.parameters, **SCENARIO.plant_overrides())
SUBSTEPS = PRESET.simulation.substeps
assert SUBSTEPS is not None and SUBSTEPS <= UNROLL_MAX  # the thesis preset sets 2 (inlined)
#: RK4 substeps per sample beyond UNROLL_MAX: the loop (mapaccum) in the generated code.
LOOPED = 2 * UNROLL_MAX


def _pvec(controller: str, scenario=SCENARIO) -> np.ndarray:
    return parameter_vector(layout_of(controller), PAR, PRESET.gains[controller].as_dict(),
                            PRESET.simulation, scenario)


def _plant_p(controller: str = "adrc", scenario=SCENARIO) -> np.ndarray:
    """The plant part of the parameter vector (what plant_rhs_function takes)."""
    return _pvec(controller, scenario)[:N_PLANT]


# --- the sympy reference ------------------------------------------------------------------------


class Reference:
    """:meth:`Program.evaluate` with each assignment lambdified once instead of on every call.

    Same semantics (assignments in order, each lambdified with its free symbols sorted by name,
    ``modules="mpmath"``); ``test_cached_reference_equals_program_evaluate`` checks that the
    results are identical to ``Program.evaluate``.
    """

    def __init__(self, program: Program, outputs: list[sp.Expr]) -> None:
        self.program, self.outputs = program, [sp.sympify(o) for o in outputs]
        self._steps = [(sym, *self._lambdify(e)) for sym, e in program.assignments]
        self._outs = [self._lambdify(o) for o in self.outputs]

    @staticmethod
    def _lambdify(expr: sp.Expr):
        args = sorted(expr.free_symbols, key=lambda s: s.name)
        return args, sp.lambdify(args, expr, modules="mpmath")

    def __call__(self, values: dict) -> list:
        env = dict(values)
        for sym, args, fn in self._steps:
            env[sym] = fn(*(env[a] for a in args))
        return [fn(*(env[a] for a in args)) for args, fn in self._outs]


def _mpf(values) -> list:
    return [mpmath.mpf(float(v)) for v in values]


@pytest.fixture(autouse=True)
def _mp_precision():
    with mpmath.workdps(DPS):
        yield


def _plant_reference() -> Reference:
    prog = Program()
    rhs = plant_rhs(*S.PLANT_STATE, S.mode1, S.mode2, S.leak1, S.leak2, prog, S.f_ext)
    return Reference(prog, list(rhs))


PLANT_REF = _plant_reference()
END_STOP_REF = Reference(Program(), list(end_stop_projection(S.x, S.v)))
CTRL_REF: dict[tuple[str, str, str], Reference] = {}
HELD = (S.leak1, S.leak2, S.f_ext)  # the plant's held inputs (plant_rhs_function's inp)


def _controller_reference(combo) -> Reference:
    if combo not in CTRL_REF:
        controller, eso_input, form = combo
        sample = controller_sample(layout_of(controller), eso_input, form)
        CTRL_REF[combo] = Reference(sample.program, sample.outputs())
    return CTRL_REF[combo]


def _env(p, s=None, c=None, w=None, modes=None, inp=None, layout=None) -> dict:
    """Symbol -> mpf; ``p`` is the plant part (layout None) or ``layout``'s whole vector."""
    vector = S.PLANT_VECTOR if layout is None else layout.parameter_vector
    assert len(p) == len(vector)
    env = dict(zip(vector, _mpf(p)))
    if s is not None:
        env.update(zip(S.PLANT_STATE, _mpf(s)))
    if c is not None:
        assert len(c) == len(layout.component_state)
        env.update(zip(layout.component_state, _mpf(c)))
    if w is not None:
        assert len(w) == len(S.SAMPLE_INPUT)
        env.update(zip(S.SAMPLE_INPUT, _mpf(w)))
    if modes is not None:
        env.update(zip((S.mode1, S.mode2), _mpf(modes)))
    if inp is not None:
        env.update(zip(HELD, _mpf(inp)))
    return env


def ref_plant(s, modes, inp, p_plant) -> list:
    return PLANT_REF(_env(p_plant, s=s, modes=modes, inp=inp))


def ref_controller(combo, s, c, w, p) -> tuple[list, list]:
    """(next component state, rec_ctrl = (p1_d, p2_d, f_load, u1, u2, mode1, mode2))."""
    layout = layout_of(combo[0])
    out = _controller_reference(combo)(_env(p, s=s, c=c, w=w, layout=layout))
    nc = len(layout.component_state)
    assert len(out) == nc + 7
    return out[:nc], out[nc:]


def ref_step(combo, substeps, X, w, p) -> tuple[list, list]:
    """Controller sample + ``substeps`` RK4 steps with end-stop projection, in mpmath."""
    c_next, rec_ctrl = ref_controller(combo, X[:4], X[4:], w, p)
    modes, inp = rec_ctrl[5:7], _mpf(w[3:6])
    env_p = dict(zip(S.PLANT_VECTOR, _mpf(p[:N_PLANT])))
    h = env_p[S.T_s] / substeps
    s0 = _mpf(X[:4])

    def f(state):
        env = dict(env_p)
        env.update(zip(S.PLANT_STATE, state))
        env.update({S.mode1: modes[0], S.mode2: modes[1]})
        env.update(zip(HELD, inp))
        return PLANT_REF(env)

    s = list(s0)
    for _ in range(substeps):
        k1 = f(s)
        k2 = f([a + h / 2 * b for a, b in zip(s, k1)])
        k3 = f([a + h / 2 * b for a, b in zip(s, k2)])
        k4 = f([a + h * b for a, b in zip(s, k3)])
        s = [a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
             for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)]
        env = dict(env_p)
        env.update({S.x: s[0], S.v: s[1]})
        s[0], s[1] = END_STOP_REF(env)
    # rec = (x, v, p1, p2, x_d, p1_d, p2_d, f_l, u1, u2, mode1, mode2, *component_state_next)
    rec = [*s0, mpmath.mpf(float(w[0])), *rec_ctrl, *c_next]
    return [*s, *c_next], rec


# --- sample points ------------------------------------------------------------------------------


def _rng(tag: str) -> np.random.Generator:
    return np.random.default_rng([SEED, sum(map(ord, tag))])


def plant_points(rng: np.random.Generator, n: int = N_RANDOM):
    """(s, modes, inp) tuples, inp = (leak1, leak2, f_ext): random physical states plus
    hand-picked flow-law corners."""
    L, pa, ps = PAR.stroke, PAR.p_atm, PAR.p_supply
    pts = []
    for _ in range(n):
        s = [rng.uniform(0.0, L), rng.uniform(-2.0, 2.0),
             rng.uniform(0.9 * pa, 1.1 * ps), rng.uniform(0.9 * pa, 1.1 * ps)]
        inp = [*rng.choice([0.0, -2.0], 2), rng.choice([0.0, rng.uniform(-50.0, 50.0)])]
        pts.append((s, list(rng.choice([-1.0, 0.0, 1.0], 2)), inp))
    # Equal pressures (ratio exactly 1), the linear segment, the subsonic range, choked flow,
    # the wall boundary, v = 0, reverse flow (p > P_s charging, p < P_atm exhausting).
    pts += [
        ([0.05, 0.0, ps, pa], [1.0, -1.0], [0.0, 0.0, 0.0]),
        ([0.09, 0.5, ps * (1 - 4e-4), pa * (1 + 3e-4)], [1.0, -1.0], [0.0, -2.0, 0.0]),
        ([PAR.x_obj, -0.3, 0.6 * ps, pa / 0.6], [1.0, -1.0], [-2.0, 0.0, 20.0]),
        ([0.1, 1.5, 0.3 * ps, 0.9 * ps], [1.0, -1.0], [0.0, 0.0, -35.0]),
        ([0.12, -1.0, 1.05 * ps, 0.95 * pa], [1.0, -1.0], [0.0, 0.0, 0.0]),
        ([0.02, 2.0, 4e5, 4e5], [0.0, 0.0], [-2.0, -2.0, 10.0]),
    ]
    return pts


#: Ranges of random component states by unit (initial "pressure": a chamber pressure).
_STATE_RANGES = {"Pa": (0.9, 1.1), "Pa/s": (-2e10, 2e10), "kg/s": (-3.0, 3.0)}


def _component_state(layout, rng: np.random.Generator) -> list[float]:
    pa, ps = PAR.p_atm, PAR.p_supply
    out = []
    for st, _, _ in layout.controller_states + layout.driver_states:
        if st.initial == "pressure" or st.unit == "Pa":
            out.append(rng.uniform(0.9 * pa, 1.1 * ps))
        else:
            out.append(rng.uniform(*_STATE_RANGES.get(st.unit, (-1.0, 1.0))))
    return out


def controller_points(controller: str, rng: np.random.Generator, n: int = N_RANDOM):
    """(s, c, w) tuples with component states and references in physical ranges."""
    layout = layout_of(controller)
    out = []
    for s, _, inp in plant_points(rng, n):
        c = _component_state(layout, rng)
        w = [rng.uniform(0.0, PAR.stroke), rng.uniform(-1.0, 1.0), rng.uniform(-50.0, 50.0),
             *inp]
        out.append((s, c, w))
    return out


# --- comparison ---------------------------------------------------------------------------------


def _as_array(rows) -> np.ndarray:
    return np.array([[float(v) for v in row] for row in rows], dtype=float)


def assert_agree(got, ref, what: str, exact_columns=()) -> float:
    """Assert the tolerance of the module docstring; return max |got - ref| / (rtol-scale)."""
    got, ref = _as_array(got), _as_array(ref)
    assert got.shape == ref.shape, what
    assert np.all(np.isfinite(ref)), f"{what}: non-finite reference"
    assert np.all(np.isfinite(got)), f"{what}: non-finite result"
    atol = ATOL_FACTOR * np.maximum(1.0, np.max(np.abs(ref), axis=0))
    bound = RTOL * np.abs(ref) + atol
    err = np.abs(got - ref)
    bad = np.argwhere(err > bound)
    assert bad.size == 0, (
        f"{what}: {len(bad)} entries out of tolerance, first at point {bad[0][0]}, "
        f"component {bad[0][1]}: got {got[tuple(bad[0])]!r}, ref {ref[tuple(bad[0])]!r}"
    )
    for j in exact_columns:
        assert np.array_equal(got[:, j], ref[:, j]), f"{what}: component {j} differs"
    return float(np.max(err / bound))


def _dm(x) -> np.ndarray:
    return np.asarray(x, dtype=float).ravel()


def _mode_columns(controller: str) -> tuple[int, int]:
    """Columns of mode1, mode2 in [*c_next, *rec_ctrl] of the controller function."""
    nc = len(layout_of(controller).component_state)
    return nc + 5, nc + 6


def _record_modes(options: ModelOptions) -> tuple[int, int]:
    names = options.layout.record_names
    return names.index("mode1"), names.index("mode2")


# --- the layouts ---------------------------------------------------------------------------------


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_function_signatures_follow_the_layout(controller):
    """The generated functions take and return vectors of the lengths the layout declares."""
    layout = layout_of(controller)
    options = ModelOptions(controller)
    nc = len(layout.component_state)
    assert layout.parameter_vector[:N_PLANT] == S.PLANT_VECTOR
    assert layout.n_state == 4 + nc == len(layout.state_names)
    assert N_INPUT == len(S.SAMPLE_INPUT) == 6
    assert _pvec(controller).shape == (layout.n_param,)
    f = plant_rhs_function()
    assert [f.size_in(i) for i in range(4)] == [(4, 1), (2, 1), (3, 1), (N_PLANT, 1)]
    fn = controller_function(options)
    assert [fn.size_in(i) for i in range(4)] == [(4, 1), (nc, 1), (6, 1), (layout.n_param, 1)]
    assert [fn.size_out(i) for i in range(2)] == [(nc, 1), (7, 1)]
    for o in (options, ModelOptions(controller, substeps=LOOPED)):
        step = step_function(o)
        assert [step.size_in(i) for i in range(3)] == [
            (layout.n_state, 1), (6, 1), (layout.n_param, 1)]
        assert [step.size_out(i) for i in range(2)] == [
            (layout.n_state, 1), (len(layout.record_names), 1)]
    assert layout.record_names[len(layout.record_names) - nc:] == tuple(
        s.name for s in layout.component_state)


# --- (a) vs (b): sympy reference vs casadi VM ---------------------------------------------------


def test_cached_reference_equals_program_evaluate():
    """The cached evaluator of this module is Program.evaluate, value for value."""
    p = _plant_p()
    rng = _rng("identity")
    for s, modes, inp in plant_points(rng, 3)[:3]:
        values = _env(p, s=s, modes=modes, inp=inp)
        assert PLANT_REF(values) == PLANT_REF.program.evaluate(PLANT_REF.outputs, values, "mpmath")
    for combo in (("adrc", "delivered", "printed"), ("smc", "commanded", "passive")):
        ref = _controller_reference(combo)
        for s, c, w in controller_points(combo[0], rng, 2)[:2]:
            values = _env(_pvec(combo[0]), s=s, c=c, w=w, layout=layout_of(combo[0]))
            assert ref(values) == ref.program.evaluate(ref.outputs, values, "mpmath")


def test_reference_is_high_precision():
    """The reference really runs in mpmath (not float), so it is a 30-digit reference."""
    s, modes, inp = plant_points(_rng("prec"), 1)[0]
    out = ref_plant(s, modes, inp, _plant_p())
    assert all(isinstance(v, mpmath.mpf) for v in out[1:])


def test_math_module_reference_agrees():
    """Program.evaluate with modules="math" (double precision) gives the same numbers."""
    p = _plant_p()
    pts = plant_points(_rng("math"), 5)
    ref, got = [], []
    for s, modes, inp in pts:
        ref.append(ref_plant(s, modes, inp, p))
        values = {**dict(zip(S.PLANT_VECTOR, map(float, p))),
                  **dict(zip(S.PLANT_STATE, s)), S.mode1: modes[0], S.mode2: modes[1],
                  **dict(zip(HELD, inp))}
        got.append(PLANT_REF.program.evaluate(PLANT_REF.outputs, values, modules="math"))
    assert_agree(got, ref, "plant_rhs math vs mpmath")


def test_plant_rhs_vm_matches_sympy():
    f = plant_rhs_function()
    p = _plant_p()
    pts = plant_points(_rng("plant"))
    assert sum(s[0] > PAR.x_obj for s, _, _ in pts) >= 10, "too few points in contact"
    assert sum(inp[2] != 0.0 for _, _, inp in pts) >= 10, "too few points with an f_ext"
    ref = [ref_plant(s, m, inp, p) for s, m, inp in pts]
    got = [_dm(f(s, m, inp, p)) for s, m, inp in pts]
    assert_agree(got, ref, "plant_rhs VM")


def test_plant_rhs_wall_leak_and_load_matter():
    """Guard against a vacuous comparison: the wall term, the leak and the external force
    change the result."""
    f = plant_rhs_function()
    p_wall = _plant_p()
    p_free = _plant_p(scenario=SCENARIOS["free"])
    s = [0.1, 0.0, 4e5, 4e5]
    a_wall = _dm(f(s, [0, 0], [0, 0, 0], p_wall))[1]
    a_free = _dm(f(s, [0, 0], [0, 0, 0], p_free))[1]
    expected = -PAR.k_obj * (0.1 - PAR.x_obj) / PAR.mass
    assert math.isclose(a_wall - a_free, expected, rel_tol=1e-12)
    dp_leak = _dm(f(s, [0, 0], [-2, 0, 0], p_wall))[2] - _dm(f(s, [0, 0], [0, 0, 0], p_wall))[2]
    kRT, A1 = PAR.k_gas * PAR.r_gas * PAR.temperature, math.pi * PAR.d_piston**2 / 4
    assert math.isclose(dp_leak, -2 * kRT / (A1 * (0.1 + PAR.x_inact)), rel_tol=1e-12)
    # An external force of 30 N on the rod (positive opposes extension, like the wall).
    a_load = _dm(f(s, [0, 0], [0, 0, 30.0], p_free))[1]
    assert math.isclose(a_load - a_free, -30.0 / PAR.mass, rel_tol=1e-12)


@pytest.mark.parametrize("controller,eso_input,form", COMBOS)
def test_controller_vm_matches_sympy(controller, eso_input, form):
    combo = (controller, eso_input, form)
    fn = controller_function(ModelOptions(*combo))
    p = _pvec(controller)
    pts = controller_points(controller, _rng("ctrl" + "".join(combo)))
    ref, got = [], []
    for s, c, w in pts:
        c_ref, rec_ref = ref_controller(combo, s, c, w, p)
        c_next, rec = fn(s, c, w, p)
        ref.append([*c_ref, *rec_ref])
        got.append([*_dm(c_next), *_dm(rec)])
    # [c_next..., p1_d, p2_d, f_load, u1, u2, mode1, mode2]: modes compared exactly.
    m1, m2 = _mode_columns(controller)
    assert_agree(got, ref, f"controller {combo} VM", exact_columns=(m1, m2))
    modes = _as_array(ref)[:, m1:m2 + 1]
    assert {-1.0, 1.0} <= set(modes.ravel()), "the sample points exercise both valve actions"


STEP_OPTIONS = [ModelOptions(c, substeps=SUBSTEPS) for c in CONTROLLERS] + [
    ModelOptions("eso-smc", "delivered", "passive", substeps=3),
    # more than UNROLL_MAX substeps: the plant steps run as a loop in the generated code
    ModelOptions("adrc", "delivered", "printed", substeps=LOOPED),
]


@pytest.mark.parametrize("options", STEP_OPTIONS, ids=lambda o: o.tag())
def test_step_vm_matches_sympy(options):
    combo = (options.controller, options.eso_input, options.impedance_form)
    fn = step_function(options)
    p = _pvec(options.controller)
    pts = controller_points(options.controller, _rng("step" + options.tag()), 25)
    ref_x, ref_r, got_x, got_r = [], [], [], []
    for s, c, w in pts:
        X = [*s, *c]
        xr, rr = ref_step(combo, options.substeps, X, w, p)
        xg, rg = fn(X, w, p)
        ref_x.append(xr)
        ref_r.append(rr)
        got_x.append(_dm(xg))
        got_r.append(_dm(rg))
    assert_agree(got_x, ref_x, f"step {options.tag()} X_next")
    assert_agree(got_r, ref_r, f"step {options.tag()} record",
                 exact_columns=_record_modes(options))


def _unrolled_step(options: ModelOptions) -> ca.Function:
    """The step of ``options`` built by hand: the controller function, then ``substeps`` calls
    of rk4_substep in SX (every plant step inlined, whatever their number)."""
    layout = options.layout
    X = ca.SX.sym("X", layout.n_state)
    w, p = ca.SX.sym("w", N_INPUT), ca.SX.sym("p", layout.n_param)
    s, c = X[0:4], X[4:]
    c_next, rec_ctrl = controller_function(options)(s, c, w, p)
    h = p[layout.parameter_vector.index(S.T_s)] / options.substeps
    for _ in range(options.substeps):
        s = rk4_substep(s, rec_ctrl[5:7], w[3:6], p, h)
    rec = ca.vertcat(X[0:4], w[0], rec_ctrl, c_next)
    return ca.Function("unrolled", [X, w, p], [ca.vertcat(s, c_next), rec])


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_looped_substeps_equal_unrolled_rk4(controller):
    """step_function with more than UNROLL_MAX substeps (a mapaccum loop) is the same scheme as
    ``substeps`` unrolled RK4 steps with end-stop projection, to round-off."""
    options = ModelOptions(controller, substeps=LOOPED)
    assert options.substeps > UNROLL_MAX
    looped = step_function(options)
    assert looped.class_name() == "MXFunction", "more than UNROLL_MAX substeps run as a loop"
    unrolled = _unrolled_step(options)
    p = _pvec(controller)
    pts = controller_points(controller, _rng("loop" + controller), 30)
    got_x, got_r, ref_x, ref_r = [], [], [], []
    for s, c, w in pts:
        X = [*s, *c]
        a_x, a_r = looped(X, w, p)
        b_x, b_r = unrolled(X, w, p)
        got_x.append(_dm(a_x))
        got_r.append(_dm(a_r))
        ref_x.append(_dm(b_x))
        ref_r.append(_dm(b_r))
    assert_agree(got_x, ref_x, f"looped vs unrolled {controller} X_next")
    assert_agree(got_r, ref_r, f"looped vs unrolled {controller} record",
                 exact_columns=_record_modes(options))
    # Non-vacuous: the substeps move the pressures (by more than 1 Pa somewhere).
    moved = np.array(ref_x)[:, 2:4] - np.array([s[2:4] for s, _, _ in pts])
    assert np.max(np.abs(moved)) > 1.0


# --- (b) vs (c): compiled ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def compiled(tmp_path_factory):
    """Build every function once into a fresh cache directory (PNEUMODEL_CACHE_DIR)."""
    cache = tmp_path_factory.mktemp("pneumodel-cache")
    fns = {"plant": (plant_rhs_function(), model_fingerprint(ModelOptions("adrc")) + "/plant")}
    for combo in COMBOS:
        options = ModelOptions(*combo)
        fns[combo] = (controller_function(options), model_fingerprint(options))
    for o in STEP_OPTIONS:
        fns[o] = (step_function(o), model_fingerprint(o))
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PNEUMODEL_CACHE_DIR", str(cache))
        built = {k: build(fn, fp) for k, (fn, fp) in fns.items()}
        rebuilt = build(*fns["plant"])
    return {"cache": cache, "built": built, "vm": {k: fn for k, (fn, _) in fns.items()},
            "rebuilt": rebuilt}


@pytest.mark.codegen
def test_build_compiles_into_the_cache_dir(compiled):
    for key, result in compiled["built"].items():
        assert isinstance(result, BuildResult)
        assert result.origin == "compiled", key
        assert result.path is not None and result.path.is_relative_to(compiled["cache"]), key
        assert result.path.exists()
    assert compiled["rebuilt"].origin == "cache"
    assert compiled["rebuilt"].path == compiled["built"]["plant"].path


def _three_ways(compiled, key, inputs):
    """(VM outputs, casadi.external outputs, NativeCaller outputs) as flat numpy arrays."""
    vm = compiled["vm"][key]
    result = compiled["built"][key]
    native = NativeCaller(result.function, result.path)
    a = [_dm(o) for o in vm(*inputs)] if vm.n_out() > 1 else [_dm(vm(*inputs))]
    ext = result.function(*inputs)
    b = [_dm(o) for o in ext] if result.function.n_out() > 1 else [_dm(ext)]
    c = [o.ravel(order="F").copy() for o in native(*inputs)]
    return np.concatenate(a), np.concatenate(b), np.concatenate(c)


@pytest.mark.codegen
def test_plant_rhs_compiled_matches_vm_and_sympy(compiled):
    p = _plant_p()
    pts = plant_points(_rng("plant"))
    vm, ext, nat, ref = [], [], [], []
    for s, m, inp in pts:
        a, b, c = _three_ways(compiled, "plant", (s, m, inp, p))
        vm.append(a)
        ext.append(b)
        nat.append(c)
        ref.append(ref_plant(s, m, inp, p))
    assert_agree(ext, vm, "plant_rhs external vs VM")
    assert_agree(nat, vm, "plant_rhs NativeCaller vs VM")
    assert_agree(nat, ref, "plant_rhs NativeCaller vs sympy")


@pytest.mark.codegen
@pytest.mark.parametrize("controller,eso_input,form", COMBOS)
def test_controller_compiled_matches_vm_and_sympy(compiled, controller, eso_input, form):
    combo = (controller, eso_input, form)
    p = _pvec(controller)
    pts = controller_points(controller, _rng("ctrl" + "".join(combo)), 20)
    vm, ext, nat, ref = [], [], [], []
    for s, c, w in pts:
        a, b, n = _three_ways(compiled, combo, (s, c, w, p))
        vm.append(a)
        ext.append(b)
        nat.append(n)
        c_ref, rec_ref = ref_controller(combo, s, c, w, p)
        ref.append([*c_ref, *rec_ref])
    modes = _mode_columns(controller)
    assert_agree(ext, vm, f"{combo} external vs VM", exact_columns=modes)
    assert_agree(nat, vm, f"{combo} NativeCaller vs VM", exact_columns=modes)
    assert_agree(nat, ref, f"{combo} NativeCaller vs sympy", exact_columns=modes)


@pytest.mark.codegen
@pytest.mark.parametrize("options", STEP_OPTIONS, ids=lambda o: o.tag())
def test_step_compiled_matches_vm(compiled, options):
    p = _pvec(options.controller)
    pts = controller_points(options.controller, _rng("step" + options.tag()), 25)
    vm, ext, nat = [], [], []
    for s, c, w in pts:
        a, b, n = _three_ways(compiled, options, ([*s, *c], w, p))
        vm.append(a)
        ext.append(b)
        nat.append(n)
    assert_agree(ext, vm, f"step {options.tag()} external vs VM")
    assert_agree(nat, vm, f"step {options.tag()} NativeCaller vs VM")


CHUNK_N = 2000


@pytest.mark.codegen
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_chunk_compiled_matches_vm(tmp_path, monkeypatch, controller):
    """2000 chained samples (controller + RK4 substeps) from the thesis initial state of the
    contact scenario: compiled == VM per record component, relative to the component's
    magnitude over the chunk: max_k |a_jk - b_jk| <= 1e-12 max(1e-300, max_k |b_jk|)."""
    monkeypatch.setenv("PNEUMODEL_CACHE_DIR", str(tmp_path))
    options = ModelOptions.from_settings(controller, PRESET.simulation)
    assert options.substeps == SUBSTEPS
    layout = options.layout
    names = layout.record_names
    fn = chunk_function(options, CHUNK_N)
    result = build(fn, model_fingerprint(options))
    assert result.origin == "compiled" and result.path.is_relative_to(tmp_path)
    p = _pvec(controller)
    X0 = initial_state(layout, PAR, SCENARIO)
    assert X0.shape == (layout.n_state,)
    W = sample_inputs(SCENARIO, np.arange(CHUNK_N) * PRESET.simulation.sample_time)
    assert W.shape == (N_INPUT, CHUNK_N)
    x_vm, r_vm = (np.asarray(o) for o in fn(X0, W, p))
    x_ext, r_ext = (np.asarray(o) for o in result.function(X0, W, p))
    x_nat, r_nat = (o.copy() for o in NativeCaller(result.function, result.path)(X0, W, p))
    assert r_vm.shape == (len(names), CHUNK_N)
    assert np.all(np.isfinite(r_vm))
    # The chunk does something: the piston moves and chamber 1 is charged.
    assert abs(r_vm[0, -1] - r_vm[0, 0]) > 1e-6
    assert np.ptp(r_vm[names.index("p1")]) > 1e4
    for got in (r_ext, r_nat):
        scale = np.maximum(np.max(np.abs(r_vm), axis=1, keepdims=True), 1e-300)
        rel = np.max(np.abs(got - r_vm) / scale, axis=1)
        assert np.all(rel <= 1e-12), dict(zip(names, rel))
    for got in (x_ext, x_nat):
        x_vm_flat, got_flat = x_vm.ravel(), got.ravel()
        assert np.all(np.abs(got_flat - x_vm_flat) <= 1e-12 * np.maximum(np.abs(x_vm_flat), 1.0))


# --- the sympy -> casadi converter ---------------------------------------------------------------

_a, _b = sp.symbols("a b", real=True)
_ca_a, _ca_b = ca.SX.sym("a"), ca.SX.sym("b")

TRICKY: dict[str, sp.Expr] = {
    "piecewise3": sp.Piecewise(
        (_a**2, _a < -1), (sp.sin(_a) * _b, _a <= 1), (sp.exp(-_a) + _b, True)
    ),
    "sign_abs": sp.sign(_a) * sp.Abs(_b) + sp.sign(_b - _a),
    "min_max": sp.Min(_a, _b, sp.Rational(1, 2)) + 3 * sp.Max(_a, -_b),
    "cbrt_abs": sp.Abs(_a) ** sp.Rational(1, 3) - sp.Abs(_a * _b) ** sp.Rational(2, 3),
    "neg_powers": (_a**2 + 1) ** -2 + _b / (_a**2 + sp.Rational(1, 4)) ** 3,
    "ite": sp.Piecewise((_a - _b, sp.ITE(_a > 0, _b > 0, _a < _b)), (_b**2, True)),
    "heaviside": sp.Heaviside(_a) + 2 * sp.Heaviside(_b, 1) + sp.Heaviside(_a - _b, 0),
    "logic": sp.Piecewise(
        (1, sp.And(_a > 0, _b < 0)), (2, sp.Or(_a < -1, sp.Not(_b > 1))), (_a * _b, True)
    ),
    "sqrt_pow": sp.sqrt(_a**2 + 1) + (_b**2 + 2) ** sp.Rational(-1, 2) + (_a**2 + 1) ** _b,
}


def _converter_points():
    rng = _rng("converter")
    pts = [tuple(rng.uniform(-3, 3, 2)) for _ in range(40)]
    specials = [0.0, 1.0, -1.0, 0.5, -0.5, 2.0]
    pts += [(u, w) for u in specials for w in specials]  # boundaries, ties, zeros
    return pts


@pytest.mark.parametrize("name", list(TRICKY))
def test_to_casadi_matches_evalf(name):
    expr = TRICKY[name]
    (sx,) = to_casadi([expr], {_a: _ca_a, _b: _ca_b})
    fn = ca.Function(name, [_ca_a, _ca_b], [sx])
    got, ref = [], []
    for u, w in _converter_points():
        value = expr.xreplace({_a: sp.Float(u, DPS), _b: sp.Float(w, DPS)})
        ref.append([float(sp.N(value, DPS))])
        got.append([float(fn(u, w))])
    assert_agree(got, ref, f"to_casadi {name}")


def test_to_casadi_heaviside_and_sign_at_zero():
    (h, h1, h0, s) = to_casadi(
        [sp.Heaviside(_a), sp.Heaviside(_a, 1), sp.Heaviside(_a, 0), sp.sign(_a)], {_a: _ca_a}
    )
    fn = ca.Function("h", [_ca_a], [h, h1, h0, s])
    assert [float(v) for v in fn(0.0)] == [0.5, 1.0, 0.0, 0.0]
    assert [float(v) for v in fn(-1e-300)] == [0.0, 0.0, 0.0, -1.0]
    assert [float(v) for v in fn(1e-300)] == [1.0, 1.0, 1.0, 1.0]


def test_to_casadi_shares_subexpressions():
    common = sp.sin(_a * _b + 1)
    outs = to_casadi([common + 1, common * 2], {_a: _ca_a, _b: _ca_b})
    fn = ca.Function("shared", [_ca_a, _ca_b], outs)
    ops = [fn.instruction_id(k) for k in range(fn.n_instructions())]
    assert ops.count(ca.OP_SIN) == 1, "the shared sin(a b + 1) is evaluated once"


@pytest.mark.parametrize("expr", [sp.gamma(_a), sp.besselj(0, _a), sp.zeta(_a)],
                         ids=["gamma", "besselj", "zeta"])
def test_to_casadi_rejects_unsupported_nodes(expr):
    with pytest.raises(UnsupportedExpression):
        to_casadi([expr + 1], {_a: _ca_a})


def test_to_casadi_rejects_piecewise_without_default():
    with pytest.raises(UnsupportedExpression):
        to_casadi([sp.Piecewise((_a, _a > 0))], {_a: _ca_a})


def test_to_casadi_missing_symbol_is_named():
    with pytest.raises(KeyError, match="b"):
        to_casadi([_a + _b], {_a: _ca_a})
