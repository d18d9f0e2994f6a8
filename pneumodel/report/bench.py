"""`pneumodel compare --preset bench-fast`: what a rig engineer reads of every run.

On the bench the numbers that matter are per valve and per hold: on-switches per valve per
second (valve life), the shortest on and off times the valves were asked for, the air drawn
from the supply, the steady-state error of every hold, the settling of every step and the RMS
tracking error of a sine. Each run is judged against the targets of the bench (issue #9):
every valve <= :data:`MAX_SWITCHES_PER_VALVE` on-switches per second, every hold's steady
error <= :data:`MAX_HOLD_ERROR_M`, no failure. The valve figure shows each controller's
commanded valve states against the valves' actual opening.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ..io import atomic_write_text  # noqa: E402
from ..metrics import format_settling  # noqa: E402
from .compare import RunSummary  # noqa: E402
from .figures import STYLE  # noqa: E402
from .labels import label, line_style  # noqa: E402

#: Target: on-switches of each valve per second, averaged over a scenario [1/s].
MAX_SWITCHES_PER_VALVE = 100.0
#: Target: |mean position error| over the end of every hold [m].
MAX_HOLD_ERROR_M = 0.2e-3

COLUMNS: tuple[str, ...] = (
    "gain_set", "controller", "driver", "scenario", "sample_time_s", "substeps",
    "max_hold_error_m", "sse_per_hold_m", "settling_time_s", "rms_tracking_error_m",
    "iae_position_m_s", "switches_per_second_v1", "switches_per_second_v2",
    "switches_per_second_v3", "switches_per_second_v4", "max_switches_per_valve_per_second",
    "min_on_time_s", "min_off_time_s", "supply_mass_kg", "air_normal_litres",
    "control_effort", "delivered_effort_kg", "meets_targets", "gains", "model_hash", "failure",
)


def max_hold_error(metrics: dict) -> float | None:
    """The largest |steady error| over the holds [m] (None if no hold has a window)."""
    values = [abs(v) for v in metrics.get("sse_per_hold_m", []) if v is not None]
    return max(values) if values else None


def holds_judged(scenario: str) -> bool:
    """Whether the hold-error target applies to ``scenario``: not where a wall or a load
    force acts, since the impedance target yields to them by design (a wall holds the piston
    short of x_d; a load F deflects it by F / K~)."""
    from ..simulation.scenarios import get_scenario

    sc = get_scenario(scenario)
    return sc.wall is None and not sc.loads


def meets_targets(run: RunSummary) -> bool:
    """Whether a run meets every bench target: no failure, every valve's on-switches per
    second, and (where :func:`holds_judged`) every hold's steady error."""
    if run.failure is not None:
        return False
    m = run.metrics
    if max(m["valve_switches_per_second"]) > MAX_SWITCHES_PER_VALVE:
        return False
    if not holds_judged(run.scenario):
        return True
    err = max_hold_error(m)
    return err is None or err <= MAX_HOLD_ERROR_M


def targets_cell(run: RunSummary) -> str:
    """✓ or ✗, and "(switching only)" where no hold is judged (a sine, a wall, a load)."""
    mark = "✓" if meets_targets(run) else "✗"
    if run.failure is not None:
        return mark
    judged = holds_judged(run.scenario) and max_hold_error(run.metrics) is not None
    return mark if judged else f"{mark} (switching only)"


def _shortest(values) -> float | None:
    known = [v for v in values if v is not None]
    return min(known) if known else None


def row(run: RunSummary) -> dict[str, object]:
    """The table row of one bench run."""
    base = {"gain_set": run.gain_set, "controller": run.controller, "driver": run.driver,
            "scenario": run.scenario, "gains": json.dumps(run.gains, sort_keys=True)}
    if run.failure is not None:
        return {**base, "meets_targets": False, "failure": run.failure}
    m = run.metrics
    sps = m["valve_switches_per_second"]
    out = {
        **base, "sample_time_s": run.sample_time, "substeps": run.substeps,
        "max_hold_error_m": max_hold_error(m), "sse_per_hold_m": json.dumps(m["sse_per_hold_m"]),
        "settling_time_s": json.dumps(m["settling_time_s"]),
        "rms_tracking_error_m": m["rms_tracking_error_m"],
        "iae_position_m_s": m["iae_position_m_s"],
        **{f"switches_per_second_v{j}": v for j, v in enumerate(sps, start=1)},
        "max_switches_per_valve_per_second": max(sps),
        "min_on_time_s": _shortest(m["min_on_time_s"]),
        "min_off_time_s": _shortest(m["min_off_time_s"]),
        "supply_mass_kg": m["supply_mass_kg"], "air_normal_litres": m["air_normal_litres"],
        "control_effort": m["control_effort"], "delivered_effort_kg": m["delivered_effort_kg"],
        "meets_targets": meets_targets(run), "model_hash": run.model_hash, "failure": "",
    }
    return out


def write_bench_table(runs: list[RunSummary], path: Path) -> None:
    """table.csv of a bench comparison (floats at repr precision), written atomically."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    for run in runs:
        writer.writerow({k: (repr(v) if isinstance(v, float) else ("" if v is None else v))
                         for k, v in row(run).items()})
    atomic_write_text(path, buf.getvalue())


def _mm(v: float | None) -> str:
    return "—" if v is None else f"{v * 1e3:.3f}"


def render_bench_report(runs: list[RunSummary], figures: dict[str, Path], out_dir: Path,
                        command: str, preset: str, notes: list[str] | None = None) -> str:
    """report.md of a bench comparison: the targets, one row per run, the figures."""
    from .markdown import _cell, _rel
    from .outputs import versions

    v = versions()
    ok = [r for r in runs if r.failure is None]
    ref = ok[0] if ok else runs[0]
    lines = [
        f"# Controllers on the bench — preset `{preset}`", "",
        f"Generated by `{command.strip()}`. T_s = {ref.sample_time * 1e3:g} ms, "
        f"{ref.substeps} plant steps per sample; pneumodel {v['pneumodel']}, casadi "
        f"{v['casadi']}, numpy {v['numpy']}.", "",
        f"Targets: every valve ≤ {MAX_SWITCHES_PER_VALVE:g} on-switches per second "
        f"(averaged over the scenario), |steady error| ≤ {MAX_HOLD_ERROR_M * 1e3:g} mm on every "
        "hold (mean of x − x_d over the last 50 ms of the hold; not judged where a wall or a "
        "load acts: the impedance target yields to them by design), no failure. A miss is "
        "shown, not hidden.", "",
        "| gain set | controller | driver | scenario | steady error per hold [mm] | "
        "settling per step [s] | RMS error [mm] | on-switches/s V1 V2 V3 V4 | "
        "min on / off [ms] | air [NL] | targets |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        if r.failure is not None:
            lines.append(f"| {r.gain_set} | {label(r.controller)} | {r.driver} | {r.scenario} | "
                         f"failed: {_cell(r.failure)} | | | | | | ✗ |")
            continue
        m = r.metrics
        holds = " / ".join(_mm(e) for e in m["sse_per_hold_m"])
        settle = " / ".join(format_settling(s) for s in m["settling_time_s"]) or "—"
        sps = " ".join(f"{s:.0f}" for s in m["valve_switches_per_second"])
        on, off = _shortest(m["min_on_time_s"]), _shortest(m["min_off_time_s"])
        dwell = f"{_mm(on)} / {_mm(off)}"
        lines.append(
            f"| {r.gain_set} | {label(r.controller)} | {r.driver} | {r.scenario} | {holds} | "
            f"{settle} | {m['rms_tracking_error_m'] * 1e3:.3f} | {sps} | {dwell} | "
            f"{m['air_normal_litres']:.2f} | {targets_cell(r)} |")
    lines.append("")
    for note in notes or ():
        lines += [f"- {note}"]
    if notes:
        lines.append("")
    lines += ["## Figures", ""]
    for name, path in figures.items():
        lines += [f"![{name}]({_rel(path, out_dir)})", ""]
    return "\n".join(lines) + "\n"


#: Window of the valve figure [s] (a step and its settling on bench-steps).
VALVE_FIGURE_WINDOW = (0.18, 0.30)


def bench_valve_figure(runs: list[RunSummary], path: Path, scenario: str,
                       window: tuple[float, float] = VALVE_FIGURE_WINDOW) -> Path | None:
    """Position and chamber 1's valves (command vs opening) of every controller of every gain
    set in ``scenario`` over ``window`` [s]: one row per run."""
    mine = [r for r in runs if r.scenario == scenario and r.failure is None
            and "a1" in r.trajectory]
    if not mine:
        return None
    with plt.rc_context({**STYLE, "savefig.dpi": 130}):
        fig, axes = plt.subplots(len(mine), 2, figsize=(13.0, 2.3 * len(mine) + 0.6),
                                 squeeze=False, layout="constrained", sharex=True)
        for (ax, bx), r in zip(axes, mine):
            tr = r.trajectory
            sel = (tr["t"] >= window[0]) & (tr["t"] <= window[1])
            t = tr["t"][sel]
            st = line_style(r.controller)
            ax.plot(t, tr["x_d"][sel] * 1e3, "k--", lw=0.9, label="$x_d$")
            ax.plot(t, tr["x"][sel] * 1e3, **st, label=f"$x$ ({label(r.controller)})")
            ax.set_ylabel("position [mm]")
            ax.set_title(f"{r.gain_set} — {label(r.controller)} ({r.driver})", loc="left")
            ax.legend(loc="upper right")
            m1 = tr["mode1"][sel]
            for name, cmd, key, sign, color in (("V1 supply→1", m1 > 0.5, "a1", 1, "C0"),
                                                ("V2 1→atm", m1 < -0.5, "a2", -1, "C3")):
                bx.step(t, sign * cmd * 100.0, where="post", color=color, lw=0.7, alpha=0.6,
                        label=f"{name} command")
                bx.plot(t, sign * tr[key][sel] * 100.0, color=color, lw=1.6,
                        label=f"{name} opening")
            bx.axhline(0, color="0.5", lw=0.5)
            bx.set_ylim(-105, 105)
            bx.set_ylabel("chamber 1 valves [%]\nsupply + / exhaust −")
            bx.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
        for ax in axes[-1]:
            ax.set_xlabel("time [s]")
        fig.suptitle(f"Commanded valve state vs actual opening — scenario '{scenario}' "
                     f"(dead time and stroke of the bench valves)", fontsize=11)
        fig.savefig(path)
        plt.close(fig)
    return path


def bench_summary_figure(runs: list[RunSummary], path: Path) -> Path | None:
    """The scenarios whose holds are judged (:func:`holds_judged`): each run's worst valve
    (on-switches per second) against its worst hold (|steady error|), colour by controller,
    marker by gain set (the preset's gains open, tuned gain sets filled), with the targets."""
    ok = [r for r in runs if r.failure is None and holds_judged(r.scenario)
          and max_hold_error(r.metrics) is not None]
    if not ok:
        return None
    sets = list(dict.fromkeys(r.gain_set for r in runs))
    markers = dict(zip(sets, "osD^v<>p*h"))
    scenarios = ", ".join(dict.fromkeys(r.scenario for r in ok))
    with plt.rc_context({**STYLE, "savefig.dpi": 130}):
        fig, ax = plt.subplots(figsize=(9.5, 5.0), layout="constrained")
        for r in ok:
            st = line_style(r.controller)
            ax.plot(max(r.metrics["valve_switches_per_second"]),
                    max_hold_error(r.metrics) * 1e3, markers[r.gain_set], ms=7,
                    color=st["color"], mfc="none" if r.gain_set == sets[0] else st["color"],
                    label=f"{label(r.controller)} · {r.gain_set}")
        ax.axvline(MAX_SWITCHES_PER_VALVE, color="0.4", ls=":", lw=1.0,
                   label=f"targets: {MAX_SWITCHES_PER_VALVE:g} /s per valve, "
                         f"{MAX_HOLD_ERROR_M * 1e3:g} mm")
        ax.axhline(MAX_HOLD_ERROR_M * 1e3, color="0.4", ls=":", lw=1.0)
        ax.set_xscale("log")
        ax.set_yscale("log")
        plain = matplotlib.ticker.FuncFormatter(lambda value, _: f"{value:g}")
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_major_formatter(plain)
            axis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel("worst valve of the run: on-switches per second [1/s]")
        ax.set_ylabel("worst hold of the run: |steady error| [mm]")
        ax.set_title(f"Runs with judged holds ({scenarios}): the targets are met in the lower "
                     "left box", loc="left")
        handles, labels = ax.get_legend_handles_labels()
        unique = dict(zip(labels, handles))
        ax.legend(unique.values(), unique.keys(), loc="upper left", bbox_to_anchor=(1.01, 1.0),
                  borderaxespad=0.0)
        fig.savefig(path)
        plt.close(fig)
    return path
