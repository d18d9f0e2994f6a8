"""The branch-aware C generator (pneumodel.codegen.branching / c_loop).

It prints casadi's own SX instructions with guards and hoisting, so its results must be
*bit for bit* those of casadi's C (and of the casadi VM), for every controller, both substep
regimes (inlined and looped) and both integrators; batched runs must equal separate runs;
untaken branches must not be evaluated (checked on the generated text); unsupported
operations must fall back, never mistranslate.
"""

from __future__ import annotations

import re

import casadi as ca
import numpy as np
import pytest

from pneumodel.codegen import branching, c_loop
from pneumodel.codegen.compile import (
    GeneratedSource,
    NativeCaller,
    build,
    compile_shared,
    compiler,
)
from pneumodel.codegen.functions import ModelOptions, chunk_function
from pneumodel.simulation.inputs import initial_state, parameter_vector
from pneumodel.simulation.runner import (
    build_loop,
    prepare,
    run_records,
    simulate,
)

pytestmark = pytest.mark.skipif(compiler() is None, reason="needs a C compiler")
N = 400  # samples per chunk in these tests


def _compile_source(text: str, name: str, tmp_path) -> str:
    src = tmp_path / f"{name}.c"
    src.write_text(text)
    lib = tmp_path / f"{name}.so"
    compile_shared(src, lib)
    return str(lib)


def _compile_fn(fn: ca.Function, tmp_path):
    """An SX function printed by emit_body into a one-shot C function (inputs and outputs
    dense), compiled and loaded as a casadi external."""
    e = branching.emit_body(fn, [f"arg[{i}]" for i in range(fn.n_in())],
                            [f"res[{i}]" for i in range(fn.n_out())])
    name = fn.name()
    sp_in = [f"static const casadi_int si{i}[3] = {{{fn.size1_in(i)}, {fn.size2_in(i)}, 1}};"
             for i in range(fn.n_in())]
    sp_out = [f"static const casadi_int so{i}[3] = {{{fn.size1_out(i)}, {fn.size2_out(i)}, 1}};"
              for i in range(fn.n_out())]
    text = "\n".join([
        "#include <math.h>", "typedef long long int casadi_int;", branching.C_PRELUDE,
        *sp_in, *sp_out,
        f"int {name}(const double** arg, double** res, casadi_int* iw, double* w, int m) {{",
        *e.body, "return 0; }",
        f"casadi_int {name}_n_in(void) {{ return {fn.n_in()}; }}",
        f"casadi_int {name}_n_out(void) {{ return {fn.n_out()}; }}",
        f"const casadi_int* {name}_sparsity_in(casadi_int i) {{ const casadi_int* s[] = "
        f"{{{', '.join(f'si{i}' for i in range(fn.n_in()))}}}; return s[i]; }}",
        f"const casadi_int* {name}_sparsity_out(casadi_int i) {{ const casadi_int* s[] = "
        f"{{{', '.join(f'so{i}' for i in range(fn.n_out()))}}}; return s[i]; }}",
        f"int {name}_work(casadi_int* a, casadi_int* r, casadi_int* i, casadi_int* w) {{"
        f" *a = {fn.n_in()}; *r = {fn.n_out()}; *i = 0; *w = 0; return 0; }}",
    ])
    return ca.external(name, _compile_source(text, name, tmp_path)), e


def _loop_caller(options, n, tmp_path, runs=1):
    """Our chunk library compiled from source, loaded with its own declared shapes."""
    fn = c_loop.batch_chunk_function(options, n, runs)
    path = _compile_source(c_loop.chunk_source(options, n, runs), fn.name(), tmp_path)
    return NativeCaller(ca.external(fn.name(), path), path)


def _rec(R, n, options, run=0):
    """Records of a chunk call as (records x samples), either layout."""
    return run_records(np.asarray(R), run, n, len(options.layout.record_names))


def _same_bits(a, b) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))


def test_guarded_code_equals_casadi_bit_for_bit_including_nan_and_shared_nodes(tmp_path):
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    shared = ca.exp(x) * y  # used in one branch and outside: must be computed outside
    deep = ca.sqrt(y - 1.0) / ca.log(x)  # NaN/inf off its branch: must not leak
    inner = ca.if_else(y > 1.0, deep, ca.sin(shared))
    out = ca.if_else(x > 0.5, inner, -shared) + 0.25 * shared
    f = ca.Function("guarded", [x, y], [out, ca.if_else(x < y, x, y) * 2.0])
    cf, e = _compile_fn(f, tmp_path)
    assert e.n_guards >= 2
    grid = [-2.0, -0.0, 0.0, 0.3, 0.5, 0.7, 1.0, 1.5, 3.0, np.nan, np.inf]
    for xv in grid:
        for yv in grid:
            got, want = cf(xv, yv), f(xv, yv)
            for g, w in zip(got, want):
                assert _same_bits(g, w), (xv, yv, g, w)


def test_untaken_branches_are_not_evaluated_in_the_thesis_loop():
    """Every transcendental call of the plant's right-hand side (orifice law: log/exp/sqrt of
    the subsonic branch) sits inside an ``if`` block, and each chamber's whole flow law under
    its valve pair's "open" guard: none runs unconditionally, a closed chamber costs none."""
    text = c_loop.chunk_source(ModelOptions("adrc", substeps=2), 8)
    rhs = text[text.index("static void pn_rhs"):]
    rhs = rhs[:rhs.index("\n}\n")].splitlines()[1:]
    calls = [line for line in rhs if re.search(r"\b(exp|log|sqrt|pow)\(", line)]
    assert len(calls) == 2 * 3  # log, exp, sqrt of each chamber's subsonic branch
    for line in calls:
        assert len(line) - len(line.lstrip()) >= 6, line  # nested: open valve, regime
    # The first guard of each chamber's flow is "mode != 0": open the valve pair or skip.
    modes = [re.search(r"^  (r\d+) = modes\[(\d)\];", line) for line in rhs]
    for m in filter(None, modes):
        eq = next(line for line in rhs if f"= ({m.group(1)}==(0x0.0p+0));" in line)
        neg = next(line for line in rhs if f"(!{eq.split()[0]})" in line).split()[0]
        assert f"  if ({neg}) {{" in rhs
    # The controller sample (ESO, ADRC law, relay) calls no libm function per sample: the
    # exact-ZOH observer's exponentials depend on parameters only and are computed per call.
    loop = text[text.index("for (casadi_int k = 0"):]
    assert not re.search(r"\b(exp|log|sqrt|pow)\(", loop)


@pytest.mark.parametrize("controller", ["adrc", "smc", "eso-smc"])
@pytest.mark.parametrize("refine", [1, 4])  # 2 substeps inlined, 8 as a loop
def test_branching_loop_equals_casadi_loop_bit_for_bit(controller, refine, tmp_path):
    sc, cfg, options, _ = prepare(controller, "contact", refine=refine)
    layout, ts = options.layout, cfg.simulation.sample_time
    p = parameter_vector(layout, cfg.parameters, cfg.gains[controller].as_dict(), cfg.simulation,
                         sc, cfg.bench)
    X0 = initial_state(layout, cfg.parameters, sc, cfg.bench)
    fn = chunk_function(options, N)
    ours = _loop_caller(options, N, tmp_path)
    theirs = build_loop(options, chunk=N, codegen="casadi")
    theirs = NativeCaller(theirs.function, theirs.path)
    # Start mid-run, at the wall contact, where all branches are exercised.
    Xa = Xb = X0
    for k0 in (0, int(0.25 / ts)):
        W = np.vstack(sc.sample_inputs((k0 + np.arange(N)) * ts))
        xa, ra = (o.copy() for o in ours(Xa, W, p))
        xb, rb = (o.copy() for o in theirs(Xb, W, p))
        assert ra.shape == (N, rb.shape[0])  # row-major records
        assert _same_bits(_rec(ra, N, options), rb) and _same_bits(xa, xb)
        Xa = Xb = xa.ravel()
    vm = fn(X0, np.vstack(sc.sample_inputs(np.arange(N) * ts)), p)
    first = ours(X0, np.vstack(sc.sample_inputs(np.arange(N) * ts)), p)
    assert _same_bits(_rec(first[1], N, options), np.asarray(vm[1]))


def test_etdrk4_thesis_loop_equals_casadi_bit_for_bit(tmp_path):
    sc, cfg, options, _ = prepare("adrc", "free", settings={"integrator": "etdrk4"})
    assert options.integrator == "etdrk4"
    p = parameter_vector(options.layout, cfg.parameters, cfg.gains["adrc"].as_dict(),
                         cfg.simulation, sc, cfg.bench)
    X0 = initial_state(options.layout, cfg.parameters, sc, cfg.bench)
    W = np.vstack(sc.sample_inputs(np.arange(N) * cfg.simulation.sample_time))
    fn = chunk_function(options, N)
    ours = _loop_caller(options, N, tmp_path)
    ref = fn(X0, W, p)
    got = ours(X0, W, p)
    assert _same_bits(_rec(got[1], N, options), np.asarray(ref[1]))
    assert _same_bits(got[0], np.asarray(ref[0]))


def test_batched_runs_equal_separate_runs_bit_for_bit():
    sc, cfg, options, _ = prepare("smc", "leak")
    layout, ts = options.layout, cfg.simulation.sample_time
    runs = 3
    gains = cfg.gains["smc"].as_dict()
    ps = [parameter_vector(layout, cfg.parameters, {**gains, "eta": gains["eta"] * f},
                           cfg.simulation, sc, cfg.bench) for f in (0.5, 1.0, 2.0)]
    X0 = initial_state(layout, cfg.parameters, sc, cfg.bench)
    Ws = [np.vstack(sc.sample_inputs((k * N + np.arange(N)) * ts)) for k in range(runs)]
    single = build_loop(options, chunk=N)
    batch = build_loop(options, chunk=N, runs=runs)
    assert batch.function.size_in(1) == (options.n_input, N * runs)
    one, many = NativeCaller(single.function, single.path), NativeCaller(batch.function,
                                                                         batch.path)
    X_end, R = (o.copy() for o in many(np.column_stack([X0] * runs), np.hstack(Ws),
                                       np.column_stack(ps)))
    for r in range(runs):
        x1, r1 = (o.copy() for o in one(X0, Ws[r], ps[r]))
        assert _same_bits(_rec(R, N, options, r), _rec(r1, N, options))
        assert _same_bits(X_end[:, r], x1.ravel())
    # The batched library's VM counterpart is casadi's map of the chunk: same numbers.
    vm = batch.function if batch.origin == "vm" else c_loop.batch_chunk_function(options, N, runs)
    vm_R = np.asarray(vm(np.column_stack([X0] * runs), np.hstack(Ws), np.column_stack(ps))[1])
    for r in range(runs):
        assert _same_bits(_rec(vm_R, N, options, r), _rec(R, N, options, r))


def test_unsupported_operation_is_refused_and_build_falls_back(tmp_path, monkeypatch):
    x = ca.SX.sym("x")
    f = ca.Function("erfinv_fn", [x], [ca.erfinv(x)])
    with pytest.raises(branching.UnsupportedOperation, match="no C form"):
        branching.emit_body(f, ["a"], ["b"])
    with pytest.raises(branching.UnsupportedOperation, match="not an SX function"):
        branching.emit_body(chunk_function(ModelOptions("adrc", substeps=2), 4), ["a"], ["b"])
    monkeypatch.setenv("PNEUMODEL_CACHE_DIR", str(tmp_path))

    def failing() -> str:
        raise branching.UnsupportedOperation("test: no C form")

    g = ca.Function("fallback_fn", [x], [2 * x + 1])
    with pytest.warns(RuntimeWarning, match="using casadi's generated C"):
        built = build(g, "test-fallback", source=GeneratedSource("branching", "t", failing))
    # Labelled with the generator that wrote it, and cached under casadi's own key.
    assert built.origin == "compiled" and built.generator == "casadi"
    assert float(built.function(3.0)) == 7.0
    again = build(g, "test-fallback")
    assert again.origin == "cache" and again.path == built.path


def _short_free():
    import dataclasses

    from pneumodel.simulation.scenarios import get_scenario

    return dataclasses.replace(get_scenario("free"), duration=0.03)


def test_simulate_reports_its_generator_and_both_generators_agree(monkeypatch):
    a = simulate("eso-smc", _short_free())
    assert a.info["codegen"] == "branching"
    monkeypatch.setenv("PNEUMODEL_CODEGEN", "casadi")
    b = simulate("eso-smc", _short_free())
    assert b.info["codegen"] == "casadi"
    assert a.model_hash == b.model_hash  # the model is the same; only its code differs
    for key in ("iae_position_m_s", "switches_per_second", "valve_excitations"):
        assert a.metrics[key] == b.metrics[key]
    assert _same_bits(a.trajectory["x"], b.trajectory["x"])
    monkeypatch.setenv("PNEUMODEL_CODEGEN", "fast")
    with pytest.raises(Exception, match="PNEUMODEL_CODEGEN = 'fast': allowed values"):
        simulate("eso-smc", _short_free())


def test_generator_is_in_the_cache_key():
    options = ModelOptions("adrc", substeps=2)
    ours = build_loop(options, chunk=N)
    theirs = build_loop(options, chunk=N, codegen="casadi")
    assert ours.path != theirs.path
    assert ours.generator == "branching" and theirs.generator == "casadi"
    bench = ModelOptions("adrc", substeps=2, plant="bench", taps=2)
    assert not c_loop.supports(bench)  # the bench loop is casadi's C


def test_simulate_batch_equals_separate_simulate_calls():
    """Three scenarios (wall, leak, different durations) and two gain sets in one batch: each
    result is exactly what simulate() returns alone."""
    import dataclasses

    from pneumodel.simulation.runner import RunRequest, simulate_batch
    from pneumodel.simulation.scenarios import get_scenario

    contact = dataclasses.replace(get_scenario("contact"), duration=0.045)
    leak = dataclasses.replace(get_scenario("leak"), duration=0.03)
    requests = [RunRequest("adrc", _short_free()), RunRequest("adrc", contact),
                RunRequest("adrc", leak, gains={"omega_c": 2e4, "valve_threshold": 0.05})]
    batch = simulate_batch(requests)
    assert [r.info["batch"] for r in batch] == [3, 3, 3]
    for req, got in zip(requests, batch):
        alone = simulate(req.controller, req.scenario, gains=req.gains)
        assert got.metrics.keys() == alone.metrics.keys()
        for key, value in alone.metrics.items():
            if key != "wall_time_s":
                assert got.metrics[key] == value, key
        for name in ("x", "p1", "mode2"):
            assert _same_bits(got.trajectory[name], alone.trajectory[name])
        assert got.model_hash == alone.model_hash


def test_simulate_batch_reports_a_failing_run_and_keeps_the_others(tmp_path):
    from pneumodel.parameters import InputError
    from pneumodel.simulation.runner import RunRequest, SimulationFailure, simulate_batch

    # The thesis scheme driven into the x = 0 stop fails at t = 0.040 s (test_bench_loop).
    into_zero = tmp_path / "into-zero.toml"
    into_zero.write_text('description = "into x = 0"\nduration = 0.06\nx0 = 0.05\n'
                         '[reference]\nkind = "steps"\ntimes = [0.0]\npositions = [0.0]\n')
    good = RunRequest("adrc", _short_free())
    out = simulate_batch([good, RunRequest("adrc", into_zero), good])
    assert isinstance(out[1], SimulationFailure), out[1]
    assert 0.03 < out[1].t < 0.05 and set(out[1].state) == {"x", "v", "p1", "p2"}
    alone = simulate("adrc", _short_free())
    for r in (out[0], out[2]):
        assert r.metrics["iae_position_m_s"] == alone.metrics["iae_position_m_s"]
    with pytest.raises(InputError, match=r"requests\[1\]: its loop .* differs"):
        simulate_batch([good, RunRequest("smc", _short_free())])


def test_branching_valve_flow_equals_casadi_bit_for_bit(tmp_path):
    from pneumodel.codegen.functions import N_PLANT, delivered_flow_function

    n = 64
    fn = delivered_flow_function(n)
    ours = NativeCaller(fn, _compile_source(c_loop.flow_source(n), fn.name(), tmp_path))
    sc, cfg, options, _ = prepare("adrc", "free")
    p = parameter_vector(options.layout, cfg.parameters, cfg.gains["adrc"].as_dict(),
                         cfg.simulation, sc, cfg.bench)[:N_PLANT]
    rng = np.random.default_rng(3)
    modes = rng.choice([-1.0, 0.0, 1.0], size=(1, 2 * n))
    # Pressures across every regime: below p_atm, choked, subsonic, linear tail, above supply.
    pres = rng.uniform(0.5e5, 8e5, size=(1, 2 * n))
    pres[0, :6] = [1.01325e5, 6e5, 6.5e5, 1.0e5 * 1.0005, 2e5, 7e5]
    got = ours(modes, pres, p)[0]
    want = np.asarray(fn(modes, pres, p))
    assert _same_bits(got, want)
    assert np.all(got[modes == 0] == 0) and np.any(got > 0) and np.any(got < 0)


@pytest.mark.parametrize("substeps", [1, 3, 5])
def test_odd_substep_counts_equal_casadi_bit_for_bit(substeps, tmp_path):
    """h = T_s / n is not a power-of-two fraction for n = 3, 5: the RK4 stages combined in
    the C loop must still be casadi's operations (inlined SX for n <= 4, a loop beyond)."""
    sc, cfg, options, _ = prepare("eso-smc", "contact", settings={"substeps": substeps})
    assert options.substeps == substeps
    p = parameter_vector(options.layout, cfg.parameters, cfg.gains["eso-smc"].as_dict(),
                         cfg.simulation, sc, cfg.bench)
    X0 = initial_state(options.layout, cfg.parameters, sc, cfg.bench)
    W = np.vstack(sc.sample_inputs(np.arange(N) * cfg.simulation.sample_time))
    ours = _loop_caller(options, N, tmp_path)
    theirs = build_loop(options, chunk=N, codegen="casadi")
    theirs = NativeCaller(theirs.function, theirs.path)
    a, b = ours(X0, W, p), theirs(X0, W, p)
    assert _same_bits(_rec(a[1], N, options), b[1]) and _same_bits(a[0], b[0])


@pytest.mark.parametrize("scenario", ["contact", "leak"])
def test_metrics_only_runs_give_the_same_core_metrics(scenario):
    """A tuning job's runs skip the trajectory and the non-J metrics; what they compute is
    the full run's numbers exactly, failures included."""
    import dataclasses

    from pneumodel.metrics import CORE_METRICS
    from pneumodel.simulation.scenarios import get_scenario

    sc = dataclasses.replace(get_scenario(scenario), duration=0.05)
    full = simulate("adrc", sc, gains={"valve_threshold": 0.2})
    lean = simulate("adrc", sc, gains={"valve_threshold": 0.2}, metrics_only=True)
    assert set(lean.metrics) == {*CORE_METRICS, "wall_time_s"}
    for key in CORE_METRICS:
        assert lean.metrics[key] == full.metrics[key], key
    assert lean.trajectory == {} and lean.valve_duty == {} and lean.info["metrics_only"]


def test_branching_surrogate_chunk_equals_casadi_bit_for_bit(tmp_path):
    """The tuning surrogate's sensitivity loop (smoothed laws, forward sensitivities) printed
    by the same generator: bit for bit casadi's C."""
    from pneumodel.codegen.functions import model_fingerprint
    from pneumodel.simulation.inputs import sample_inputs
    from pneumodel.tuning.surrogate import (
        Surrogate,
        SurrogateSpec,
        sensitivity_chunk,
        sensitivity_step,
    )

    spec = SurrogateSpec("smc", ("eta", "phi"))
    n = 300
    fn = sensitivity_chunk(spec, n)
    ours = NativeCaller(fn, _compile_source(c_loop.accumulate_source(sensitivity_step(spec), n,
                                                                     fn.name()),
                                            fn.name(), tmp_path))
    built = build(fn, model_fingerprint(spec.model_options()) + spec.tag() + "-test-casadi")
    theirs = NativeCaller(built.function, built.path)
    sur = Surrogate(spec, ("contact",))
    _, p, x0 = sur._inputs[0]
    nz = len(spec.variables)
    Y = np.concatenate([x0, np.zeros(5), np.zeros(spec.n_state * nz)])
    W = sample_inputs(sur.scenarios[0], 0.2 + np.arange(n) * 1e-6)
    z = np.log([3e11, 2e5])
    q = np.array([1.0, 1e-4, 0.1, 0.1, 0.1])
    a, b = ours(Y, W, p, z, q)[0].copy(), theirs(Y, W, p, z, q)[0].copy()
    assert np.all(np.isfinite(a)) and np.any(a[spec.n_state:] != 0)  # sensitivities move
    assert _same_bits(a, b)


def test_closed_valve_branch_is_exact_model_only():
    """The exact plant skips a closed chamber's flow law (its own branch); the smoothed
    surrogate keeps flow = opening x law, whose derivative in the opening at 0 is the law
    (the surrogate's gradient needs it). Both give the same flow for the exact modes."""
    from pneumodel.codegen.functions import N_PLANT, plant_rhs_function

    sc, cfg, options, _ = prepare("adrc", "free")
    p = parameter_vector(options.layout, cfg.parameters, cfg.gains["adrc"].as_dict(),
                         cfg.simulation, sc, cfg.bench)[:N_PLANT]
    s = np.array([0.05, 0.1, 3.0e5, 2.5e5])
    for closed in (True, False):
        f = plant_rhs_function(closed_branch=closed)
        m = ca.SX.sym("m", 2)
        jac = ca.Function("j", [m], [ca.jacobian(f(s, m, np.zeros(3), p), m)])
        d = np.asarray(jac([0.0, 0.0]))
        if closed:
            assert np.all(d[2:, :] == 0)
        else:
            assert d[2, 0] > 0 and d[3, 1] > 0  # opening the supply valve raises p1, p2
    exact, smooth = plant_rhs_function(True), plant_rhs_function(False)
    for modes in ([1, -1], [0, 1], [-1, 0], [0, 0]):
        a = np.asarray(exact(s, modes, [0, 0, 0], p))
        b = np.asarray(smooth(s, modes, [0, 0, 0], p))
        assert _same_bits(a, b), modes
