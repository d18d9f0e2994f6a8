"""Benchmark the thesis free run with ADRC: compiled loop, casadi VM and a plain NumPy loop.

The run is scenario ``free`` (0.6 s at T_s = 1 us, 600 000 controller samples) with the thesis
preset and its default RK4 substeps. Three ways of simulating the same sampled-data closed loop:

(a) compiled
    :func:`pneumodel.simulation.runner.simulate` with the compiled C loop. After one warm-up run
    (which fills the on-disk build cache) the best of ``--repeats`` values of
    ``metrics["wall_time_s"]`` is taken: simulation time without the build. The compiled chunk
    calls alone (the C code plus the ctypes marshalling of :class:`NativeCaller`) are timed
    separately, so that the Python-side cost of the runner (inputs, checks, metrics,
    decimation) shows as the difference.
(b) casadi VM
    ``simulate(..., compiled=False)``, one run.
(c) plain NumPy loop
    A Python ``for`` loop over samples that evaluates the SAME symbolic model (the controller
    sample program and the plant right-hand side program, lambdified with ``modules="math"``),
    with the same RK4 substeps and end-stop projection. It is slow, so only the first
    ``--numpy-samples`` samples are run and the time for 600 000 samples is EXTRAPOLATED
    linearly from the per-sample time. Its trajectory is checked against the compiled one.

Finally the peak resident memory of a full compiled run is measured in a fresh subprocess.
Targets (printed as PASS/MISS, never asserted): compiled simulation time <= 0.12 s on one core,
compiled >= 100x faster than the NumPy loop, peak memory <= 500 MB.

Run ``python benchmarks/bench_simulate.py`` (full) or ``--quick`` (smoke run).
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import platform
import re
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np
import sympy as sp

import pneumodel
from pneumodel.codegen.compile import NativeCaller, compiler, generate_c
from pneumodel.codegen.functions import (
    N_PLANT,
    ModelOptions,
    step_function,
)
from pneumodel.parameters import Preset
from pneumodel.simulation.inputs import initial_state, parameter_vector, sample_inputs
from pneumodel.simulation.runner import (
    CHUNK,
    MAX_TRAJECTORY_ROWS,
    build_loop,
    prepare,
    run_records,
    simulate,
)
from pneumodel.simulation.scenarios import Scenario
from pneumodel.symbolic import symbols as S
from pneumodel.symbolic.closed_loop import controller_sample
from pneumodel.symbolic.layout import Layout
from pneumodel.symbolic.plant import end_stop_projection, plant_rhs
from pneumodel.symbolic.program import Program

CONTROLLER = "adrc"
SCENARIO = "free"
#: Targets of the project (SPEC): simulation time of the compiled run, speed-up over the plain
#: NumPy loop, peak resident memory of a full run.
TARGET_COMPILED_S = 0.12
TARGET_SPEEDUP = 100.0
TARGET_MEMORY_MB = 500.0
#: Trajectory agreement expected between the NumPy loop and the compiled loop.
AGREEMENT_TOL = 1e-9


# ------------------------------------------------------------------------------------------------
# configuration shared by all methods
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RunSetup:
    """Everything that fixes the numbers of the benchmark run (same for every method).

    Attributes
    ----------
    config : the thesis preset with the scenario's overrides applied (as ``simulate`` does).
    scenario : the scenario object.
    options : structural model options (controller, ESO input, impedance form, substeps,
        driver).
    params : numeric parameter vector in the order of ``options.layout.parameter_vector``.
    x0 : initial loop state (plant state then component states), length
        ``options.layout.n_state``.
    n_samples : controller samples of the full run.
    """

    config: Preset
    scenario: Scenario
    options: ModelOptions
    params: np.ndarray
    x0: np.ndarray
    n_samples: int

    @property
    def sample_time(self) -> float:
        """Controller period T_s [s]."""
        return self.config.simulation.sample_time

    @property
    def layout(self) -> Layout:
        """Vector layouts of the loop (parameter, state and record names)."""
        return self.options.layout

    @property
    def record_index(self) -> dict[str, int]:
        """Record name -> row of the per-sample record."""
        return {n: i for i, n in enumerate(self.layout.record_names)}


def make_setup(controller: str = CONTROLLER, scenario: str = SCENARIO) -> RunSetup:
    """Build the run configuration exactly as :func:`~pneumodel.simulation.runner.simulate` does.

    Parameters
    ----------
    controller : controller name.
    scenario : scenario name.

    Returns
    -------
    RunSetup
    """
    # The runner's own preparation: scenario overrides, stability check, model options.
    sc, cfg, options, _notes = prepare(controller, scenario)
    sim, layout = cfg.simulation, options.layout
    params = parameter_vector(layout, cfg.parameters, cfg.gains[controller].as_dict(), sim, sc)
    return RunSetup(cfg, sc, options, params, initial_state(layout, cfg.parameters, sc),
                    int(round(sc.duration / sim.sample_time)))


# ------------------------------------------------------------------------------------------------
# (a) compiled
# ------------------------------------------------------------------------------------------------
@dataclass
class CompiledTiming:
    """Results of the compiled measurements.

    Attributes
    ----------
    warmup_s : wall time of the first ``simulate`` call (includes loading/compiling the build).
    warmup_origin : where the build came from in the warm-up ("cache" or "compiled").
    sim_times_s : ``metrics["wall_time_s"]`` of each timed ``simulate`` run.
    chunk_times_s : summed duration of the compiled chunk calls, per timed repetition.
    records : records (n_record x n_keep) of the first ``n_keep`` samples from the chunk calls.
    decimated : records at the sample indices ``simulate`` keeps in its trajectory.
    sim_trajectory : the decimated trajectory of the last timed ``simulate`` run.
    """

    warmup_s: float
    warmup_origin: str
    sim_times_s: list[float]
    chunk_times_s: list[float]
    records: np.ndarray
    decimated: np.ndarray
    sim_trajectory: dict[str, np.ndarray]


def time_compiled(setup: RunSetup, repeats: int, n_keep: int) -> CompiledTiming:
    """Time the compiled path: ``simulate`` end to end and the bare compiled chunk calls.

    Parameters
    ----------
    setup : the run configuration.
    repeats : timed repetitions (the best is reported).
    n_keep : number of leading samples whose records are kept for the trajectory comparison.

    Returns
    -------
    CompiledTiming
    """
    start = time.perf_counter()
    warm = simulate(setup.options.controller, setup.scenario)
    warmup_s = time.perf_counter() - start
    sim_times = []
    result = warm
    for _ in range(repeats):
        result = simulate(setup.options.controller, setup.scenario)
        sim_times.append(result.metrics["wall_time_s"])

    built = build_loop(setup.options)  # the package's default generator (branch-aware)
    if built.path is None:
        raise RuntimeError("the compiled build is unavailable (no C compiler?)")
    fn = NativeCaller(built.function, built.path)
    ts, n = setup.sample_time, setup.n_samples
    # Inputs prepared up front in the layout the C code reads (column-major), so that the timed
    # region is the C loop plus the ctypes call, nothing else.
    inputs = [np.asfortranarray(sample_inputs(setup.scenario, (k0 + np.arange(CHUNK)) * ts))
              for k0 in range(0, n, CHUNK)]
    stride = max(1, math.ceil(n / MAX_TRAJECTORY_ROWS))
    chunk_times = []
    for _ in range(repeats):
        X = setup.x0.copy()
        kept, decimated = [], []
        total = 0.0
        for i, k0 in enumerate(range(0, n, CHUNK)):
            t0 = time.perf_counter()
            X_end, R = fn(X, inputs[i], setup.params)
            total += time.perf_counter() - t0
            R = run_records(R, 0, CHUNK, len(setup.layout.record_names))
            n_valid = min(CHUNK, n - k0)
            if k0 < n_keep:
                kept.append(R[:, : min(n_valid, n_keep - k0)].copy())
            first = (-k0) % stride
            decimated.append(R[:, first:n_valid:stride].copy())
            X = X_end.ravel().copy()
        chunk_times.append(total)
    return CompiledTiming(
        warmup_s, warm.info["build"], sim_times, chunk_times, np.hstack(kept),
        np.hstack(decimated), result.trajectory,
    )


# ------------------------------------------------------------------------------------------------
# (b) casadi VM
# ------------------------------------------------------------------------------------------------
def time_vm(setup: RunSetup) -> float:
    """Simulation time [s] of one full run on the casadi VM (``compiled=False``)."""
    result = simulate(setup.options.controller, setup.scenario, compiled=False)
    return float(result.metrics["wall_time_s"])


# ------------------------------------------------------------------------------------------------
# (c) plain NumPy loop (Python for-loop, math scalars) over the lambdified symbolic model
# ------------------------------------------------------------------------------------------------
def lambdify_program(
    program: Program, args: Sequence[Sequence[sp.Symbol]], outputs: Sequence[sp.Expr],
    modules: str = "math",
) -> Callable[..., list]:
    """One Python function that runs ``program``'s assignments in order and returns ``outputs``.

    The assignments are handed to :func:`sympy.lambdify` as its common-subexpression list, so
    the generated function has one statement per assignment (the same straight-line program
    the casadi functions are built from) and no expression is inlined or duplicated.

    Parameters
    ----------
    program : the straight-line program.
    args : groups of input symbols; each group is one (unpacked) argument of the function.
    outputs : expressions of the program's symbols and the inputs.

    Returns
    -------
    callable ``f(*groups) -> list`` of floats (``modules``: "math" for Python floats,
    "numpy" for NumPy scalar functions).
    """
    assignments = list(program.assignments)
    return sp.lambdify(
        [tuple(g) for g in args], list(outputs), modules=modules,
        cse=lambda exprs: (assignments, exprs),
    )


class NumpyLoop:
    """Per-sample Python loop of the sampled-data closed loop (the slow reference baseline).

    Same semantics as :func:`pneumodel.codegen.functions.step_function`: at each sample the
    controller reads the plant state, the modes are held while the plant takes ``substeps``
    classical RK4 steps, each followed by the end-stop projection.

    Parameters
    ----------
    options : structural model options (as for the compiled functions).
    modules : "math" (Python floats, the faster baseline) or "numpy" (NumPy functions).
    """

    def __init__(self, options: ModelOptions, modules: str = "math") -> None:
        self.substeps = options.substeps
        layout = options.layout
        self.layout = layout
        self.n_component = len(layout.component_state)
        e = controller_sample(layout, options.eso_input, options.impedance_form)
        # outputs(): next component state, then p1_d, p2_d, f_load, u1, u2, mode1, mode2.
        self._controller = lambdify_program(
            e.program,
            [S.PLANT_STATE, layout.component_state, S.SAMPLE_INPUT, layout.parameter_vector],
            e.outputs(), modules,
        )
        plant = Program()
        rhs = plant_rhs(*S.PLANT_STATE, S.mode1, S.mode2, S.leak1, S.leak2, plant, S.f_ext)
        # The plant reads only the plant part of the parameter vector (as plant_rhs_function).
        self._rhs = lambdify_program(
            plant,
            [S.PLANT_STATE, (S.mode1, S.mode2), (S.leak1, S.leak2, S.f_ext), S.PLANT_VECTOR],
            rhs, modules,
        )
        self._end_stop = sp.lambdify(
            [tuple(S.PLANT_STATE), tuple(S.PLANT_VECTOR)],
            list(end_stop_projection(S.x, S.v)), modules=modules,
        )

    def _rk4(self, s: list[float], modes: tuple, inp: tuple, p: tuple, h: float) -> list[float]:
        """One RK4 step + end-stop projection, with casadi's order of floating-point operations.

        ``inp`` = (leak1, leak2, f_ext), ``p`` the plant part of the parameter vector."""
        f = self._rhs
        h2, h6 = h / 2, h / 6
        k1 = f(s, modes, inp, p)
        k2 = f([a + h2 * b for a, b in zip(s, k1)], modes, inp, p)
        k3 = f([a + h2 * b for a, b in zip(s, k2)], modes, inp, p)
        k4 = f([a + h * b for a, b in zip(s, k3)], modes, inp, p)
        s_new = [a + h6 * (b1 + 2 * b2 + 2 * b3 + b4)
                 for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)]
        x, v = self._end_stop(s_new, p)
        return [x, v, s_new[2], s_new[3]]

    def run(self, setup: RunSetup, n: int) -> tuple[np.ndarray, float]:
        """Simulate the first ``n`` samples.

        Parameters
        ----------
        setup : the run configuration.
        n : number of samples.

        Returns
        -------
        (records, seconds) : records as n_record x n (rows of ``layout.record_names``) and the
        wall time of the loop (input preparation and record storage included).

        Notes
        -----
        The garbage collector is paused during the loop: the growing list of record tuples
        otherwise triggers collections that cost ~25 % at 20 000 samples. This makes the
        baseline faster, i.e. the reported speed-up conservative.
        """
        gc_was_enabled = gc.isenabled()
        gc.disable()
        try:
            return self._run(setup, n)
        finally:
            if gc_was_enabled:
                gc.enable()

    def _run(self, setup: RunSetup, n: int) -> tuple[np.ndarray, float]:
        start = time.perf_counter()
        ts = setup.sample_time
        p = tuple(float(v) for v in setup.params)
        p_plant = p[:N_PLANT]
        h = p[self.layout.parameter_vector.index(S.T_s)] / self.substeps
        W = sample_inputs(setup.scenario, np.arange(n) * ts).T.tolist()
        s = [float(v) for v in setup.x0[:4]]
        c = [float(v) for v in setup.x0[4:]]
        nc = self.n_component
        rows = []
        ctrl, rk4 = self._controller, self._rk4
        for w in W:
            out = ctrl(s, c, w, p)
            c, rc = out[:nc], out[nc:]
            # Record layout of step_function: s, x_d, (p1_d .. mode2), next component state.
            rows.append((*s, w[0], *rc, *c))
            modes, inp = (rc[5], rc[6]), (w[3], w[4], w[5])
            for _ in range(self.substeps):
                s = rk4(s, modes, inp, p_plant, h)
        records = np.array(rows, dtype=float).T
        return records, time.perf_counter() - start


def max_relative_difference(a: np.ndarray, b: np.ndarray) -> float:
    """max_k |a_k - b_k| / |b_k| (b is the reference; exact zeros in b are skipped)."""
    nz = b != 0
    if not np.all(np.isfinite(a)):
        return math.inf
    return float(np.max(np.abs(a[nz] - b[nz]) / np.abs(b[nz]), initial=0.0))


# ------------------------------------------------------------------------------------------------
# memory
# ------------------------------------------------------------------------------------------------
@dataclass
class MemoryResult:
    """Peak resident memory of a full run in a fresh interpreter, MiB.

    Attributes
    ----------
    children_mb : ``getrusage(RUSAGE_CHILDREN).ru_maxrss`` after the subprocess (largest
        waited-for child of this process so far).
    self_mb : the subprocess's own ``RUSAGE_SELF`` peak, printed by it (cross-check).
    contaminated : True when an earlier child was already at least as large, in which case
        ``children_mb`` does not describe this run and ``self_mb`` should be used.
    """

    children_mb: float
    self_mb: float
    contaminated: bool

    @property
    def peak_mb(self) -> float:
        """The figure to compare with the target."""
        return self.self_mb if self.contaminated else self.children_mb


def measure_memory(controller: str = CONTROLLER, scenario: str = SCENARIO) -> MemoryResult:
    """Run a full ``simulate(controller, scenario)`` in ``python -c`` and read its peak RSS."""
    code = (
        "import resource\n"
        "from pneumodel.simulation.runner import simulate\n"
        f"simulate({controller!r}, {scenario!r})\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)\n"
    )
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    self_kib = int(proc.stdout.strip().splitlines()[-1])
    # ru_maxrss is in KiB on Linux.
    return MemoryResult(after / 1024, self_kib / 1024, contaminated=before >= after)


# ------------------------------------------------------------------------------------------------
# profile of the generated C code
# ------------------------------------------------------------------------------------------------
def generated_c_profile(options: ModelOptions) -> dict[str, int]:
    """Count expensive operations in the generated C of one closed-loop step.

    Parameters
    ----------
    options : structural model options.

    Returns
    -------
    Operation -> number of occurrences in the step function body (one sample).
    """
    with tempfile.TemporaryDirectory(prefix="pneumodel-bench-") as tmp:
        source = generate_c(step_function(options), Path(tmp)).read_text()
    match = re.search(r"static int casadi_f0\(.*?\n}\n", source, re.S)
    body = re.sub(r"/\*.*?\*/", "", match.group(0) if match else source, flags=re.S)
    return {
        "pow()": len(re.findall(r"\bpow\(", body)),
        "sqrt()": len(re.findall(r"\bsqrt\(", body)),
        "casadi_sign()": len(re.findall(r"\bcasadi_sign\(", body)),
        "division": body.count("/"),
        "if_else (a?b:c)": len(re.findall(r"=\(a\d+\?", body)),
        "comparison": len(re.findall(r"=\(a\d+(?:<=?|>=?|==|!=)a\d+\)", body)),
        "operations (total)": len(re.findall(r"\ba\d+=", body)),
    }


# ------------------------------------------------------------------------------------------------
# report
# ------------------------------------------------------------------------------------------------
def source_state(package_dir: Path) -> str:
    """Git commit of the package source and whether it has uncommitted changes."""
    try:
        head = subprocess.run(["git", "-C", str(package_dir), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "-C", str(package_dir), "status", "--porcelain", "."],
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "not a git checkout"
    if head.returncode != 0:
        return "not a git checkout"
    changes = "uncommitted changes" if dirty.stdout.strip() else "clean"
    return f"git {head.stdout.strip()}, {changes}"


def machine_facts() -> list[str]:
    """Human-readable description of the machine and the software versions."""
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = os.cpu_count() or 0
    nproc = subprocess.run(["nproc"], capture_output=True, text=True).stdout.strip()
    cc = compiler()
    return [
        f"pneumodel {pneumodel.__version__} from {Path(pneumodel.__file__).parent} "
        f"({source_state(Path(pneumodel.__file__).parent)})",
        f"CPU: {model}; nproc = {nproc or '?'} (os.cpu_count = {os.cpu_count()}, "
        f"usable = {affinity})",
        f"Python {platform.python_version()}, numpy {np.__version__}, sympy {sp.__version__}, "
        f"casadi {ca.__version__}, compiler: {cc[1] if cc else 'none'}",
    ]


def _fmt_row(cells: Sequence[str], widths: Sequence[int]) -> str:
    """One table row: first cell left-aligned, the others right-aligned."""
    return "  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(cells, widths)))


def print_table(rows: list[list[str]]) -> None:
    """Print ``rows`` (first row is the header) as an aligned text table."""
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    print(_fmt_row(rows[0], widths))
    print("  ".join("-" * w for w in widths))
    for r in rows[1:]:
        print(_fmt_row(r, widths))


def verdict(ok: bool) -> str:
    """"PASS" or "MISS" (targets are reported, never asserted)."""
    return "PASS" if ok else "MISS"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark and print the report."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="smoke run: 1 timed repeat, 2000 Python-loop samples")
    parser.add_argument("--repeats", type=int, default=None,
                        help="timed repetitions of the compiled run (default 3, quick 1)")
    parser.add_argument("--numpy-samples", type=int, default=None,
                        help="samples of the NumPy loop (default 20000, quick 2000)")
    parser.add_argument("--no-vm", action="store_true", help="skip the casadi VM run")
    parser.add_argument("--no-memory", action="store_true", help="skip the memory subprocess")
    parser.add_argument("--profile", action="store_true",
                        help="also count pow/sqrt/if_else in the generated C of one step")
    args = parser.parse_args(argv)
    repeats = args.repeats or (1 if args.quick else 3)
    n_py = args.numpy_samples or (2000 if args.quick else 20_000)

    setup = make_setup()
    n = setup.n_samples
    n_py = min(n_py, n)
    print(f"Benchmark: {CONTROLLER} / {SCENARIO}, {n} samples at T_s = {setup.sample_time:g} s, "
          f"substeps = {setup.options.substeps}, chunk = {CHUNK}")
    for line in machine_facts():
        print(line)
    print()

    print(f"(a) compiled: warm-up + {repeats} timed simulate() runs ...", flush=True)
    comp = time_compiled(setup, repeats, n_py)
    print(f"    warm-up {comp.warmup_s:.3f} s (build from {comp.warmup_origin}); "
          f"simulate wall_time_s = {', '.join(f'{t:.4f}' for t in comp.sim_times_s)}; "
          f"chunk calls = {', '.join(f'{t:.4f}' for t in comp.chunk_times_s)}")
    t_sim, t_chunk = min(comp.sim_times_s), min(comp.chunk_times_s)

    t_vm = None
    if not args.no_vm:
        print("(b) casadi VM: one simulate(compiled=False) run ...", flush=True)
        t_vm = time_vm(setup)

    print(f"(c) per-step Python loops over the lambdified model: {n_py} samples each ...",
          flush=True)
    py_records, t_py = NumpyLoop(setup.options, "math").run(setup, n_py)
    # lambdify's numpy printer turns every Piecewise into numpy.select: ~100x slower on scalars,
    # so this variant runs a tenth of the samples and is not the baseline of the target.
    n_np = max(1, n_py // 10)
    np_records, t_np = NumpyLoop(setup.options, "numpy").run(setup, n_np)
    t_py_full = t_py / n_py * n
    t_np_full = t_np / n_np * n

    rows = [["method", "samples run", "time [s]", "us/sample", f"time for {n // 1000}k [s]",
             "ratio vs compiled"]]

    def row(name: str, samples: int, seconds: float, full: float, note: str = "") -> None:
        rows.append([name, f"{samples}", f"{seconds:.4f}", f"{seconds / samples * 1e6:.3f}",
                     f"{full:.3f}{note}", f"{full / t_sim:.2f}x"])

    row("compiled simulate() [best]", n, t_sim, t_sim)
    row("  of which chunk calls", n, t_chunk, t_chunk)
    if t_vm is not None:
        row("casadi VM simulate()", n, t_vm, t_vm)
    row("Python-float loop (lambdify, math)", n_py, t_py, t_py_full, " (extrapolated)")
    row("NumPy-function loop (lambdify, numpy)", n_np, t_np, t_np_full, " (extrapolated)")
    print()
    print_table(rows)
    print(f"Per-step loop times for {n} samples are EXTRAPOLATED from {n_py} and {n_np} samples "
          f"(us/sample x {n}); ratio = time for {n // 1000}k samples / compiled simulate() time.")
    print(f"Runner overhead outside the C calls: {t_sim - t_chunk:.4f} s "
          f"({(t_sim - t_chunk) / t_sim:.0%} of simulate()).")

    print()
    print(f"Trajectory agreement over the first {n_py} samples (NumPy loop vs compiled):")
    _IDX = setup.record_index
    worst = 0.0
    for name in ("x", "p1", "p2"):
        d = max(max_relative_difference(py_records[_IDX[name]], comp.records[_IDX[name]]),
                max_relative_difference(np_records[_IDX[name]], comp.records[_IDX[name]][:n_np]))
        worst = max(worst, d)
        print(f"    max relative difference of {name:>2}: {d:.3e}")
    modes_differ = int(np.count_nonzero(
        py_records[[_IDX["mode1"], _IDX["mode2"]]] != comp.records[[_IDX["mode1"], _IDX["mode2"]]]
    ))
    print(f"    samples with a different valve mode: {modes_differ}; "
          f"agreement {verdict(worst <= AGREEMENT_TOL)} (tolerance {AGREEMENT_TOL:g})")
    traj = np.vstack([comp.sim_trajectory[name] for name in setup.layout.record_names])
    same = traj.shape == comp.decimated.shape and np.array_equal(traj, comp.decimated)
    print(f"    simulate() trajectory identical to the bare chunk-call loop: {same}")

    mem = None
    if not args.no_memory:
        print()
        print("Peak memory of a full simulate() in a fresh subprocess ...", flush=True)
        mem = measure_memory()
        note = " (earlier child was larger: using the subprocess's own figure)" \
            if mem.contaminated else ""
        print(f"    RUSAGE_CHILDREN ru_maxrss = {mem.children_mb:.1f} MiB "
              f"({mem.children_mb * 1.048576:.1f} MB), subprocess RUSAGE_SELF = "
              f"{mem.self_mb:.1f} MiB{note}")

    if args.profile:
        print()
        print(f"Generated C of one step (substeps = {setup.options.substeps}):")
        for op, count in generated_c_profile(setup.options).items():
            print(f"    {op:<18} {count}")

    speedup = t_py_full / t_sim
    print()
    print("Targets:")
    print(f"    compiled simulation time {t_sim:.4f} s <= {TARGET_COMPILED_S} s: "
          f"{verdict(t_sim <= TARGET_COMPILED_S)}")
    print(f"    speed-up vs NumPy loop {speedup:.0f}x >= {TARGET_SPEEDUP:.0f}x: "
          f"{verdict(speedup >= TARGET_SPEEDUP)} (against the faster of the two per-step loops, "
          f"the Python-float one, extrapolated; the NumPy-function loop gives "
          f"{t_np_full / t_sim:.0f}x)")
    if mem is not None:
        peak_mb = mem.peak_mb * 1.048576
        print(f"    peak memory {peak_mb:.1f} MB <= {TARGET_MEMORY_MB:.0f} MB: "
              f"{verdict(peak_mb <= TARGET_MEMORY_MB)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
