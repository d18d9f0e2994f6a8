"""Backend agreement: sympy (mpmath, 30 digits) == casadi VM == compiled C, to 1e-12.

One symbolic model, three ways to evaluate it:

(a) the sympy reference, :meth:`Program.evaluate` semantics with ``modules="mpmath"`` at
    ``mp.dps = 30`` (the inputs are converted to ``mpf`` exactly);
(b) the casadi VM functions of :mod:`pneumodel.codegen.functions`;
(c) the same functions compiled with :func:`pneumodel.codegen.compile.build` and called both
    through ``casadi.external`` and through :class:`~pneumodel.codegen.compile.NativeCaller`.

Tolerance (all comparisons): ``|got - ref| <= RTOL |ref| + ATOL_j`` with ``RTOL = 1e-12`` and,
per output component j, ``ATOL_j = 1e-12 * max(1, max_k |ref_kj|)`` over the sample points k.
The absolute part is scaled to the magnitude of that output because several outputs are small
differences of large terms (dp/dt ~ 1e10 Pa/s out of kRT/V mdot - k p dV/V, the ADRC u out of
-z2 + w_c (P_D - z1)); an output that cancels to 0 at one point still carries the rounding of
its large terms. Valve modes are compared exactly.
"""

from __future__ import annotations

import itertools
import math

import casadi as ca
import mpmath
import numpy as np
import pytest
import sympy as sp

from pneumodel.codegen.compile import BuildResult, NativeCaller, build
from pneumodel.codegen.functions import (
    RECORD_NAMES,
    ModelOptions,
    chunk_function,
    controller_function,
    model_fingerprint,
    plant_rhs_function,
    step_function,
)
from pneumodel.codegen.sympy_to_casadi import UnsupportedExpression, to_casadi
from pneumodel.parameters import CONTROLLERS, ESO_INPUTS, IMPEDANCE_FORMS, load_preset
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
COMBOS = list(itertools.product(CONTROLLERS, ESO_INPUTS, IMPEDANCE_FORMS))

PRESET = load_preset()
PAR = PRESET.parameters
SCENARIO = SCENARIOS["contact"]  # wall_on = 1: points with x > x_obj = 0.08 m touch the wall
SUBSTEPS = PRESET.simulation.substeps


def _pvec(controller: str) -> np.ndarray:
    return parameter_vector(PAR, PRESET.gains[controller], PRESET.simulation, SCENARIO)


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
    rhs = plant_rhs(*S.PLANT_STATE, S.mode1, S.mode2, S.leak1, S.leak2, prog)
    return Reference(prog, list(rhs))


PLANT_REF = _plant_reference()
END_STOP_REF = Reference(Program(), list(end_stop_projection(S.x, S.v)))
CTRL_REF = {combo: None for combo in COMBOS}


def _controller_reference(combo) -> Reference:
    if CTRL_REF[combo] is None:
        sample = controller_sample(*combo)
        CTRL_REF[combo] = Reference(sample.program, sample.outputs())
    return CTRL_REF[combo]


def _env(p, s=None, c=None, w=None, modes=None, leak=None) -> dict:
    env = dict(zip(S.PARAMETER_VECTOR, _mpf(p)))
    if s is not None:
        env.update(zip(S.PLANT_STATE, _mpf(s)))
    if c is not None:
        env.update(zip(S.CONTROLLER_STATE, _mpf(c)))
    if w is not None:
        env.update(zip(S.SAMPLE_INPUT, _mpf(w)))
    if modes is not None:
        env.update(zip((S.mode1, S.mode2), _mpf(modes)))
    if leak is not None:
        env.update(zip((S.leak1, S.leak2), _mpf(leak)))
    return env


def ref_plant(s, modes, leak, p) -> list:
    return PLANT_REF(_env(p, s=s, modes=modes, leak=leak))


def ref_controller(combo, s, c, w, p) -> tuple[list, list]:
    out = _controller_reference(combo)(_env(p, s=s, c=c, w=w))
    return out[:6], out[6:]


def ref_step(combo, substeps, X, w, p) -> tuple[list, list]:
    """Controller sample + ``substeps`` RK4 steps with end-stop projection, in mpmath."""
    c_next, rec_ctrl = ref_controller(combo, X[:4], X[4:], w, p)
    modes, leak = rec_ctrl[5:7], _mpf(w[3:5])
    env_p = dict(zip(S.PARAMETER_VECTOR, _mpf(p)))
    h = env_p[S.T_s] / substeps
    s0 = _mpf(X[:4])

    def f(state):
        env = dict(env_p)
        env.update(zip(S.PLANT_STATE, state))
        env.update({S.mode1: modes[0], S.mode2: modes[1], S.leak1: leak[0], S.leak2: leak[1]})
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
    rec = [*s0, mpmath.mpf(float(w[0])), *rec_ctrl[0:7], *rec_ctrl[7:11]]
    return [*s, *c_next], rec


# --- sample points ------------------------------------------------------------------------------


def _rng(tag: str) -> np.random.Generator:
    return np.random.default_rng([SEED, sum(map(ord, tag))])


def plant_points(rng: np.random.Generator, n: int = N_RANDOM):
    """(s, modes, leak) tuples: random physical states plus hand-picked flow-law corners."""
    L, pa, ps = PAR.stroke, PAR.p_atm, PAR.p_supply
    pts = []
    for _ in range(n):
        s = [rng.uniform(0.0, L), rng.uniform(-2.0, 2.0),
             rng.uniform(0.9 * pa, 1.1 * ps), rng.uniform(0.9 * pa, 1.1 * ps)]
        pts.append((s, list(rng.choice([-1.0, 0.0, 1.0], 2)), list(rng.choice([0.0, -2.0], 2))))
    # Equal pressures (ratio exactly 1), the linear segment, the subsonic range, choked flow,
    # the wall boundary, v = 0, reverse flow (p > P_s charging, p < P_atm exhausting).
    pts += [
        ([0.05, 0.0, ps, pa], [1.0, -1.0], [0.0, 0.0]),
        ([0.09, 0.5, ps * (1 - 4e-4), pa * (1 + 3e-4)], [1.0, -1.0], [0.0, -2.0]),
        ([PAR.x_obj, -0.3, 0.6 * ps, pa / 0.6], [1.0, -1.0], [-2.0, 0.0]),
        ([0.1, 1.5, 0.3 * ps, 0.9 * ps], [1.0, -1.0], [0.0, 0.0]),
        ([0.12, -1.0, 1.05 * ps, 0.95 * pa], [1.0, -1.0], [0.0, 0.0]),
        ([0.02, 2.0, 4e5, 4e5], [0.0, 0.0], [-2.0, -2.0]),
    ]
    return pts


def controller_points(rng: np.random.Generator, n: int = N_RANDOM):
    """(s, c, w) tuples with ESO states and references in physical ranges."""
    L, pa, ps = PAR.stroke, PAR.p_atm, PAR.p_supply
    out = []
    for s, _, leak in plant_points(rng, n):
        c = [rng.uniform(0.9 * pa, 1.1 * ps), rng.uniform(-2e10, 2e10),
             rng.uniform(0.9 * pa, 1.1 * ps), rng.uniform(-2e10, 2e10),
             rng.uniform(-3.0, 3.0), rng.uniform(-3.0, 3.0)]
        w = [rng.uniform(0.0, L), rng.uniform(-1.0, 1.0), rng.uniform(-50.0, 50.0), *leak]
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


# --- (a) vs (b): sympy reference vs casadi VM ---------------------------------------------------


def test_cached_reference_equals_program_evaluate():
    """The cached evaluator of this module is Program.evaluate, value for value."""
    p = _pvec("adrc")
    rng = _rng("identity")
    for s, modes, leak in plant_points(rng, 3)[:3]:
        values = _env(p, s=s, modes=modes, leak=leak)
        assert PLANT_REF(values) == PLANT_REF.program.evaluate(PLANT_REF.outputs, values, "mpmath")
    for combo in (("adrc", "delivered", "printed"), ("smc", "commanded", "passive")):
        ref = _controller_reference(combo)
        for s, c, w in controller_points(rng, 2)[:2]:
            values = _env(_pvec(combo[0]), s=s, c=c, w=w)
            assert ref(values) == ref.program.evaluate(ref.outputs, values, "mpmath")


def test_reference_is_high_precision():
    """The reference really runs in mpmath (not float), so it is a 30-digit reference."""
    s, modes, leak = plant_points(_rng("prec"), 1)[0]
    out = ref_plant(s, modes, leak, _pvec("adrc"))
    assert all(isinstance(v, mpmath.mpf) for v in out[1:])


def test_math_module_reference_agrees():
    """Program.evaluate with modules="math" (double precision) gives the same numbers."""
    p = _pvec("adrc")
    pts = plant_points(_rng("math"), 5)
    ref, got = [], []
    for s, modes, leak in pts:
        ref.append(ref_plant(s, modes, leak, p))
        values = {**dict(zip(S.PARAMETER_VECTOR, map(float, p))),
                  **dict(zip(S.PLANT_STATE, s)), S.mode1: modes[0], S.mode2: modes[1],
                  S.leak1: leak[0], S.leak2: leak[1]}
        got.append(PLANT_REF.program.evaluate(PLANT_REF.outputs, values, modules="math"))
    assert_agree(got, ref, "plant_rhs math vs mpmath")


def test_plant_rhs_vm_matches_sympy():
    f = plant_rhs_function()
    p = _pvec("adrc")
    pts = plant_points(_rng("plant"))
    assert sum(s[0] > PAR.x_obj for s, _, _ in pts) >= 10, "too few points in contact"
    ref = [ref_plant(s, m, lk, p) for s, m, lk in pts]
    got = [_dm(f(s, m, lk, p)) for s, m, lk in pts]
    assert_agree(got, ref, "plant_rhs VM")


def test_plant_rhs_wall_and_leak_matter():
    """Guard against a vacuous comparison: the wall term and the leak change the result."""
    f = plant_rhs_function()
    p_wall = _pvec("adrc")
    p_free = parameter_vector(PAR, PRESET.gains["adrc"], PRESET.simulation, SCENARIOS["free"])
    s = [0.1, 0.0, 4e5, 4e5]
    a_wall = _dm(f(s, [0, 0], [0, 0], p_wall))[1]
    a_free = _dm(f(s, [0, 0], [0, 0], p_free))[1]
    expected = -PAR.k_obj * (0.1 - PAR.x_obj) / PAR.mass
    assert math.isclose(a_wall - a_free, expected, rel_tol=1e-12)
    dp_leak = _dm(f(s, [0, 0], [-2, 0], p_wall))[2] - _dm(f(s, [0, 0], [0, 0], p_wall))[2]
    kRT, A1 = PAR.k_gas * PAR.r_gas * PAR.temperature, math.pi * PAR.d_piston**2 / 4
    assert math.isclose(dp_leak, -2 * kRT / (A1 * (0.1 + PAR.x_inact)), rel_tol=1e-12)


@pytest.mark.parametrize("controller,eso_input,form", COMBOS)
def test_controller_vm_matches_sympy(controller, eso_input, form):
    combo = (controller, eso_input, form)
    fn = controller_function(*combo)
    p = _pvec(controller)
    pts = controller_points(_rng("ctrl" + "".join(combo)))
    ref, got = [], []
    for s, c, w in pts:
        c_ref, rec_ref = ref_controller(combo, s, c, w, p)
        c_next, rec = fn(s, c, w, p)
        ref.append([*c_ref, *rec_ref])
        got.append([*_dm(c_next), *_dm(rec)])
    # rec = (p1_d, p2_d, f_load, u1, u2, mode1, mode2, z...): modes are columns 6 + 5, 6 + 6.
    assert_agree(got, ref, f"controller {combo} VM", exact_columns=(11, 12))
    modes = _as_array(ref)[:, 11:13]
    assert {-1.0, 1.0} <= set(modes.ravel()), "the sample points exercise both valve actions"


STEP_OPTIONS = [ModelOptions(c, substeps=SUBSTEPS) for c in CONTROLLERS] + [
    ModelOptions("eso-smc", "delivered", "passive", substeps=3)
]


@pytest.mark.parametrize("options", STEP_OPTIONS, ids=lambda o: o.tag())
def test_step_vm_matches_sympy(options):
    combo = (options.controller, options.eso_input, options.impedance_form)
    fn = step_function(options)
    p = _pvec(options.controller)
    pts = controller_points(_rng("step" + options.tag()), 25)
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
    modes = (RECORD_NAMES.index("mode1"), RECORD_NAMES.index("mode2"))
    assert_agree(got_r, ref_r, f"step {options.tag()} record", exact_columns=modes)


# --- (b) vs (c): compiled ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def compiled(tmp_path_factory):
    """Build every function once into a fresh cache directory (PNEUMODEL_CACHE_DIR)."""
    cache = tmp_path_factory.mktemp("pneumodel-cache")
    fns = {"plant": (plant_rhs_function(), model_fingerprint(ModelOptions("adrc")) + "/plant")}
    for combo in COMBOS:
        fns[combo] = (controller_function(*combo), model_fingerprint(ModelOptions(*combo)))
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
    p = _pvec("adrc")
    pts = plant_points(_rng("plant"))
    vm, ext, nat, ref = [], [], [], []
    for s, m, lk in pts:
        a, b, c = _three_ways(compiled, "plant", (s, m, lk, p))
        vm.append(a)
        ext.append(b)
        nat.append(c)
        ref.append(ref_plant(s, m, lk, p))
    assert_agree(ext, vm, "plant_rhs external vs VM")
    assert_agree(nat, vm, "plant_rhs NativeCaller vs VM")
    assert_agree(nat, ref, "plant_rhs NativeCaller vs sympy")


@pytest.mark.codegen
@pytest.mark.parametrize("controller,eso_input,form", COMBOS)
def test_controller_compiled_matches_vm_and_sympy(compiled, controller, eso_input, form):
    combo = (controller, eso_input, form)
    p = _pvec(controller)
    pts = controller_points(_rng("ctrl" + "".join(combo)), 20)
    vm, ext, nat, ref = [], [], [], []
    for s, c, w in pts:
        a, b, n = _three_ways(compiled, combo, (s, c, w, p))
        vm.append(a)
        ext.append(b)
        nat.append(n)
        c_ref, rec_ref = ref_controller(combo, s, c, w, p)
        ref.append([*c_ref, *rec_ref])
    assert_agree(ext, vm, f"{combo} external vs VM", exact_columns=(11, 12))
    assert_agree(nat, vm, f"{combo} NativeCaller vs VM", exact_columns=(11, 12))
    assert_agree(nat, ref, f"{combo} NativeCaller vs sympy", exact_columns=(11, 12))


@pytest.mark.codegen
@pytest.mark.parametrize("options", STEP_OPTIONS, ids=lambda o: o.tag())
def test_step_compiled_matches_vm(compiled, options):
    p = _pvec(options.controller)
    pts = controller_points(_rng("step" + options.tag()), 25)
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
    options = ModelOptions(controller, PRESET.simulation.eso_input,
                           PRESET.simulation.impedance_form, SUBSTEPS)
    fn = chunk_function(options, CHUNK_N)
    result = build(fn, model_fingerprint(options))
    assert result.origin == "compiled" and result.path.is_relative_to(tmp_path)
    p = _pvec(controller)
    X0 = initial_state(PAR, SCENARIO)
    W = sample_inputs(SCENARIO, np.arange(CHUNK_N) * PRESET.simulation.sample_time)
    x_vm, r_vm = (np.asarray(o) for o in fn(X0, W, p))
    x_ext, r_ext = (np.asarray(o) for o in result.function(X0, W, p))
    x_nat, r_nat = (o.copy() for o in NativeCaller(result.function, result.path)(X0, W, p))
    assert r_vm.shape == (len(RECORD_NAMES), CHUNK_N)
    assert np.all(np.isfinite(r_vm))
    # The chunk does something: the piston moves and chamber 1 is charged.
    assert abs(r_vm[0, -1] - r_vm[0, 0]) > 1e-6
    assert np.ptp(r_vm[RECORD_NAMES.index("p1")]) > 1e4
    for got in (r_ext, r_nat):
        scale = np.maximum(np.max(np.abs(r_vm), axis=1, keepdims=True), 1e-300)
        rel = np.max(np.abs(got - r_vm) / scale, axis=1)
        assert np.all(rel <= 1e-12), dict(zip(RECORD_NAMES, rel))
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
