"""Benchmark build cost and run cost of the compiled loop against the number of RK4 substeps.

Up to :data:`pneumodel.codegen.functions.UNROLL_MAX` plant substeps per controller sample are
inlined into the generated C; more run as a casadi ``mapaccum`` loop in the generated code (the
old code unrolled all of them: 100 substeps took 40 s to compile, 256 took 218 s). For each
controller and each number of substeps ``n`` this script measures

graph
    time to build the casadi graph ``chunk_function(ModelOptions(controller, substeps=n),
    CHUNK)`` from the symbolic model, with every function cache of
    :mod:`pneumodel.codegen.functions` cleared first (what a fresh process pays, apart from
    imports and the sympy layout);
C size
    bytes and lines of ``generate_c`` of that function;
gcc
    wall time and peak resident memory of the compiler, with the flags of
    :data:`pneumodel.codegen.compile.CFLAGS`, in a subprocess: ``/usr/bin/time -v`` (GNU time)
    if present, else a fresh ``python -c`` whose only child is the compiler and which prints
    ``resource.getrusage(RUSAGE_CHILDREN).ru_maxrss`` afterwards (the compiler driver waits for
    cc1, so its peak is included either way);
run
    the time per controller sample of the compiled loop: ``simulate(controller, "free",
    settings={"substeps": n})`` on scenario ``free`` truncated to ``--samples`` samples (a
    multiple of ``CHUNK``: the runner always evaluates whole chunks), best of ``--repeats``
    values of ``metrics["wall_time_s"]`` (simulation without the build). ``PNEUMODEL_CACHE_DIR``
    points at a fresh temporary directory, so ``simulate`` compiles its own library (reported
    as "simulate build", graph already in memory) and nothing comes from an earlier cache.
    The time per RK4 substep is the time per sample / n (the controller's share included).

Then the ratios: gcc time at 100 and 1000 substeps vs at 2, time per substep looped (n = 8)
vs inlined (n = 4); the same n = 4 and 8 built in both forms (``functions.UNROLL_MAX`` set to n
and to 1 in this process, each form in its own cache), which compares the loop with inlining at
equal work; and the stability bound of :func:`pneumodel.simulation.stability.
choose_substeps` for the thesis preset at T_s = 1 us and 1 ms.

It is a script, not a test: nothing is asserted. Run ``python benchmarks/bench_compile.py``
(full) or ``--quick`` (ADRC only, n = 2, 4, 8, 100, one chunk of samples, a third of the
repeats).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from bench_simulate import machine_facts, print_table

from pneumodel.codegen import functions as F
from pneumodel.codegen.compile import CFLAGS, compiler, generate_c
from pneumodel.codegen.functions import UNROLL_MAX, ModelOptions, chunk_function
from pneumodel.parameters import load_preset
from pneumodel.simulation.runner import CHUNK, simulate
from pneumodel.simulation.scenarios import get_scenario
from pneumodel.simulation.stability import choose_substeps

CONTROLLERS = ("adrc", "smc")
SUBSTEPS = (2, 4, 8, 100, 1000, 10_000)
SCENARIO = "free"
#: Sizes built both inlined and looped for a same-n comparison.
SAME_N = (4, 8)
#: At most this many RK4 substeps (samples x n) per timed run; larger n run fewer samples
#: (never fewer than one chunk), so that n = 10 000 stays a few seconds.
SUBSTEP_BUDGET = 100_000_000
GNU_TIME = "/usr/bin/time"
#: Timed runs shorter than this [s] are repeated 3 x --repeats times.
CHEAP_RUN_S = 0.5


def clear_function_caches() -> None:
    """Forget every casadi function built so far, so that the next build starts from sympy."""
    for name in ("chunk_function", "step_function", "controller_function", "_substep_loop",
                 "plant_rhs_function", "end_stop_function"):
        fn = getattr(F, name, None)
        if fn is not None and hasattr(fn, "cache_clear"):
            fn.cache_clear()


def gnu_time_available() -> bool:
    """True if ``/usr/bin/time -v`` is GNU time (reports the maximum resident set size)."""
    if not os.path.exists(GNU_TIME):
        return False
    try:
        proc = subprocess.run([GNU_TIME, "-v", "true"], capture_output=True, text=True,
                              timeout=30)
    except (OSError, subprocess.SubprocessError):
        return False
    return "Maximum resident set size" in proc.stderr


@dataclass
class CompileResult:
    """One compiler run: wall time [s], peak resident memory [KiB], how it was measured."""

    seconds: float
    peak_kib: int
    method: str


_RUSAGE_WRAPPER = (
    "import resource, subprocess, sys\n"
    "subprocess.run(sys.argv[1:], check=True, stdout=subprocess.DEVNULL)\n"
    "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"
)


def compile_measured(source: Path, target: Path, use_gnu_time: bool) -> CompileResult:
    """Compile ``source`` like :func:`pneumodel.codegen.compile.compile_shared`, measured.

    Parameters
    ----------
    source : the generated C file.
    target : the shared library to write.
    use_gnu_time : measure with ``/usr/bin/time -v``; otherwise with ``RUSAGE_CHILDREN`` in a
        fresh Python process whose only child is the compiler.
    """
    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler found (tried $CC, gcc, cc)")
    cmd = [cc[0], *CFLAGS, str(source), "-o", str(target), "-lm"]
    if use_gnu_time:
        start = time.perf_counter()
        proc = subprocess.run([GNU_TIME, "-v", *cmd], capture_output=True, text=True)
        seconds = time.perf_counter() - start
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed: {proc.stderr.strip()[-500:]}")
        match = re.search(r"Maximum resident set size \(kbytes\):\s*(\d+)", proc.stderr)
        return CompileResult(seconds, int(match.group(1)) if match else -1, "/usr/bin/time -v")
    # The wrapper's interpreter start-up is not compile time: it is timed from here but is
    # ~20 ms, small against the compile; the peak is the compiler's alone.
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _RUSAGE_WRAPPER, *cmd], capture_output=True,
                          text=True)
    seconds = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {proc.stderr.strip()[-500:]}")
    return CompileResult(seconds, int(proc.stdout.split()[-1]), "RUSAGE_CHILDREN")


@dataclass
class Row:
    """Measurements for one controller and one number of substeps."""

    controller: str
    substeps: int
    graph_s: float
    codegen_s: float
    c_bytes: int
    c_lines: int
    gcc: CompileResult
    looped: bool = False
    samples: int = 0
    simulate_build_s: float | None = None
    run_times_s: list[float] = dataclasses.field(default_factory=list)
    build_origin: str = ""

    @property
    def us_per_sample(self) -> float | None:
        return min(self.run_times_s) / self.samples * 1e6 if self.run_times_s else None

    @property
    def ns_per_substep(self) -> float | None:
        t = self.us_per_sample
        return None if t is None else t * 1e3 / self.substeps


def measure_build(controller: str, n: int, use_gnu_time: bool) -> Row:
    """Graph, C generation and gcc for ``controller`` at ``n`` substeps (no cache involved)."""
    clear_function_caches()
    start = time.perf_counter()
    function = chunk_function(ModelOptions(controller, substeps=n), CHUNK)
    graph_s = time.perf_counter() - start
    with tempfile.TemporaryDirectory(prefix="pneumodel-bench-cc-") as tmp:
        start = time.perf_counter()
        source = generate_c(function, Path(tmp))
        codegen_s = time.perf_counter() - start
        text = source.read_text()
        gcc = compile_measured(source, Path(tmp) / f"{function.name()}.so", use_gnu_time)
    return Row(controller, n, graph_s, codegen_s, len(text.encode()), text.count("\n"), gcc,
               looped=n > F.UNROLL_MAX)


def samples_for(n: int, requested: int) -> int:
    """Samples of the timed run at ``n`` substeps: whole chunks, within the substep budget."""
    chunks = max(1, min(requested, SUBSTEP_BUDGET // n) // CHUNK)
    return chunks * CHUNK


def measure_run(row: Row, requested_samples: int, repeats: int) -> None:
    """Time ``simulate`` of the truncated free run at ``row.substeps`` (fills ``row``)."""
    n = row.substeps
    samples = samples_for(n, requested_samples)
    base = get_scenario(SCENARIO)
    ts = load_preset().simulation.sample_time
    scenario = dataclasses.replace(base, duration=samples * ts)
    start = time.perf_counter()
    result = simulate(row.controller, scenario, settings={"substeps": n})
    total = time.perf_counter() - start
    if result.info["samples"] != samples or result.info["substeps"] != n:
        raise RuntimeError(f"simulate ran {result.info['samples']} samples at "
                           f"{result.info['substeps']} substeps, expected {samples} at {n}")
    row.samples = samples
    row.build_origin = result.info["build"]
    row.simulate_build_s = total - result.metrics["wall_time_s"]
    row.run_times_s = [result.metrics["wall_time_s"]]
    # Repeat only affordable runs (the first one pays page faults of the fresh library); the
    # cheap ones (inlined, a few ms) three times as often: their differences are small.
    first = row.run_times_s[0]
    extra = 3 * repeats - 1 if first < CHEAP_RUN_S else repeats - 1 if first < 2.0 else 0
    for _ in range(extra):
        result = simulate(row.controller, scenario, settings={"substeps": n})
        row.run_times_s.append(result.metrics["wall_time_s"])


def find(rows: Sequence[Row], controller: str, n: int) -> Row | None:
    return next((r for r in rows if r.controller == controller and r.substeps == n), None)


def _f(value: float | None, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def print_results(rows: Sequence[Row]) -> None:
    table = [["controller", "substeps", "plant steps", "graph [s]", "C [kB]", "C lines",
              "gcc [s]", "gcc peak [MiB]", "simulate build [s]", "samples", "us/sample",
              "ns/substep"]]
    for r in rows:
        table.append([
            r.controller, str(r.substeps), "loop" if r.looped else "inlined",
            f"{r.graph_s:.2f}", f"{r.c_bytes / 1000:.1f}", str(r.c_lines),
            f"{r.gcc.seconds:.2f}", f"{r.gcc.peak_kib / 1024:.1f}",
            _f(r.simulate_build_s, ".2f"), str(r.samples) if r.samples else "-",
            _f(r.us_per_sample, ".3f"), _f(r.ns_per_substep, ".1f"),
        ])
    print_table(table)


def print_ratios(rows: Sequence[Row], controllers: Sequence[str]) -> None:
    for c in controllers:
        print(f"{c}:")
        two = find(rows, c, 2)
        for n in (100, 1000):
            r = find(rows, c, n)
            if two is not None and r is not None:
                total = r.graph_s + r.codegen_s + r.gcc.seconds
                total_2 = two.graph_s + two.codegen_s + two.gcc.seconds
                print(f"    gcc time at n = {n} / at n = 2: {r.gcc.seconds / two.gcc.seconds:.2f}"
                      f" (graph + C generation + gcc: {total / total_2:.2f})")
        four, eight = find(rows, c, 4), find(rows, c, 8)
        if four and eight and four.ns_per_substep and eight.ns_per_substep:
            print(f"    time per substep looped (n = 8) / inlined (n = 4): "
                  f"{eight.ns_per_substep:.1f} / {four.ns_per_substep:.1f} ns = "
                  f"{eight.ns_per_substep / four.ns_per_substep:.2f} (controller share included)")
        if not (two and four and two.us_per_sample and four.us_per_sample):
            continue
        # Marginal cost of one more inlined substep (the controller's share cancels out). The
        # difference is small against the noise: the same-n table measures this directly.
        marginal = (four.us_per_sample - two.us_per_sample) / 2
        print(f"    marginal time per substep, inlined (n = 2 -> 4): {marginal * 1e3:.1f} ns")
        loop_rows = [r for r in rows if r.controller == c and r.looped and r.us_per_sample]
        if len(loop_rows) >= 2:
            a, b = loop_rows[0], loop_rows[-1]
            print(f"    marginal time per substep, looped (n = {a.substeps} -> {b.substeps}): "
                  f"{(b.us_per_sample - a.us_per_sample) * 1e3 / (b.substeps - a.substeps):.1f}"
                  f" ns")


@contextmanager
def forced_unroll_max(value: int, cache_root: str):
    """Build with ``functions.UNROLL_MAX = value`` (this process only), in its own cache.

    The model fingerprint does not contain UNROLL_MAX, so a library built in the other form
    would be found under the same cache key: each form gets its own ``PNEUMODEL_CACHE_DIR``.
    """
    saved, saved_dir = F.UNROLL_MAX, os.environ["PNEUMODEL_CACHE_DIR"]
    F.UNROLL_MAX = value
    os.environ["PNEUMODEL_CACHE_DIR"] = os.path.join(cache_root, f"unroll-max-{value}")
    clear_function_caches()
    try:
        yield
    finally:
        F.UNROLL_MAX = saved
        os.environ["PNEUMODEL_CACHE_DIR"] = saved_dir
        clear_function_caches()


def measure_same_n(controllers: Sequence[str], sizes: Sequence[int], samples: int,
                   repeats: int, use_gnu_time: bool, cache_root: str) -> list[Row]:
    """Each n of ``sizes`` both inlined and looped (UNROLL_MAX forced to n and to 1)."""
    rows = []
    for c in controllers:
        for n in sizes:
            for unroll_max in (n, 1):
                with forced_unroll_max(unroll_max, cache_root):
                    form = "loop" if n > unroll_max else "inlined"
                    print(f"{c}, n = {n} {form}: build and run ...", end="", flush=True)
                    row = measure_build(c, n, use_gnu_time)
                    measure_run(row, samples, repeats)
                    print(f" {row.us_per_sample:.3f} us/sample", flush=True)
                    rows.append(row)
    return rows


def print_same_n(rows: Sequence[Row]) -> None:
    table = [["controller", "substeps", "plant steps", "C [kB]", "gcc [s]", "gcc peak [MiB]",
              "us/sample", "ns/substep", "loop / inlined"]]
    for r in rows:
        ratio = ""
        if r.looped:
            inl = next(q for q in rows if q.controller == r.controller
                       and q.substeps == r.substeps and not q.looped)
            ratio = f"{r.us_per_sample / inl.us_per_sample:.2f}"
        table.append([r.controller, str(r.substeps), "loop" if r.looped else "inlined",
                      f"{r.c_bytes / 1000:.1f}", f"{r.gcc.seconds:.2f}",
                      f"{r.gcc.peak_kib / 1024:.1f}", _f(r.us_per_sample, ".3f"),
                      _f(r.ns_per_substep, ".1f"), ratio])
    print_table(table)
    for c in dict.fromkeys(r.controller for r in rows):
        pairs = {(r.substeps, r.looped): r.us_per_sample for r in rows if r.controller == c}
        ns = sorted({n for n, _ in pairs})
        if len(ns) >= 2:
            a, b = ns[0], ns[-1]
            inl = (pairs[(b, False)] - pairs[(a, False)]) / (b - a) * 1e3
            loop = (pairs[(b, True)] - pairs[(a, True)]) / (b - a) * 1e3
            print(f"{c}: marginal time per substep (n = {a} -> {b}): inlined {inl:.1f} ns, "
                  f"looped {loop:.1f} ns")


def print_stability() -> None:
    preset = load_preset()
    table = [["T_s [s]", "lambda_max [1/s]", "h_max [s]", "substeps", "plant step h [s]"]]
    for ts in (1e-6, 1e-3):
        settings = dataclasses.replace(preset.simulation, sample_time=ts, substeps=None)
        choice = choose_substeps(preset.parameters, settings)
        table.append([f"{ts:g}", f"{choice.stiffest_rate:.4g}", f"{choice.max_stable_step:.4g}",
                      str(choice.substeps), f"{choice.plant_step:.4g}"])
    print_table(table)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="ADRC only, n = 2, 4, 8, 100, one chunk of samples, --repeats 1")
    parser.add_argument("--controllers", nargs="+", default=None,
                        help=f"controllers (default {' '.join(CONTROLLERS)})")
    parser.add_argument("--substeps", nargs="+", type=int, default=None,
                        help=f"substeps per sample (default {' '.join(map(str, SUBSTEPS))})")
    parser.add_argument("--samples", type=int, default=None,
                        help=f"samples of each timed run (default 20000, quick {CHUNK}); "
                             f"rounded down to whole chunks of {CHUNK}, at most "
                             f"{SUBSTEP_BUDGET:.0e} substeps in all")
    parser.add_argument("--repeats", type=int, default=None,
                        help="timed runs per row, best reported (default 3, quick 1)")
    parser.add_argument("--no-run", action="store_true", help="build measurements only")
    parser.add_argument("--no-same-n", action="store_true",
                        help="skip the same-n comparison (n = 4 and 8, both inlined and looped)")
    parser.add_argument("--rusage", action="store_true",
                        help="measure gcc with RUSAGE_CHILDREN even if /usr/bin/time exists")
    args = parser.parse_args(argv)
    controllers = args.controllers or (("adrc",) if args.quick else CONTROLLERS)
    substeps = args.substeps or ((2, 4, 8, 100) if args.quick else SUBSTEPS)
    samples = args.samples or (CHUNK if args.quick else 20_000)
    repeats = args.repeats or (1 if args.quick else 3)
    use_gnu_time = not args.rusage and gnu_time_available()

    # Everything simulate() compiles goes to a fresh cache, removed at the end.
    cache = tempfile.mkdtemp(prefix="pneumodel-bench-cache-")
    os.environ["PNEUMODEL_CACHE_DIR"] = cache

    print(f"Benchmark: build and run cost vs RK4 substeps; controllers {', '.join(controllers)};"
          f" substeps {', '.join(map(str, substeps))} (inlined up to {UNROLL_MAX}, looped "
          f"beyond); chunk = {CHUNK}; scenario {SCENARIO} truncated to whole chunks")
    for line in machine_facts():
        print(line)
    print(f"gcc flags: {' '.join(CFLAGS)}; gcc peak memory via "
          f"{'/usr/bin/time -v' if use_gnu_time else 'RUSAGE_CHILDREN of a wrapper process'}; "
          f"PNEUMODEL_CACHE_DIR = {cache} (fresh)")
    print()

    rows: list[Row] = []
    try:
        for c in controllers:
            for n in substeps:
                print(f"{c}, n = {n}: graph, C, gcc ...", end="", flush=True)
                row = measure_build(c, n, use_gnu_time)
                print(f" {row.graph_s:.2f} + {row.codegen_s:.2f} + {row.gcc.seconds:.2f} s",
                      end="", flush=True)
                if not args.no_run:
                    print("; run ...", end="", flush=True)
                    measure_run(row, samples, repeats)
                    print(f" {row.us_per_sample:.3f} us/sample (build from {row.build_origin})",
                          end="")
                print(flush=True)
                rows.append(row)
        same_n: list[Row] = []
        if not (args.no_run or args.no_same_n):
            print()
            print("Same n in both forms (functions.UNROLL_MAX set in this process only):")
            same_n = measure_same_n(controllers, SAME_N, samples, repeats, use_gnu_time, cache)
    finally:
        shutil.rmtree(cache, ignore_errors=True)

    print()
    print_results(rows)
    print("graph: casadi graph of chunk_function (caches cleared); gcc: wall time and peak RSS "
          "of the compiler; simulate build: simulate()'s own C generation + gcc in the fresh "
          "cache (graph in memory); us/sample: best simulate() wall_time_s / samples; "
          "ns/substep: us/sample / n.")
    print()
    print("Ratios:")
    print_ratios(rows, controllers)
    if same_n:
        print()
        print("Same n, inlined and looped (UNROLL_MAX forced to n, then to 1):")
        print_same_n(same_n)
    print()
    print("Stability bound (thesis preset, substeps=None, choose_substeps):")
    print_stability()
    return 0


if __name__ == "__main__":
    sys.exit(main())
