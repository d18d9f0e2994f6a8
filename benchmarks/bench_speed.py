"""Issue #11's benchmark: the compiled loop against a hand-written loop, batched runs, tuning.

Everything is measured in this one run, on this machine (``uptime`` is printed: the numbers
of a loaded machine are slower, the ratios less so).

1. **The loop.** The thesis free run with ADRC (600 000 samples at T_s = 1 us, RK4 x 2)
   by five methods, each time for the whole run and its ratio to the hand-written C loop
   (``benchmarks/handwritten/thesis_adrc_loop.c``, compiled with the package's flags):
   the package's compiled loop with the branch-aware generator (the default) and with
   casadi's own C generator (chunk calls only: the C code and the ctypes call), the casadi
   VM (chunk calls over the first 20 000 samples, extrapolated) and the per-step Python loop
   of ``bench_simulate.py`` (2 000 samples, extrapolated). The hand-written loop and the
   branch-aware loop are first checked to agree (x to 1e-9 relative, equal switch counts).
2. **Batched runs.** K runs of the thesis preset with different gains (omega_c spread over
   [2e4, 8e4] rad/s), as K separate :func:`simulate` calls and as one
   :func:`simulate_batch`; the speed-up per run, for full 0.6 s runs and for short
   0.02 s runs (where the per-call work of Python dominates), K = 1, 2, 4, 8.
3. **Tuning.** Wall time per committed tuning job, from ``tuning/results/*.json``
   (recorded when the job ran; ``--tune NAME`` also runs a job now and times it).

Run ``python benchmarks/bench_speed.py`` (about 2 min; ``--quick`` for a smoke run).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_handwritten import measure_handwritten, setup  # noqa: E402
from bench_simulate import NumpyLoop, make_setup  # noqa: E402

from pneumodel.parameters import load_preset  # noqa: E402
from pneumodel.simulation.inputs import sample_inputs  # noqa: E402
from pneumodel.simulation.runner import (  # noqa: E402
    CHUNK,
    RunRequest,
    _caller,
    build_loop,
    simulate,
    simulate_batch,
)
from pneumodel.simulation.scenarios import get_scenario  # noqa: E402


def chunk_calls(codegen: str, repeats: int, compiled: bool = True,
                n_limit: int | None = None) -> tuple[float, int]:
    """Best time [s] of the chunk calls of the thesis free ADRC run (inputs prepared
    beforehand) and the samples run."""
    s = make_setup("adrc", "free")
    fn = _caller(build_loop(s.options, compiled=compiled, codegen=codegen))
    n = s.n_samples if n_limit is None else min(n_limit, s.n_samples)
    inputs = [np.asfortranarray(sample_inputs(s.scenario, (k0 + np.arange(CHUNK)) *
                                              s.sample_time)) for k0 in range(0, n, CHUNK)]
    best = float("inf")
    for _ in range(repeats):
        X = s.x0.copy()
        start = time.perf_counter()
        for W in inputs:
            X_end, _ = fn(X, W, s.params)
            X = np.array(X_end).ravel()
        best = min(best, time.perf_counter() - start)
    return best, len(inputs) * CHUNK


def loop_section(repeats: int, quick: bool) -> list[tuple[str, float]]:
    _, _, _, n, substeps = setup()
    hand = measure_handwritten(repeats)
    rows = [("hand-written C loop (same scheme)", hand)]
    rows.append(("pneumodel compiled, branch-aware C", chunk_calls("branching", repeats)[0]))
    rows.append(("pneumodel compiled, casadi's C", chunk_calls("casadi", repeats)[0]))
    t_vm, n_vm = chunk_calls("casadi", 1, compiled=False, n_limit=10_000 if quick else 20_000)
    rows.append((f"casadi VM (extrapolated from {n_vm} samples)", t_vm / n_vm * n))
    s = make_setup("adrc", "free")
    n_py = 500 if quick else 2000
    _, t_py = NumpyLoop(s.options, "math").run(s, n_py)
    rows.append((f"Python per-step loop (extrapolated from {n_py} samples)", t_py / n_py * n))
    print(f"\n1. The loop: thesis free run, ADRC, {n} samples, RK4 x {substeps} "
          f"(best of {repeats})")
    print(f"   {'method':<58} {'time [s]':>9} {'ratio':>8}")
    for name, t in rows:
        print(f"   {name:<58} {t:9.4f} {t / hand:8.2f}")
    ours = rows[1][1]
    print(f"   target: compiled <= 1.0 x hand-written: {ours / hand:.2f} "
          f"({'PASS' if ours <= hand else 'MISS'})")
    return rows


def _requests(k: int, duration: float) -> list[RunRequest]:
    sc = dataclasses.replace(get_scenario("free"), duration=duration)
    omegas = np.geomspace(2e4, 8e4, k) if k > 1 else [5e4]
    return [RunRequest("adrc", sc, gains={"omega_c": float(w)}) for w in omegas]


def batch_section(repeats: int, quick: bool) -> None:
    print("\n2. Batched runs: K runs (ADRC, free, omega_c spread) as K simulate() calls vs "
          "one simulate_batch()")
    print(f"   {'run length':<12} {'K':>3} {'separate [s/run]':>17} {'batched [s/run]':>16} "
          f"{'speed-up':>9}")
    for duration in ((0.02,) if quick else (0.6, 0.02)):
        for k in ((1, 4) if quick else (1, 2, 4, 8)):
            reqs = _requests(k, duration)
            simulate_batch(reqs)  # build (or load) the K-run library first
            for r in reqs:
                simulate(r.controller, r.scenario, gains=r.gains)
            sep = bat = float("inf")
            for _ in range(repeats):
                start = time.perf_counter()
                for r in reqs:
                    simulate(r.controller, r.scenario, gains=r.gains)
                sep = min(sep, (time.perf_counter() - start) / k)
                start = time.perf_counter()
                out = simulate_batch(reqs)
                bat = min(bat, (time.perf_counter() - start) / k)
            assert all(not isinstance(o, Exception) for o in out)
            print(f"   {duration:<10g} s {k:>3} {sep:17.4f} {bat:16.4f} {sep / bat:9.2f}")


def tuning_section(tune: list[str]) -> None:
    print("\n3. Tuning jobs (recorded in tuning/results when each job ran):")
    print(f"   {'job':<28} {'total [s]':>9} {'gradient [s]':>12} {'baseline [s]':>12} "
          f"{'exact evals':>11} {'J recommended':>13}")
    results = sorted((HERE.parent / "tuning" / "results").glob("*.json"))
    for path in results:
        d = json.loads(path.read_text())
        print(f"   {path.stem:<28} {d['wall_time_s']:9.1f} "
              f"{(d.get('gradient') or {}).get('wall_time_s', float('nan')):12.1f} "
              f"{(d.get('baseline') or {}).get('wall_time_s', float('nan')):12.1f} "
              f"{d.get('exact_evaluations', 0):11d} {d['recommended']['exact_cost']:13.5f}")
    for name in tune:
        job = HERE.parent / "tuning" / "jobs" / f"{name}.toml"
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            subprocess.run([sys.executable, "-m", "pneumodel", "tune", str(job), "--out",
                            f"{tmp}/out"], check=True, env={**os.environ, "CI": "true"},
                           stdout=subprocess.DEVNULL)
            wall = time.perf_counter() - start
            d = json.loads(Path(f"{tmp}/out/result.json").read_text())
        print(f"   {name + ' (now)':<28} {wall:9.1f} {d['gradient']['wall_time_s']:12.1f} "
              f"{d['baseline']['wall_time_s']:12.1f} {d['exact_evaluations']:11d} "
              f"{d['recommended']['exact_cost']:13.5f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="1 repeat, fewer samples and K")
    ap.add_argument("--tune", action="append", default=[], metavar="JOB",
                    help="also run tuning/jobs/JOB.toml now and time it (repeatable)")
    args = ap.parse_args()
    repeats = 1 if args.quick else args.repeats
    print(f"machine: {os.cpu_count()} cores, {os.getloadavg()[0]:.2f} load (1 min)")
    load_preset()
    loop_section(repeats, args.quick)
    batch_section(min(repeats, 3), args.quick)
    tuning_section(args.tune)


if __name__ == "__main__":
    main()
