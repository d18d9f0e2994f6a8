"""Benchmark `pneumodel sweep`: runs per second on each executor, start-up apart, and peak memory.

The sweep is a Monte Carlo design over ``mass`` (uniform [0.08, 0.15] kg) and ``omega_c``
(lognormal, median 5e4, sigma 0.3), controller ADRC, thesis preset, on a short step scenario
(0.05 s, x0 = 0.01 m, one step to 0.03 m: 50 000 controller samples, ~30 ms of simulation per
run), without trajectories. The sweep and scenario TOML files are written to a temporary
folder, and ``PNEUMODEL_CACHE_DIR`` points at a fresh temporary folder, warmed by one serial
one-run sweep (which compiles the library and imports pandas, pyarrow and matplotlib), so that
no variant compiles and the numbers do not depend on an earlier cache. One LocalCluster is
started and closed during the warm-up too, so that the first Dask variant does not pay the
one-off costs of the first cluster of the process.

For each executor variant (local pool with 1 worker = in-process serial executor, local pool
with 2 worker processes, Dask LocalCluster with 1 and with 2 single-threaded workers):

end-to-end
    :func:`pneumodel.sweeps.run.run_sweep` of ``--runs`` runs into its own folder (task
    building, the check of every run, the fan-out, ``results.parquet``, ``sweep.json`` and the
    three figures); its ``sweep.json`` ``wall_time_s`` (the fan-out inside it) is shown too.
fan-out
    only ``open_executor(scheduler, workers)`` + ``run_all(run_point, tasks, executor)``, as
    run_sweep does it, timed in parts: entering ``open_executor`` (cluster and client start;
    nothing for the pool, which forks its workers at the first submit), the first ``run_all``
    of all tasks (cold: worker processes start, import pneumodel and load the compiled
    library on their first task), then ``--repeats`` more ``run_all`` of the same runs on the
    same executor (warm: the per-run cost alone; the best is taken; renumbered, because Dask's
    executor submits with ``pure=True`` and could answer identical tasks from results it still
    holds), and closing.
    start-up = enter + (cold - warm): everything the executor pays once.

The 1-minute load average before and after each variant is printed, and the CPU that other
processes used meanwhile (``/proc/stat`` busy time minus this process and its reaped children,
in cores on average): on a shared machine other processes take cores, which shows first in
the 2-worker rows.

Then the speed-up from 1 to 2 workers for each executor (end-to-end, fan-out and warm
per-run; target >= 1.7x, PASS/MISS printed, never asserted), the Dask overhead per run against
the local pool at equal workers (warm ms/run difference), the cluster start-up, and whether the
``results.parquet`` of the four variants are byte-identical (and the fan-out rows equal).

Where the Dask overhead per run goes: at 1 worker a plain loop over the first ``LOOP_RUNS``
runs is timed inside the Dask worker (one task) and in this process, and the same loop in
fresh processes, without and with ``MALLOC_TRIM_THRESHOLD_`` as Dask's nanny sets it in its
workers' environment (``distributed.nanny.pre-spawn-environ``), alternated, best of 2. The
Nanny also leaves those variables in the environment of the process that started the cluster:
the benchmark puts its environment back after each cluster and gives its own, saved at the
start, to every subprocess.

Peak memory: a sweep of ``--memory-runs`` runs and one of ``--runs`` runs (local pool,
2 workers, no trajectories), each with run_sweep in a fresh ``python -c`` subprocess, which
reads ``resource.getrusage(RUSAGE_SELF).ru_maxrss`` (its own peak: the parent holding the rows,
writing the table and drawing the figures) and ``RUSAGE_CHILDREN`` (the largest pool worker;
Linux: KiB) after run_sweep. The growth of the parent's peak per 1000 extra rows is compared
with the size of the table itself in memory (the rows as Python dicts as run_sweep holds them:
unpickled one by one, as they come from the workers, so each has its own key strings; plus
the pandas frame read back). The parent's peak is set before any run, by
``check_tasks`` (and then by the figures; check_tasks builds the casadi graph of the loop
from the symbolic model even when the library comes from the cache), so its growth says
little: the resident memory when ``write_table`` is called (every row held) and the peak once
``check_tasks`` returns are read too (``/proc/self/status`` VmRSS and VmHWM, through wrappers
of the two functions set in the subprocess). Parquet file sizes are printed too.

It is a script, not a test: nothing is asserted. Run ``python benchmarks/bench_sweep.py``
(200 runs, memory check 1000 vs 200) or ``--quick`` (40 runs, memory check 200 vs 40).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pickle
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from bench_simulate import machine_facts, print_table, verdict

RUNS = 200
MEMORY_RUNS = 1000
QUICK_RUNS = 40
QUICK_MEMORY_RUNS = 200
TARGET_SPEEDUP = 1.7
#: Runs of the plain loops (in a worker, in fresh processes with and without malloc trimming).
LOOP_RUNS = 40
QUICK_LOOP_RUNS = 20
#: What Dask's nanny puts in its workers' environment (distributed.nanny.pre-spawn-environ).
DASK_TRIM = "65536"

SCENARIO_TOML = """# bench_sweep.py: a short step, 0.05 s at T_s = 1 us
description = "bench_sweep short step"
duration = 0.05
x0 = 0.01
[reference]
kind = "steps"
times = [0.0]
positions = [0.03]
"""

SWEEP_TOML = """name = "bench-sweep"
controllers = ["adrc"]
scenarios = ["short-step.toml"]
seed = 11
trajectories = false
[design]
kind = "monte-carlo"
samples = {samples}
[variables.mass]
distribution = "uniform"
low = 0.08
high = 0.15
[variables.omega_c]
distribution = "lognormal"
median = 5e4
sigma = 0.3
"""

#: (label, scheduler, workers): the executor variants, in the order they run.
VARIANTS = (("local pool", None, 1), ("local pool", None, 2),
            ("dask LocalCluster", "local", 1), ("dask LocalCluster", "local", 2))

_MEMORY_SCRIPT = r"""
import json, pickle, resource, sys, time, tracemalloc
from pathlib import Path
from pneumodel.sweeps.files import load_sweep
from pneumodel.sweeps.run import run_sweep
from pneumodel.sweeps.output import read_table

import pneumodel.sweeps.output as output
import pneumodel.sweeps.run as run

def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key + ":"):
            return int(line.split()[1])  # kB

seen = {}
check_tasks, write_table = run.check_tasks, output.write_table

def checked(*args, **kwargs):  # the peak so far, once every run is checked and built
    out = check_tasks(*args, **kwargs)
    seen["check_hwm_kib"] = status("VmHWM")
    return out

def writing(*args, **kwargs):  # resident memory while every row is held, before the write
    seen["rows_rss_kib"] = status("VmRSS")
    return write_table(*args, **kwargs)

run.check_tasks, output.write_table = checked, writing
sweep = load_sweep(sys.argv[1])
start = time.perf_counter()
paths = run_sweep(sweep, Path(sys.argv[2]), workers=int(sys.argv[3]))
wall = time.perf_counter() - start
own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
# The table itself in memory (read after the peaks: it cannot raise them any more).
table = read_table(paths["table"])
frame = int(table.memory_usage(deep=True).sum())
records = table.to_dict("records")
tracemalloc.start()
# as they arrive from a pool worker: one pickle each, so every row has its own key strings
rows = [pickle.loads(pickle.dumps(r)) for r in records]
dicts = tracemalloc.get_traced_memory()[0]
tracemalloc.stop()
print(json.dumps({"self_kib": own, "children_kib": children, "rows": len(table),
                  "parquet_bytes": paths["table"].stat().st_size, "frame_bytes": frame,
                  "dict_bytes": dicts, "wall_s": wall, **seen,
                  "fanout_s": json.loads(paths["summary"].read_text())["wall_time_s"]}))
"""


def cpu_seconds() -> tuple[float, float]:
    """(CPU seconds used by the whole machine since boot, by this process and its reaped
    children): the difference over a stretch of time is what other processes used."""
    ticks = os.sysconf("SC_CLK_TCK")
    with open("/proc/stat") as f:
        fields = [int(x) for x in f.readline().split()[1:9]]
    user, nice, system, _idle, _iowait, irq, softirq, steal = fields
    machine = (user + nice + system + irq + softirq + steal) / ticks
    ours = sum(r.ru_utime + r.ru_stime for r in (resource.getrusage(resource.RUSAGE_SELF),
                                                 resource.getrusage(resource.RUSAGE_CHILDREN)))
    return machine, ours


def write_inputs(folder: Path, samples: int) -> Path:
    """The scenario and a sweep of ``samples`` runs in ``folder``; returns the sweep file."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "short-step.toml").write_text(SCENARIO_TOML)
    path = folder / "sweep.toml"
    path.write_text(SWEEP_TOML.format(samples=samples))
    return path


@dataclass
class Variant:
    """Measurements of one executor variant."""

    label: str
    scheduler: str | None
    workers: int
    runs: int
    end_to_end_s: float = 0.0
    inner_fanout_s: float = 0.0
    parquet: bytes = b""
    enter_s: float = 0.0
    cold_s: float = 0.0
    warm_s: list[float] = field(default_factory=list)
    close_s: float = 0.0
    rows: list = field(default_factory=list)
    load: tuple[float, float] = (0.0, 0.0)
    others_cores: float = 0.0
    loop_ms: float | None = None
    trim: str | None = None

    @property
    def name(self) -> str:
        return f"{self.label}, {self.workers} worker{'s' if self.workers > 1 else ''}"

    @property
    def fanout_s(self) -> float:
        """What run_sweep's fan-out costs: start, first run_all, close."""
        return self.enter_s + self.cold_s + self.close_s

    @property
    def best_warm_s(self) -> float:
        return min(self.warm_s)

    @property
    def startup_s(self) -> float:
        """Paid once: entering open_executor + what the first batch costs beyond a warm one."""
        return self.enter_s + self.cold_s - self.best_warm_s

    @property
    def ms_per_run(self) -> float:
        """Warm wall time per run (the inverse of the steady throughput)."""
        return self.best_warm_s / self.runs * 1e3


def measure_end_to_end(v: Variant, sweep, out: Path) -> None:
    from pneumodel.sweeps.run import run_sweep

    start = time.perf_counter()
    paths = run_sweep(sweep, out, v.scheduler, v.workers)
    v.end_to_end_s = time.perf_counter() - start
    v.inner_fanout_s = json.loads(paths["summary"].read_text())["wall_time_s"]
    v.parquet = paths["table"].read_bytes()


def in_worker(tasks: list) -> tuple[float, str | None]:
    """(ms per run of a plain loop over ``tasks`` where this runs, that process's
    MALLOC_TRIM_THRESHOLD_); one untimed run first. Sent to a worker as one task."""
    from pneumodel.sweeps.run import run_point

    run_point(tasks[0])
    start = time.perf_counter()
    for task in tasks:
        run_point(task)
    return ((time.perf_counter() - start) / len(tasks) * 1e3,
            os.environ.get("MALLOC_TRIM_THRESHOLD_"))


def measure_fanout(v: Variant, tasks: list, repeats: int, loop_runs: int) -> None:
    from pneumodel.executors import open_executor, run_all
    from pneumodel.sweeps.run import run_point

    start = time.perf_counter()
    with open_executor(v.scheduler, v.workers) as executor:
        v.enter_s = time.perf_counter() - start
        t = time.perf_counter()
        results = run_all(run_point, tasks, executor)
        v.cold_s = time.perf_counter() - t
        v.rows = [r for r, _ in results]
        for k in range(repeats):
            # New run numbers: Dask's executor submits with pure=True, so the very same
            # tasks could be answered from results it still holds instead of being run.
            again = [dataclasses.replace(task, run=task.run + (k + 1) * len(tasks))
                     for task in tasks]
            t = time.perf_counter()
            run_all(run_point, again, executor)
            v.warm_s.append(time.perf_counter() - t)
        if v.workers == 1:
            v.loop_ms, v.trim = executor.submit(in_worker, tasks[:loop_runs]).result()
        t = time.perf_counter()
    v.close_s = time.perf_counter() - t


_MALLOC_SCRIPT = r"""
import json, os, sys, time
from pneumodel.sweeps.files import load_sweep
from pneumodel.sweeps.run import check_tasks, run_point, tasks_of

tasks = tasks_of(load_sweep(sys.argv[1]))[:int(sys.argv[2])]
check_tasks(tasks)
run_point(tasks[0])
start = time.perf_counter()
for task in tasks:
    run_point(task)
print(json.dumps((time.perf_counter() - start) / len(tasks) * 1e3))
"""


def measure_malloc(sweep_path: Path, runs: int, trim: str | None, env: dict[str, str]
                   ) -> float:
    """ms per run of a plain serial loop in a fresh process, MALLOC_TRIM_THRESHOLD_ = trim."""
    env = {k: v for k, v in env.items() if k != "MALLOC_TRIM_THRESHOLD_"}
    if trim is not None:
        env["MALLOC_TRIM_THRESHOLD_"] = trim
    proc = subprocess.run([sys.executable, "-c", _MALLOC_SCRIPT, str(sweep_path), str(runs)],
                          capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"malloc subprocess failed: {proc.stderr.strip()[-2000:]}")
    return float(proc.stdout.strip().splitlines()[-1])


def restore_environ(saved: dict[str, str]) -> dict[str, str]:
    """Put ``os.environ`` back to ``saved``; returns what had been set or changed meanwhile.

    Dask's Nanny sets ``distributed.nanny.pre-spawn-environ`` (MALLOC_TRIM_THRESHOLD_,
    OMP_NUM_THREADS, ...) in the environment of the process that starts the LocalCluster and
    leaves it there: every later subprocess would inherit it.
    """
    changed = {k: v for k, v in os.environ.items() if saved.get(k) != v}
    os.environ.clear()
    os.environ.update(saved)
    return changed


def measure_memory(sweep_path: Path, out: Path, workers: int, env: dict[str, str]) -> dict:
    """run_sweep in a fresh subprocess; its peaks (KiB), the table's sizes (bytes)."""
    proc = subprocess.run([sys.executable, "-c", _MEMORY_SCRIPT, str(sweep_path), str(out),
                           str(workers)], capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"memory subprocess failed: {proc.stderr.strip()[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def print_variants(variants: Sequence[Variant]) -> None:
    table = [["executor", "end-to-end [s]", "runs/s", "of which fan-out [s]", "fan-out [s]",
              "runs/s", "enter [s]", "first batch [s]", "warm batch [s]", "close [s]",
              "start-up [s]", "warm runs/s", "ms/run", "load 1 min", "others [cores]"]]
    for v in variants:
        table.append([
            v.name, f"{v.end_to_end_s:.2f}", f"{v.runs / v.end_to_end_s:.1f}",
            f"{v.inner_fanout_s:.2f}", f"{v.fanout_s:.2f}", f"{v.runs / v.fanout_s:.1f}",
            f"{v.enter_s:.2f}", f"{v.cold_s:.2f}", f"{v.best_warm_s:.2f}", f"{v.close_s:.2f}",
            f"{v.startup_s:.2f}", f"{v.runs / v.best_warm_s:.1f}", f"{v.ms_per_run:.1f}",
            f"{v.load[0]:.1f} -> {v.load[1]:.1f}", f"{v.others_cores:.2f}"])
    print_table(table)


def print_speedups(variants: Sequence[Variant]) -> None:
    table = [["executor", "end-to-end 1 -> 2", "", "fan-out 1 -> 2", "", "warm per-run 1 -> 2",
              ""]]
    for label in dict.fromkeys(v.label for v in variants):
        one = next(v for v in variants if v.label == label and v.workers == 1)
        two = next(v for v in variants if v.label == label and v.workers == 2)
        cells = [label]
        for a, b in ((one.end_to_end_s, two.end_to_end_s), (one.fanout_s, two.fanout_s),
                     (one.best_warm_s, two.best_warm_s)):
            cells += [f"{a / b:.2f}x", verdict(round(a / b, 2) >= TARGET_SPEEDUP)]
        table.append(cells)
    print_table(table)


def print_memory(small: dict, large: dict) -> None:
    table = [["runs", "parent peak [MiB]", "peak after check [MiB]", "RSS, rows held [MiB]",
              "largest worker peak [MiB]", "parquet [kB]", "rows as dicts [MiB]",
              "pandas frame [MiB]", "run_sweep [s]", "fan-out runs/s"]]
    for m in (small, large):
        table.append([str(m["rows"]), f"{m['self_kib'] / 1024:.1f}",
                      f"{m['check_hwm_kib'] / 1024:.1f}", f"{m['rows_rss_kib'] / 1024:.1f}",
                      f"{m['children_kib'] / 1024:.1f}", f"{m['parquet_bytes'] / 1000:.1f}",
                      f"{m['dict_bytes'] / 2**20:.2f}", f"{m['frame_bytes'] / 2**20:.2f}",
                      f"{m['wall_s']:.1f}", f"{m['rows'] / m['fanout_s']:.1f}"])
    print_table(table)
    print("parent peak: RUSAGE_SELF ru_maxrss after run_sweep; peak after check: VmHWM when "
          "check_tasks returns (every run checked, the library loaded); RSS, rows held: VmRSS "
          "when write_table is called; largest worker: RUSAGE_CHILDREN ru_maxrss.")
    extra = large["rows"] - small["rows"]

    def growth(key: str) -> float:  # MiB per 1000 rows, from KiB
        return (large[key] - small[key]) / 1024 * 1000 / extra

    parent, held, worker = growth("self_kib"), growth("rows_rss_kib"), growth("children_kib")
    table_mem = (large["dict_bytes"] + large["frame_bytes"]) / large["rows"] * 1000 / 2**20
    print(f"growth per 1000 rows ({small['rows']} -> {large['rows']} runs): parent peak "
          f"{parent:+.2f} MiB, RSS with rows held {held:+.2f} MiB, largest worker peak "
          f"{worker:+.2f} MiB, parquet "
          f"{(large['parquet_bytes'] - small['parquet_bytes']) * 1000 / extra / 1000:+.1f} kB")
    print(f"the table itself per 1000 rows: {table_mem:.2f} MiB in memory (rows as dicts + "
          f"pandas frame), {large['parquet_bytes'] / large['rows']:.0f} B/row in the Parquet "
          f"file")
    bound = 2 * table_mem + 2
    print(f"growth per 1000 rows within 2x the table + 2 MiB of RSS noise ({bound:.2f} MiB): "
          f"parent peak {verdict(parent <= bound)}, RSS with rows held {verdict(held <= bound)}, "
          f"largest worker {verdict(worker <= bound)}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help=f"{QUICK_RUNS} runs, memory check {QUICK_MEMORY_RUNS} vs "
                             f"{QUICK_RUNS} runs, --repeats 1")
    parser.add_argument("--runs", type=int, default=None,
                        help=f"runs of the timed sweeps (default {RUNS}, quick {QUICK_RUNS})")
    parser.add_argument("--memory-runs", type=int, default=None,
                        help=f"runs of the large memory sweep (default {MEMORY_RUNS}, quick "
                             f"{QUICK_MEMORY_RUNS})")
    parser.add_argument("--repeats", type=int, default=None,
                        help="warm run_all batches per executor, best taken (default 3, "
                             "quick 1)")
    parser.add_argument("--no-memory", action="store_true", help="skip the memory check")
    parser.add_argument("--keep", action="store_true",
                        help="keep the temporary folder (inputs, outputs, cache)")
    args = parser.parse_args(argv)
    runs = args.runs or (QUICK_RUNS if args.quick else RUNS)
    memory_runs = args.memory_runs or (QUICK_MEMORY_RUNS if args.quick else MEMORY_RUNS)
    repeats = args.repeats or (1 if args.quick else 3)
    loop_runs = QUICK_LOOP_RUNS if args.quick else LOOP_RUNS

    root = Path(tempfile.mkdtemp(prefix="pneumodel-bench-sweep-"))
    # Set before anything builds: the pool's and Dask's workers inherit it.
    os.environ["PNEUMODEL_CACHE_DIR"] = str(root / "cache")
    environ = dict(os.environ)  # restored after each LocalCluster, given to the subprocesses

    from pneumodel.sweeps.files import load_sweep
    from pneumodel.sweeps.run import tasks_of

    print(f"Benchmark: pneumodel sweep, Monte Carlo over mass U[0.08, 0.15] kg and omega_c "
          f"lognormal(median 5e4, sigma 0.3), ADRC, short step 0.05 s (50 000 samples); "
          f"{runs} runs per variant, warm batches best of {repeats}")
    for line in machine_facts():
        print(line)
    import dask
    import distributed
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} at the start; "
          f"dask {dask.__version__}, distributed {distributed.__version__}; "
          f"PNEUMODEL_CACHE_DIR = {root / 'cache'} (fresh); inputs and outputs in {root}")
    print()
    try:
        sweep_path = write_inputs(root / "inputs", runs)
        warm_path = write_inputs(root / "inputs-warm", 1)
        from pneumodel.executors import open_executor
        from pneumodel.sweeps.run import run_sweep

        print("warm-up: one-run serial sweep (compiles into the fresh cache) ...", end="",
              flush=True)
        t = time.perf_counter()
        run_sweep(load_sweep(warm_path), root / "out" / "warm-up", workers=1)
        print(f" {time.perf_counter() - t:.2f} s", flush=True)
        print("warm-up: first LocalCluster of the process (1 worker), started and closed ...",
              end="", flush=True)
        t = time.perf_counter()
        with open_executor("local", 1):
            pass
        print(f" {time.perf_counter() - t:.2f} s", flush=True)
        leaked = restore_environ(environ)
        print("  it set in this process's environment (restored after each cluster): "
              + (", ".join(f"{k}={v}" for k, v in sorted(leaked.items())) or "nothing"))

        sweep = load_sweep(sweep_path)
        tasks = tasks_of(sweep)
        print(f"{len(tasks)} runs; one pickled task: {len(pickle.dumps(tasks[0]))} bytes")
        variants = []
        for label, scheduler, workers in VARIANTS:
            v = Variant(label, scheduler, workers, len(tasks))
            load0, cpu0, t0 = os.getloadavg()[0], cpu_seconds(), time.perf_counter()
            print(f"{v.name}: run_sweep ...", end="", flush=True)
            measure_end_to_end(v, sweep, root / "out" / f"{scheduler or 'pool'}-{workers}")
            restore_environ(environ)
            print(f" {v.end_to_end_s:.2f} s; fan-out ...", end="", flush=True)
            measure_fanout(v, tasks, repeats, loop_runs)
            restore_environ(environ)
            v.load = (load0, os.getloadavg()[0])
            cpu1 = cpu_seconds()
            v.others_cores = ((cpu1[0] - cpu0[0]) - (cpu1[1] - cpu0[1])) / (
                time.perf_counter() - t0)
            print(f" {v.fanout_s:.2f} s, warm {', '.join(f'{w:.2f}' for w in v.warm_s)} s",
                  flush=True)
            variants.append(v)

        trim = next((v.trim for v in variants if v.scheduler and v.trim), None) or DASK_TRIM
        malloc: dict[str | None, list[float]] = {None: [], trim: []}
        for value in (None, trim) * (1 if args.quick else 2):  # alternated, best of each
            print(f"plain loop of {loop_runs} runs in a fresh process, MALLOC_TRIM_THRESHOLD_ "
                  f"{'unset' if value is None else '= ' + value} ...", end="", flush=True)
            malloc[value].append(measure_malloc(sweep_path, loop_runs, value, environ))
            print(f" {malloc[value][-1]:.1f} ms/run", flush=True)

        memory = None
        if not args.no_memory:
            cpu0, t0 = cpu_seconds(), time.perf_counter()
            memory = []
            for n in (runs, memory_runs):
                print(f"memory: {n}-run sweep, local pool, 2 workers, fresh subprocess ...",
                      end="", flush=True)
                path = write_inputs(root / f"inputs-memory-{n}", n)
                memory.append(measure_memory(path, root / "out" / f"memory-{n}", 2, environ))
                print(f" {memory[-1]['wall_s']:.1f} s", flush=True)
            cpu1 = cpu_seconds()
            memory_others = ((cpu1[0] - cpu0[0]) - (cpu1[1] - cpu0[1])) / (
                time.perf_counter() - t0)
    finally:
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)

    print()
    print(f"Sweep of {runs} runs on each executor:")
    print_variants(variants)
    print("end-to-end: run_sweep (check, fan-out, parquet, sweep.json, figures), of which "
          "fan-out: its sweep.json wall_time_s; fan-out: open_executor + run_all, timed "
          "alone: enter + first batch + close; warm batch: best later run_all on the same "
          "executor; start-up = enter + first batch - warm batch; ms/run = warm batch / runs; "
          "load 1 min: os.getloadavg() before and after the variant; others: CPU used by "
          "other processes during the variant (/proc/stat busy time minus this process and "
          "its children), in cores on average: above ~0.1 the 2-worker rows are not clean.")
    print()
    print(f"Speed-up from 1 to 2 workers (target >= {TARGET_SPEEDUP}x):")
    print_speedups(variants)
    print()
    by = {(v.scheduler, v.workers): v for v in variants}
    for w in (1, 2):
        pool, dk = by[(None, w)], by[("local", w)]
        print(f"Dask overhead vs local pool at {w} worker{'s' if w > 1 else ''}: "
              f"{dk.ms_per_run - pool.ms_per_run:+.2f} ms/run warm "
              f"({dk.ms_per_run:.2f} vs {pool.ms_per_run:.2f} ms/run, "
              f"{(dk.ms_per_run / pool.ms_per_run - 1) * 100:+.0f} %); start-up "
              f"{dk.startup_s:.2f} s vs {pool.startup_s:.2f} s")
    serial, dk1 = by[(None, 1)], by[("local", 1)]
    best = {k: min(v) for k, v in malloc.items()}
    if serial.loop_ms and dk1.loop_ms:
        print(f"  at 1 worker, the simulation itself: a plain loop over {loop_runs} runs takes "
              f"{dk1.loop_ms:.1f} ms/run inside the Dask worker vs {serial.loop_ms:.1f} in "
              f"this process ({dk1.loop_ms - serial.loop_ms:+.1f} ms); scheduling, pickling "
              f"and transfer: the rest, {dk1.ms_per_run - dk1.loop_ms:+.1f} ms/run")
    print(f"  the Dask worker's MALLOC_TRIM_THRESHOLD_ = {dk1.trim} (this process: "
          f"{environ.get('MALLOC_TRIM_THRESHOLD_')}); the same plain loop in fresh "
          f"processes (best of {len(malloc[None])}): {best[None]:.1f} ms/run unset, "
          f"{best[trim]:.1f} ms/run with {trim} ({(best[trim] / best[None] - 1) * 100:+.0f} %)")
    for w in (1, 2):
        dk = by[("local", w)]
        print(f"Dask cluster at {w} worker{'s' if w > 1 else ''}: LocalCluster + Client start "
              f"{dk.enter_s:.2f} s, workers' first tasks (import, library load) "
              f"{dk.cold_s - dk.best_warm_s:.2f} s, close {dk.close_s:.2f} s")
    print()
    first = variants[0]
    same = all(v.parquet == first.parquet for v in variants)
    rows_same = all(v.rows == first.rows for v in variants)
    print(f"results.parquet byte-identical across the {len(variants)} variants: "
          f"{'yes' if same else 'NO'} ({len(first.parquet)} bytes; "
          + ", ".join(f"{v.name}: {'=' if v.parquet == first.parquet else '!='}"
                      for v in variants[1:]) + f"); fan-out rows equal: "
          f"{'yes' if rows_same else 'NO'}")
    if memory is not None:
        print()
        print("Peak memory (run_sweep in a fresh subprocess, local pool, 2 workers, no "
              "trajectories; ru_maxrss):")
        print_memory(*memory)
        print(f"other processes used {memory_others:.2f} cores on average during the memory "
              f"check (its runs/s are not clean above ~0.1)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
