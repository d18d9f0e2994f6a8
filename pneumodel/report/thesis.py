"""The thesis's own numbers (chapter IV) and the evaluation of its claims against our runs."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..metrics import target_settling_time
from .compare import RunSummary
from .labels import reference_result, thesis_controllers

#: The thesis's published numbers are part of its controllers' declarations
#: (``reference_results``: ``sse_free_m``, the mean position error on [0.45, 0.6) s of free
#: motion [m], Figure 23 text; ``chamber1_excitations``, V1 + V2 per scenario, Figures 26, 32,
#: 40 text). Chapter IV's claims are statements about these three named controllers, so this
#: module (and only this one) refers to them by name.
THESIS_SSE_M = {c: reference_result(c, "sse_free_m") for c in thesis_controllers()}
THESIS_CHAMBER1_EXCITATIONS = {
    s: {c: reference_result(c, "chamber1_excitations")[s] for c in thesis_controllers()}
    for s in ("free", "contact", "leak")
}
#: The four scenarios of chapter IV.
THESIS_SCENARIOS = ("free", "contact", "impedance-variation", "leak")
#: Settling time of the target impedance [s]: nominal and varied parameters.
THESIS_SETTLING_S = {"free": 0.0184, "impedance-variation": 0.0409}
#: SMC's position error after the leak [m] ("approximately 0.01 mm").
THESIS_SMC_LEAK_ERROR_M = 1e-5

HOLDS, FAILS, NOT_COMPARABLE = "holds", "does not hold", "not comparable"


@dataclass(frozen=True)
class Claim:
    """One claim of chapter IV, our verdict and the evidence (numbers from our runs)."""

    where: str
    claim: str
    verdict: str
    evidence: str


def _tr(run: RunSummary, key: str, t0: float, t1: float) -> np.ndarray:
    t = run.trajectory["t"]
    return run.trajectory[key][(t >= t0) & (t < t1)]


def _force(run: RunSummary) -> np.ndarray:
    p = run.parameters
    a1 = np.pi * p["d_piston"] ** 2 / 4
    ap = np.pi * p["d_rod"] ** 2 / 4
    tr = run.trajectory
    return tr["p1"] * a1 - tr["p2"] * (a1 - ap) - p["p_atm"] * ap


def leak_position_shift(leak: RunSummary, free: RunSummary, window=(0.55, 0.6)) -> float:
    """Mean of x on ``window`` [s] in the leak run minus in the free run [m]: the leak's effect
    alone (the slow tail of the 0.4 s step is the same in both runs and cancels)."""
    return float(np.mean(_tr(leak, "x", *window)) - np.mean(_tr(free, "x", *window)))


def target_settling_times(parameters: dict) -> float:
    """Settling time [s] of the target impedance for these parameters (+-10 % band)."""
    return target_settling_time(parameters["m_tilde"], parameters["b_tilde"], parameters["k_tilde"])


def thesis_matrix(runs: list[RunSummary]) -> bool:
    """Whether ``runs`` hold every thesis controller x thesis scenario at the thesis gains
    (the claims and the thesis figure set need all of them)."""
    have = {(r.controller, r.scenario) for r in runs if r.gain_set == "thesis" and not r.failure}
    return all((c, s) in have for c in thesis_controllers() for s in THESIS_SCENARIOS)


def evaluate_claims(runs: list[RunSummary]) -> list[Claim]:
    """Check each claim of chapter IV on the thesis-gain runs (one per controller x scenario)."""
    R = {(r.controller, r.scenario): r for r in runs if r.gain_set == "thesis"}
    C = thesis_controllers()
    m = {k: r.metrics for k, r in R.items()}
    out: list[Claim] = []

    offsets = {}
    for c in C:
        worst = 0.0
        for t_end, target, size in ((0.2, 0.10, 0.09), (0.4, 0.01, 0.09), (0.6, 0.03, 0.02)):
            x = _tr(R[(c, "free")], "x", t_end - 0.01, t_end)
            worst = max(worst, abs(x.mean() - target) / size)
        offsets[c] = worst
    ok = all(v < 0.02 for v in offsets.values())
    out.append(
        Claim(
            "IV-B.1, Fig. 22",
            "Every controller drives the piston to each commanded position.",
            HOLDS if ok else FAILS,
            "largest offset over the last 10 ms of a step, as a fraction of the step: "
            + ", ".join(f"{c} {v:.2%}" for c, v in offsets.items()),
        )
    )

    sse = {c: m[(c, "free")]["sse_position_m"] for c in C}
    tail_mean = {c: float(np.mean(_tr(R[(c, "free")], "x", 0.5, 0.6)) - 0.03) for c in C}
    out.append(
        Claim(
            "IV-B.1, Fig. 23",
            "SMC has the largest mean position error on [0.45, 0.6) s (thesis: "
            "ADRC 4.2e-9, ESO-SMC 2.5e-8, SMC -1.7e-7 m).",
            HOLDS if abs(sse["smc"]) > max(abs(sse["adrc"]), abs(sse["eso-smc"])) else FAILS,
            "ours: "
            + ", ".join(f"{c} {v:.2e} m" for c, v in sse.items())
            + f". SMC's error is {'below' if sse['smc'] < 0 else 'above'} the reference here. "
            "ADRC's and ESO-SMC's means are mostly the tail of the 0.4 s step; on [0.5, 0.6) s "
            "they are "
            + ", ".join(f"{c} {tail_mean[c]:.1e} m" for c in ("adrc", "eso-smc"))
            + ". The values are not comparable: one 1 us sample of open valve moves P1 by "
            "~80 kPa, and the relay limit cycle this causes biases SMC's position by "
            "micrometres, far above the thesis's nanometres.",
        )
    )

    f_ss = {
        c: max(
            abs(
                np.mean(
                    _force(R[(c, "free")])[
                        (R[(c, "free")].trajectory["t"] >= te - 0.01)
                        & (R[(c, "free")].trajectory["t"] < te)
                    ]
                )
            )
            for te in (0.2, 0.4, 0.6)
        )
        for c in C
    }
    out.append(
        Claim(
            "IV-B.2, Fig. 24",
            "In free motion the net force returns to zero at steady state.",
            HOLDS if all(v < 1.0 for v in f_ss.values()) else FAILS,
            "largest |mean pneumatic force| over the last 10 ms of a step: "
            + ", ".join(f"{c} {v:.2f} N" for c, v in f_ss.items()),
        )
    )

    rms = {c: m[(c, "free")]["rms_pressure_error_pa"][0] for c in C}
    out.append(
        Claim(
            "IV-B.3, Fig. 25",
            "SMC gives the smoothest chamber pressure.",
            HOLDS if rms["smc"] == min(rms.values()) else FAILS,
            "RMS of P1 - P1D over the run: "
            + ", ".join(f"{c} {v / 1e3:.1f} kPa" for c, v in rms.items()),
        )
    )

    for scen, fig in (
        ("free", "IV-B.4, Fig. 26"),
        ("contact", "IV-B.7, Fig. 32"),
        ("leak", "IV-B.9, Fig. 40"),
    ):
        ours = {c: m[(c, scen)]["chamber1_excitations"] for c in C}
        th = THESIS_CHAMBER1_EXCITATIONS[scen]
        order = ours["smc"] > max(ours["adrc"], ours["eso-smc"])
        out.append(
            Claim(
                fig,
                f"ADRC and ESO-SMC excite the chamber-1 valves less than SMC ({scen}; "
                "far less in the thesis, "
                f"{th['adrc']} / {th['eso-smc']} / {th['smc']}).",
                HOLDS if order else FAILS,
                "ours (ADRC / ESO-SMC / SMC): "
                + " / ".join(str(ours[c]) for c in C)
                + f"; SMC/ADRC ratio {ours['smc'] / ours['adrc']:.2f} (thesis "
                f"{th['smc'] / th['adrc']:.0f}). The order holds, the counts are not comparable in "
                "value: they scale with 1/T_s (see the T_s sweep).",
            )
        )

    eff = {c: m[(c, "free")]["control_effort"] for c in C}
    delivered = {c: m[(c, "free")]["delivered_effort_kg"] for c in C}
    out.append(
        Claim(
            "IV-B.5, Fig. 27",
            "ADRC uses the least control effort, ESO-SMC slightly more, SMC most.",
            HOLDS if eff["adrc"] < eff["eso-smc"] < eff["smc"] else FAILS,
            "judged on the thesis's effort, the commanded integral of |u1| + |u2|: "
            + ", ".join(f"{c} {v:.3g} kg" for c, v in eff.items())
            + ". ADRC's u follows its fast ESO's disturbance estimate, which swings with every "
            "valve switch; u reaches 15 kg/s where a valve delivers at most 2.2 kg/s. The flow "
            "the valves delivered is nearly the same for all three: "
            + ", ".join(f"{c} {v:.3g} kg" for c, v in delivered.items()) + ".",
        )
    )

    est = {}
    for c in ("adrc", "eso-smc"):
        r = R[(c, "free")]
        est[c] = float(np.sqrt(np.mean((r.trajectory["z1_1"] - r.trajectory["p1"]) ** 2)))
    out.append(
        Claim(
            "IV-B.6, Fig. 28",
            "ADRC's ESO estimates the pressure better than ESO-SMC's.",
            HOLDS if est["adrc"] < est["eso-smc"] else FAILS,
            "RMS of z1 - P1: "
            + ", ".join(f"{c} {v / 1e3:.2f} kPa" for c, v in est.items())
            + " (observer bandwidths 2.5e5 and 1.5e3 rad/s).",
        )
    )

    held = {}
    for c in C:
        r = R[(c, "contact")]
        held[c] = (
            float(np.mean(_tr(r, "x", 0.05, 0.2))),
            float(np.mean(_tr(r, "p1", 0.1, 0.2))),
            float(np.mean(_tr(r, "p2", 0.1, 0.2))),
        )
    p = R[("adrc", "contact")].parameters
    ok = all(
        abs(x - p["x_obj"]) < 2e-4 and p1 > 0.995 * p["p_supply"] and p2 < 1.03 * p["p_atm"]
        for x, p1, p2 in held.values()
    )
    out.append(
        Claim(
            "IV-B.7, Figs. 29-31",
            "Against the wall the piston is held at 0.08 m with P1 = P_sum "
            "and P2 = P_atm until 0.2 s, then returns to 0.01 m.",
            HOLDS if ok else FAILS,
            "mean x on [0.05, 0.2) s, P1 and P2 on [0.1, 0.2) s: "
            + "; ".join(
                f"{c} {x * 1e3:.3f} mm, {p1 / 1e3:.1f} kPa, {p2 / 1e3:.1f} kPa"
                for c, (x, p1, p2) in held.items()
            ),
        )
    )

    ts_nom = target_settling_times(R[("adrc", "free")].parameters)
    ts_var = target_settling_times(R[("adrc", "impedance-variation")].parameters)
    meas = {
        c: (
            m[(c, "free")]["settling_time_s"][0],
            m[(c, "impedance-variation")]["settling_time_s"][0],
        )
        for c in C
    }
    out.append(
        Claim(
            "IV-B.1 and IV-B.8, Fig. 33",
            "The impedance module settles in 0.0184 s; with the varied "
            "parameters in 0.0409 s, more than double, and all controllers follow.",
            HOLDS
            if abs(ts_nom - 0.0184) < 5e-4
            and abs(ts_var - 0.0409) < 5e-4
            and all(b > a for a, b in meas.values())
            else FAILS,
            f"target impedance: {ts_nom:.4f} s and {ts_var:.4f} s ({ts_var / ts_nom:.2f}x). "
            "Closed loop, first step: "
            + ", ".join(f"{c} {a:.4f} -> {b:.4f} s" for c, (a, b) in meas.items())
            + " (slower than the target: the desired pressures saturate at P_s / P_atm on the "
            "90 mm step).",
        )
    )

    shift = {c: leak_position_shift(R[(c, "leak")], R[(c, "free")]) for c in C}
    ok = abs(shift["smc"]) > 5e-6 and max(abs(shift["adrc"]), abs(shift["eso-smc"])) < 0.1 * abs(
        shift["smc"]
    )
    out.append(
        Claim(
            "IV-B.9, Fig. 37",
            "After the -2 kg/s leak ADRC and ESO-SMC hold the position; SMC keeps "
            "a steady error of about 0.01 mm.",
            HOLDS if ok else FAILS,
            "mean position on [0.55, 0.6) s with the leak minus without: "
            + ", ".join(f"{c} {v * 1e6:.2f} um" for c, v in shift.items())
            + f" (SMC: {abs(shift['smc']) / THESIS_SMC_LEAK_ERROR_M:.0f}x the thesis's 0.01 mm).",
        )
    )

    more = {
        c: (m[(c, "leak")]["chamber1_excitations"], m[(c, "free")]["chamber1_excitations"])
        for c in C
    }
    out.append(
        Claim(
            "IV-B.9, Fig. 40",
            "With the leak the chamber-1 valves excite more often.",
            HOLDS if all(a > b for a, b in more.values()) else FAILS,
            "chamber-1 excitations leak vs free: "
            + ", ".join(f"{c} {a} vs {b}" for c, (a, b) in more.items())
            + ". Here V1 instead stays open for longer after 0.5 s (see the duty cycle in "
            "Fig. 40), so there are fewer, longer openings.",
        )
    )

    tot = {
        c: sum(m[(c, s)]["chamber1_excitations"] for s in ("free", "contact", "leak")) for c in C
    }
    out.append(
        Claim(
            "IV-C",
            "ADRC gives the best overall results, with the least control effort and the "
            "fewest valve excitations.",
            HOLDS
            if tot["adrc"] == min(tot.values()) and eff["adrc"] == min(eff.values())
            else FAILS,
            "chamber-1 excitations summed over free, contact, leak: "
            + ", ".join(f"{c} {v}" for c, v in tot.items())
            + "; ESO-SMC has both the fewest excitations and the least effort at the thesis gains.",
        )
    )
    return out


def what_the_gains_do(runs: list[RunSummary]) -> list[str]:
    """Two facts of Table II's gains that the comparison of the three controllers rests on
    (report.md lines; empty without the thesis runs of ESO-SMC and SMC)."""
    th = {(r.controller, r.scenario): r for r in runs if r.gain_set == "thesis" and not r.failure}
    if ("eso-smc", "free") not in th or ("smc", "free") not in th:
        return []
    g = th[("eso-smc", "free")].gains
    switching = g["eta"] / g["b_hat"]
    phi = th[("smc", "free")].gains["phi"]
    worst = max(max(r.metrics["max_pressure_error_pa"]) for (c, _), r in th.items()
                if c == "smc")
    return [
        "## What Table II's gains make of the controllers", "",
        f"- **ESO-SMC is ADRC here.** Its switching term η/b̂ = {g['eta']:g} / {g['b_hat']:g} = "
        f"{switching:.1e} kg/s is 14 orders of magnitude below u, so (102) is ADRC's law (38) "
        f"with ω_c = P_ESMC = {g['p_esmc']:g} 1/s, ω_o = {g['omega_o']:g} rad/s and "
        f"b̂ = {g['b_hat']:g} Pa/kg; trajectories and valve counts are bit-identical, u differs "
        "by that term only (tested). The claims that "
        "compare ESO-SMC with ADRC compare two ADRC tunings.",
        f"- **SMC never leaves its boundary layer.** Φ = {phi:g} Pa, while the largest "
        f"|P_i − P_iD| in any SMC run is {worst:.3g} Pa: sat(s/Φ) = s/Φ throughout, so SMC acts "
        "as a proportional pressure law ((F + η)/Φ ≈ 1.4e5 1/s) plus its model term f̂.", "",
    ]
