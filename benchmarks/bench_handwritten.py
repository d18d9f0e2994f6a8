"""pneumodel's compiled loop against a hand-written C loop of the same model and scheme.

Issue #11's first target: the generated closed loop at most 1.0x the time of a loop a person
writes by hand for the same model and the same numeric scheme. The hand-written loop is
``benchmarks/handwritten/thesis_adrc_loop.c`` (thesis preset, ADRC, scenario ``free``,
600 000 samples at T_s = 1 us, RK4 x 2 per sample): only the open port's flow law is
evaluated, the subsonic power once per flow evaluation. It is compiled here with the package's
own flags (``pneumodel.codegen.compile.CFLAGS``) into a temporary folder (nothing is cached or
committed) and called through ctypes with the package's parameter values.

Checks before timing (printed): the hand-written loop follows the package's trajectory
sample by sample until the relay first decides differently on round-off (the first samples
agree to ~1e-15 relative), and its valve on-switch counts over the whole run agree with the
package's to within a few percent (a limit cycle at the sample rate: counts are robust, the
exact sequence is not).

Timed (best of ``--repeats``, one process): the package's compiled chunk calls alone (the C
code and ctypes marshalling, 60 calls of 10 000 samples) and the hand-written loop over the
same run in one call. Printed: both times and their ratio (the target is <= 1.0).

Run ``python benchmarks/bench_handwritten.py`` (``--repeats 5`` by default).
"""

from __future__ import annotations

import argparse
import ctypes
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pneumodel.codegen.compile import CFLAGS
from pneumodel.parameters import load_preset
from pneumodel.simulation.inputs import (
    derived_constants,
    initial_state,
    run_constants,
    slot_values,
)
from pneumodel.simulation.runner import prepare, simulate

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "handwritten" / "thesis_adrc_loop.c"
#: Order of the C loop's parameter array (the enum PAR_* in the source).
ORDER = ("mass", "beta", "f_coulomb", "p_atm", "p_supply", "stroke", "x_inact", "k_obj",
         "x_obj", "k_tilde", "m_tilde", "b_tilde", "p_sum", "k_gas", "A1", "A2", "Ap", "kRT",
         "C1", "C2", "P_cr", "km1_k", "psi_lin", "flow_coeff", "wall_on", "sample_time",
         "omega_c", "b_hat_1", "b_hat_2", "eso_l1", "eso_l2", "valve_threshold")


def build(tmp: Path) -> ctypes.CDLL:
    lib = tmp / "thesis_adrc_loop.so"
    subprocess.run(["gcc", *CFLAGS, str(SOURCE), "-o", str(lib), "-lm"], check=True)
    so = ctypes.CDLL(str(lib))
    dp, lp, ip = (np.ctypeslib.ndpointer(t, flags="C") for t in (np.float64, np.int64,
                                                                  np.int32))
    so.thesis_adrc_loop.argtypes = [dp, dp, dp, ctypes.c_long, ctypes.c_int, dp,
                                    ctypes.c_void_p, lp, ip]
    so.thesis_adrc_loop.restype = None
    return so


def setup():
    """Parameters, initial state, reference and substeps of the thesis free run (ADRC)."""
    preset = load_preset()
    sc, cfg, options, _ = prepare("adrc", "free", preset)
    layout = options.layout
    par = cfg.parameters
    derived = derived_constants(par)
    gains = cfg.gains["adrc"].as_dict()
    slots = slot_values(layout, gains, derived)
    values = {**par.as_dict(), **derived, **slots,
              **run_constants(layout, slots, cfg.simulation.sample_time),
              "wall_on": 0.0, "sample_time": cfg.simulation.sample_time,
              "omega_c": gains["omega_c"], "valve_threshold": gains["valve_threshold"]}
    p = np.array([values[n] for n in ORDER], dtype=float)
    X0 = initial_state(layout, par, sc)
    n = int(round(sc.duration / cfg.simulation.sample_time))
    x_ref = np.ascontiguousarray(sc.sample_inputs(np.arange(n) * cfg.simulation.sample_time)[0])
    return p, X0, x_ref, n, options.substeps


def run_handwritten(so, p, X0, x_ref, n, substeps, x_out=None):
    s = np.array(X0[:4], dtype=float)
    # ESO states as the package starts them: z1 = the chamber's pressure, z2 = 0, u = 0.
    eso = np.array([X0[2], 0.0, 0.0, X0[3], 0.0, 0.0])
    counts = np.zeros(4, dtype=np.int64)
    modes = np.zeros(2, dtype=np.int32)
    out = None if x_out is None else x_out.ctypes.data_as(ctypes.c_void_p)
    so.thesis_adrc_loop(s, eso, x_ref, n, substeps, p, out, counts, modes)
    return s, counts


def measure_handwritten(repeats: int) -> float:
    """Check the hand-written loop against the package's run (printed), then return its best
    time [s] over ``repeats`` runs."""
    p, X0, x_ref, n, substeps = setup()
    with tempfile.TemporaryDirectory() as tmp:
        so = build(Path(tmp))
        x_hand = np.zeros(n)
        _, counts = run_handwritten(so, p, X0, x_ref, n, substeps, x_hand)
        ref = simulate("adrc", "free", window=(0.0, 0.6))
        x_pkg = ref.window["x"]
        rel = np.abs(x_hand - x_pkg) / np.maximum(np.abs(x_pkg), 1e-12)
        first = int(np.argmax(rel > 1e-9)) if np.any(rel > 1e-9) else n
        pkg_counts = np.array(ref.metrics["valve_excitations"])
        dev = np.abs(counts - pkg_counts) / pkg_counts
        print(f"agreement: x within 1e-9 relative for the first {first} of {n} samples "
              f"(max rel. difference before that {rel[:first].max():.1e})")
        print(f"on-switch counts V1..V4: hand-written {counts.tolist()}, pneumodel "
              f"{pkg_counts.tolist()} (largest difference {dev.max() * 100:.2f} %)")
        hand = float("inf")
        for _ in range(repeats):
            start = time.perf_counter()
            run_handwritten(so, p, X0, x_ref, n, substeps)
            hand = min(hand, time.perf_counter() - start)
    return hand


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    sys.path.insert(0, str(HERE))
    from bench_bench import loop_time  # the package's compiled chunk calls, timed alone

    hand = measure_handwritten(args.repeats)
    pkg, _, _ = loop_time("adrc", "free", load_preset(), args.repeats)
    print(f"compiled loop (pneumodel, chunk calls): {pkg:.4f} s")
    print(f"hand-written C loop (same scheme):      {hand:.4f} s")
    verdict = "PASS" if pkg <= hand else "MISS"
    print(f"ratio pneumodel / hand-written: {pkg / hand:.2f} (target <= 1.0: {verdict})")


if __name__ == "__main__":
    main()
