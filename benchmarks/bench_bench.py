"""Benchmark a 0.6 s run on the realistic bench beside the thesis preset's free run.

Issue #9's target: a 0.6 s bench run (controller at 1 kHz) takes <= 20 ms of simulation time
compiled. Measured here, in one process, after a warm-up run of each (which fills the build
cache):

* ``loop``: the compiled chunk calls alone (C code and ctypes marshalling), best of
  ``--repeats``;
* ``run``: ``metrics["wall_time_s"]`` of :func:`pneumodel.simulation.runner.simulate`
  (compiled calls plus the runner's inputs, checks, metrics and decimation), best of
  ``--repeats``;

for ADRC on ``bench-steps`` with the bench-fast preset (600 samples, ETDRK4 x 10 per sample)
and on the thesis ``free`` run (600 000 samples, RK4 x 2), and the ratios between them. Also
the cost per plant step (bench: ETDRK4 with four ISO 6358 valves, friction, the end-stop
constraints; thesis: RK4 with the orifice law). Nothing is asserted: targets print PASS/MISS.

Run ``python benchmarks/bench_bench.py`` (``--repeats 7`` by default, ``--quick`` for 2).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from pneumodel.parameters import load_preset
from pneumodel.simulation.inputs import initial_state, parameter_vector, sensor_noise
from pneumodel.simulation.runner import _caller, build_loop, chunk_length, prepare, simulate

TARGET_BENCH_RUN_S = 0.020


def loop_time(controller: str, scenario: str, preset, repeats: int) -> tuple[float, int, int]:
    """Best time of the compiled chunk calls of one run [s], samples, substeps per sample."""
    sc, cfg, options, _ = prepare(controller, scenario, preset)
    chunk = chunk_length(options, cfg.simulation.sample_time)
    fn = _caller(build_loop(options, chunk=chunk))
    layout = options.layout
    p = parameter_vector(layout, cfg.parameters, cfg.gains[controller].as_dict(),
                         cfg.simulation, sc, cfg.bench)
    n = int(round(sc.duration / cfg.simulation.sample_time))
    inputs = []
    noise = sensor_noise(cfg.bench, n) if layout.bench else None
    for k0 in range(0, n, chunk):
        t = (k0 + np.arange(chunk)) * cfg.simulation.sample_time
        W = sc.sample_inputs(t)
        if noise is not None:
            m = min(chunk, n - k0)
            W = np.vstack([W, np.pad(noise[:, k0:k0 + m], ((0, 0), (0, chunk - m)))])
        inputs.append(np.ascontiguousarray(W))
    best = float("inf")
    for _ in range(repeats):
        X = initial_state(layout, cfg.parameters, sc, cfg.bench)
        start = time.perf_counter()
        for W in inputs:
            X_end, _ = fn(X, W, p)
            X = np.asarray(X_end).ravel()
        best = min(best, time.perf_counter() - start)
    return best, n, options.substeps


def run_time(controller: str, scenario: str, preset, repeats: int) -> float:
    simulate(controller, scenario, preset)  # warm-up: build cache, page cache
    return min(simulate(controller, scenario, preset).metrics["wall_time_s"]
               for _ in range(repeats))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--quick", action="store_true", help="2 repeats")
    args = ap.parse_args()
    repeats = 2 if args.quick else args.repeats
    cases = [("bench-fast", "bench-steps", "adrc", load_preset("bench-fast")),
             ("thesis", "free", "adrc", load_preset())]
    rows = []
    for name, scenario, controller, preset in cases:
        run = run_time(controller, scenario, preset, repeats)
        loop, n, sub = loop_time(controller, scenario, preset, repeats)
        rows.append((name, scenario, n, sub, loop, run, loop / (n * sub)))
    print(f"{'preset':<11} {'scenario':<12} {'samples':>8} {'substeps':>8} {'loop [s]':>9} "
          f"{'run [s]':>9} {'per plant step [us]':>20}")
    for name, scenario, n, sub, loop, run, per in rows:
        print(f"{name:<11} {scenario:<12} {n:>8} {sub:>8} {loop:>9.4f} {run:>9.4f} "
              f"{per * 1e6:>20.3f}")
    bench, thesis = rows
    print(f"\nbench run / thesis run: {bench[5] / thesis[5]:.3f} (loop {bench[4] / thesis[4]:.3f})")
    print(f"bench plant step / thesis plant step: {bench[6] / thesis[6]:.1f}x")
    verdict = "PASS" if bench[5] <= TARGET_BENCH_RUN_S else "MISS"
    print(f"target: 0.6 s bench run <= {TARGET_BENCH_RUN_S * 1e3:g} ms of simulation time: "
          f"{bench[5] * 1e3:.1f} ms (loop alone {bench[4] * 1e3:.1f} ms) -> {verdict}")


if __name__ == "__main__":
    main()
