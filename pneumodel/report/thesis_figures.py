"""Counterparts of the thesis figures 22-40 (chapter IV) and of the T_s sweep, from `compare` runs.

`thesis_figures` takes the `RunSummary` objects of one gain set (3 controllers x 4 scenarios)
and the `SweepPoint` list and writes one PNG per figure; `FIGURE_KEYS` lists them in order.
Subplots (a), (b), (c) are ADRC, ESO-based SMC and SMC, as in the thesis. All quantities are
converted from SI to the plotted unit at the plot call only.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.ticker import NullLocator  # noqa: E402

from ..metrics import target_settling_time  # noqa: E402
from ..simulation.runner import DUTY_BIN  # noqa: E402
from .compare import VALVE_WINDOWS, RunSummary, SweepPoint  # noqa: E402
from .figures import STYLE  # noqa: E402
from .labels import color, label, line_style, reference_result, thesis_controllers  # noqa: E402,E501

SCENARIO_TITLES = {
    "free": "free motion",
    "contact": "unexpected wall at $x_{obj}$ = 80 mm",
    "impedance-variation": "varied impedance ($\\tilde M$ −80 %, $\\tilde K$ +1 %, "
                           "$\\tilde B$ +124 %)",
    "leak": "−2 kg/s chamber-1 leak from t = 0.5 s",
}
THESIS_DURATION = 0.6  # s
LEAK_ONSET = 0.5  # s
SETTLING_BAND = 0.10  # fraction of the step size (as in pneumodel.metrics)

FIGURE_KEYS: tuple[str, ...] = (
    "fig22_position", "fig23_steady_state_error", "fig24_force", "fig25_pressures",
    "fig26_valves", "fig27_control_effort", "fig28_eso_estimate",
    "fig29_contact_position", "fig30_contact_force", "fig31_contact_pressures",
    "fig32_contact_valves", "fig33_variation_position", "fig34_variation_pressures",
    "fig35_variation_effort", "fig36_variation_force", "fig37_leak_position",
    "fig38_leak_pressures", "fig39_leak_effort", "fig40_leak_valves", "fig_ts_sweep",
)

_RC = {**STYLE, "savefig.dpi": 150}


def _estimators() -> tuple[str, ...]:
    """Thesis controllers that declare a pressure estimate (an ESO's z1)."""
    from ..components.registry import controllers

    return tuple(c for c in thesis_controllers() if controllers()[c].pressure_estimate)


def _line(controller: str) -> dict:
    """Line properties of ``controller`` without its colour (given separately)."""
    return {k: v for k, v in line_style(controller).items() if k != "color"}
_OUTSIDE = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "borderaxespad": 0.0}
Runs = Mapping[tuple[str, str], RunSummary]


def pneumatic_force(data: Mapping[str, np.ndarray], parameters: Mapping[str, float]) -> np.ndarray:
    """Piston force P1 A1 - P2 A2 - p_atm Ap [N] from pressures [Pa] and diameters [m]."""
    a1 = np.pi * parameters["d_piston"] ** 2 / 4
    ap = np.pi * parameters["d_rod"] ** 2 / 4
    return data["p1"] * a1 - data["p2"] * (a1 - ap) - parameters["p_atm"] * ap


def _select(runs: list[RunSummary], gain_set: str) -> dict[tuple[str, str], RunSummary]:
    """Runs of ``gain_set`` keyed by (controller, scenario); every needed pair must exist."""
    chosen = {(r.controller, r.scenario): r for r in runs if r.gain_set == gain_set}
    missing = [(c, s) for c in thesis_controllers() for s in SCENARIO_TITLES
               if (c, s) not in chosen]
    if missing:
        raise ValueError(f"gain set '{gain_set}': no run for {missing}")
    return chosen


def _span(data: Mapping[str, np.ndarray], t0: float, t1: float) -> dict[str, np.ndarray]:
    """The rows of ``data`` with t0 <= t <= t1 [s] (so that autoscaling sees only those)."""
    sel = (data["t"] >= t0) & (data["t"] <= t1)
    return {k: v[sel] for k, v in data.items()}


def _controller_grid(title: str, width_ratios: tuple[float, ...] = (1.0,),
                     height: float = 7.6) -> tuple[Figure, np.ndarray]:
    """A 3-row figure (one row per controller) with ``len(width_ratios)`` columns, titled.

    Returns (fig, 2-D array of axes); the axes of a column share their x-axis.
    """
    ncols = len(width_ratios)
    fig, axes = plt.subplots(3, ncols, figsize=(10.0 if ncols == 1 else 13.0, height),
                             sharex="col", layout="constrained", squeeze=False,
                             gridspec_kw={"width_ratios": list(width_ratios)})
    fig.suptitle(title, fontsize=11)
    return fig, axes


def _row_title(ax: Axes, row: int, controller: str, extra: str = "") -> None:
    """Subplot title '(a) ADRC' (+ ``extra``), left-aligned."""
    text = f"({'abc'[row]}) {label(controller)}" + (f" — {extra}" if extra else "")
    ax.set_title(text, loc="left")


def _mark_leak(ax: Axes, scenario: str, label: bool = False) -> None:
    """Vertical dotted line at the leak onset (leak scenario only)."""
    if scenario == "leak":
        ax.axvline(LEAK_ONSET, color="C3", lw=0.9, ls=":",
                   label="leak onset (0.5 s)" if label else None)


def _position_panel(ax: Axes, runs: Runs, scenario: str, t0: float, t1: float) -> None:
    """x_d and x of the three controllers [mm] on [t0, t1] s."""
    ref = _span(runs[thesis_controllers()[0], scenario].trajectory, t0, t1)
    ax.plot(ref["t"], ref["x_d"] * 1e3, "k--", lw=1.0, label="reference $x_d$", zorder=5)
    for c in thesis_controllers():
        tr = _span(runs[c, scenario].trajectory, t0, t1)
        ax.plot(tr["t"], tr["x"] * 1e3, color=color(c), **_line(c),
                label=f"$x$, {label(c)}")
    if scenario == "contact":
        x_obj = runs[thesis_controllers()[0], scenario].parameters["x_obj"]
        ax.axhline(x_obj * 1e3, color="C3", lw=0.9, ls=":", label="wall $x_{obj}$")
    ax.set_ylabel("position $x$ [mm]")
    ax.set_xlim(t0, t1)


def _settling_band(ax: Axes, runs: Runs, scenario: str, step: int) -> None:
    """Shade the ±10 % band of reference step ``step``; mark the settling times [ms].

    Circles: each controller (metrics ``settling_time_s``); dotted line: the target impedance
    alone (perfect force tracking).
    """
    tr = runs[thesis_controllers()[0], scenario].trajectory
    t_step = [0.0, 0.2, 0.4][step]
    before = tr["x"][0] if step == 0 else tr["x_d"][np.searchsorted(tr["t"], t_step) - 1]
    target = tr["x_d"][np.searchsorted(tr["t"], t_step)]
    band = SETTLING_BAND * abs(target - before)
    ax.axhspan((target - band) * 1e3, (target + band) * 1e3, color="0.5", alpha=0.15,
               label="±10 % settling band")
    p = runs[thesis_controllers()[0], scenario].parameters
    ideal = target_settling_time(p["m_tilde"], p["b_tilde"], p["k_tilde"])
    ax.axvline(t_step + ideal, color="0.3", lw=0.9, ls=":",
               label=f"target impedance settles: {ideal * 1e3:.1f} ms")
    for c, size in zip(thesis_controllers(), (12, 8, 4)):
        ts = runs[c, scenario].metrics["settling_time_s"][step]
        if ts is not None:
            k = min(int(np.searchsorted(tr["t"], t_step + ts)), len(tr["t"]) - 1)
            ax.plot(tr["t"][k], runs[c, scenario].trajectory["x"][k] * 1e3, "o", ms=size,
                    mfc="none", mew=1.5, color=color(c), zorder=6,
                    label=f"settled, {label(c)}: {ts * 1e3:.1f} ms")


def _position_fig(runs: Runs, scenario: str, zoom: tuple[float, float], step: int | None,
                  ylim: tuple[float, float] | None = None, note: str = "") -> Figure:
    """(a) position over the run, (b) zoom on ``zoom`` [s] with the band of ``step`` (or None).

    ``ylim`` [mm] fixes the zoom's y-range; ``note`` is appended to its title.
    """
    fig, ax = plt.subplots(2, 1, figsize=(10.0, 6.8), layout="constrained")
    fig.suptitle(f"Piston position — {SCENARIO_TITLES[scenario]}", fontsize=11)
    end = runs[thesis_controllers()[0], scenario].trajectory["t"][-1]
    _position_panel(ax[0], runs, scenario, 0.0, end)
    ax[0].axvspan(*zoom, color="0.85", alpha=0.5, label="zoom shown in (b)")
    ax[0].set_title("(a) whole run", loc="left")
    ax[0].legend(**_OUTSIDE)
    _position_panel(ax[1], runs, scenario, *zoom)
    if step is not None:
        _settling_band(ax[1], runs, scenario, step)
    if ylim is not None:
        ax[1].set_ylim(*ylim)
    ax[1].set_title(f"(b) zoom {zoom[0]:g}–{zoom[1]:g} s{note}", loc="left")
    ax[1].legend(**_OUTSIDE)
    ax[1].set_xlabel("time [s]")
    return fig


def _error_panel(ax: Axes, run: RunSummary, t0: float, t1: float, label: str,
                 shared: bool) -> None:
    """x - x_d [µm] on [t0, t1] s; alone in its axes (not ``shared``) with the mean error."""
    tr = _span(run.trajectory, t0, t1)
    style = _line(run.controller) if shared else {"lw": 1.0}
    ax.plot(tr["t"], (tr["x"] - tr["x_d"]) * 1e6, color=color(run.controller),
            label=label, **style)
    if not shared:
        sse = run.metrics["sse_position_m"] * 1e6
        thesis = reference_result(run.controller, "sse_free_m") * 1e6
        ax.axhline(sse, color="k", lw=1.0, ls="--",
                   label=f"mean {sse:.2f} µm\n(thesis: {thesis:.2g} µm)")
    ax.set_xlim(t0, t1)


def _sse_fig(runs: Runs) -> Figure:
    """Figure 23: position error on the SSE window, one subplot per controller."""
    fig, axes = _controller_grid("Steady-state position error $x - x_d$ on 0.45–0.6 s "
                                 "($x_d$ = 30 mm) — free motion")
    for i, c in enumerate(thesis_controllers()):
        _error_panel(axes[i, 0], runs[c, "free"], 0.45, 0.6, "$x - x_d$", shared=False)
        _row_title(axes[i, 0], i, c)
        axes[i, 0].set_ylabel("error [µm]")
        axes[i, 0].legend(**_OUTSIDE)
    axes[-1, 0].set_xlabel("time [s]")
    return fig


def _leak_position_fig(runs: Runs) -> Figure:
    """Figure 37: (a) position over the run, (b) error around x_d = 30 mm with the leak onset."""
    fig, ax = plt.subplots(2, 1, figsize=(10.0, 6.8), layout="constrained")
    fig.suptitle(f"Piston position — {SCENARIO_TITLES['leak']}", fontsize=11)
    end = runs[thesis_controllers()[0], "leak"].trajectory["t"][-1]
    _position_panel(ax[0], runs, "leak", 0.0, end)
    _mark_leak(ax[0], "leak", label=True)
    ax[0].set_title("(a) whole run", loc="left")
    ax[0].legend(**_OUTSIDE)
    for c in thesis_controllers():
        _error_panel(ax[1], runs[c, "leak"], 0.45, 0.6, f"$x - x_d$, {label(c)}",
                     shared=True)
    _mark_leak(ax[1], "leak", label=True)
    ax[1].axhline(0.0, color="k", lw=0.7, zorder=1, label="$x = x_d$ (30 mm)")
    ax[1].set_title("(b) zoom 0.45–0.6 s: deviation from $x_d$ = 30 mm", loc="left")
    ax[1].set_ylabel("$x - x_d$ [µm]")
    ax[1].set_xlabel("time [s]")
    ax[1].legend(**_OUTSIDE)
    return fig


def _per_controller_fig(runs: Runs, scenario: str, title: str, ylabel: str,
                        draw: Callable[[Axes, RunSummary], str]) -> Figure:
    """3 rows, ``draw(ax, run)`` fills each and returns the subplot title suffix."""
    fig, axes = _controller_grid(f"{title} — {SCENARIO_TITLES[scenario]}")
    for i, c in enumerate(thesis_controllers()):
        ax = axes[i, 0]
        _row_title(ax, i, c, draw(ax, runs[c, scenario]))
        _mark_leak(ax, scenario, label=i == 0)
        ax.set_ylabel(ylabel)
        ax.set_xlim(0.0, runs[c, scenario].trajectory["t"][-1])
    axes[0, 0].legend(**_OUTSIDE)
    axes[-1, 0].set_xlabel("time [s]")
    return fig


def _draw_force(ax: Axes, run: RunSummary) -> str:
    """Pneumatic force [N] (and the wall force F_L when the wall is present)."""
    tr = run.trajectory
    ax.plot(tr["t"], pneumatic_force(tr, run.parameters), color="C4", lw=0.7,
            label="pneumatic force\n$P_1A_1 - P_2A_2 - P_{atm}A_p$")
    if run.scenario == "contact":
        ax.plot(tr["t"], tr["f_l"], color="C3", lw=1.2, ls="--", label="wall force $F_L$")
        return f"max $F_L$ = {run.metrics['max_wall_force_n']:.0f} N"
    return ""


def _draw_pressures(ax: Axes, run: RunSummary) -> str:
    """Actual and desired chamber pressures [kPa] with supply and atmosphere levels."""
    tr = run.trajectory
    for key, col, dark, n in (("p1", "C0", "navy", "1"), ("p2", "C1", "saddlebrown", "2")):
        ax.plot(tr["t"], tr[key] / 1e3, color=col, lw=0.7, label=f"$P_{n}$")
        ax.plot(tr["t"], tr[f"{key}_d"] / 1e3, color=dark, lw=1.1, ls="--",
                label=f"$P_{{{n}D}}$ (desired)", zorder=4)
    ax.axhline(run.parameters["p_supply"] / 1e3, color="0.4", lw=0.7, ls=":",
               label="$P_{sup}$, $P_{atm}$")
    ax.axhline(run.parameters["p_atm"] / 1e3, color="0.4", lw=0.7, ls=":")
    rms = run.metrics["rms_pressure_error_pa"]
    return f"RMS error $P_1$ {rms[0] / 1e3:.1f} kPa, $P_2$ {rms[1] / 1e3:.1f} kPa"


def _draw_effort(ax: Axes, run: RunSummary) -> str:
    """u1 [kg/s], y-range clipped to 1.2 x the 99.5th percentile of |u1|."""
    u = run.trajectory["u1"]
    ax.plot(run.trajectory["t"], u, color=color(run.controller), lw=0.6,
            label="$u_1$ (chamber 1)")
    lim = float(np.nanpercentile(np.abs(u), 99.5))
    clipped = np.count_nonzero(np.abs(u) > 1.2 * lim)
    if np.isfinite(lim) and lim > 0:
        ax.set_ylim(-1.2 * lim, 1.2 * lim)
    return f"|$u_1$| max {np.max(np.abs(u)):.3g} kg/s ({clipped} samples beyond the y-range)"


def _valve_fig(runs: Runs, scenario: str) -> Figure:
    """Chamber-1 valve states at full resolution (left) and 1 ms duty cycle (right)."""
    w0 = VALVE_WINDOWS.get(scenario, (runs[thesis_controllers()[0], scenario].window["t"][0],))[0]
    fig, axes = _controller_grid(f"Chamber-1 valve states — {SCENARIO_TITLES[scenario]}",
                                 width_ratios=(1.45, 1.0), height=8.0)
    for i, c in enumerate(thesis_controllers()):
        run = runs[c, scenario]
        w, ax = run.window, axes[i, 0]
        t_us = (w["t"] - w0) * 1e6
        v1, v2 = (w["mode1"] > 0.5).astype(float), (w["mode1"] < -0.5).astype(float)
        n_win = int(np.count_nonzero(np.diff(v1) > 0) + np.count_nonzero(np.diff(v2) > 0))
        ax.step(t_us, 1.5 + v1, where="post", color="C0", lw=0.7)
        ax.step(t_us, v2, where="post", color="C1", lw=0.7)
        if scenario == "leak":
            ax.axvline((LEAK_ONSET - w0) * 1e6, color="C3", lw=1.2, ls=":")
        ax.set_yticks([0, 1, 1.5, 2.5], ["V2 closed", "V2 open", "V1 closed", "V1 open"])
        ax.set_ylim(-0.2, 2.7)
        ax.set_xlim(0, t_us[-1] + 1)
        _row_title(ax, i, c, f"{run.metrics['chamber1_excitations']:,} V1+V2 excitations "
                   f"in {THESIS_DURATION:g} s, {n_win} in this window")
        duty, ax = run.valve_duty, axes[i, 1]
        ax.step(duty["t"], duty["v1"] * 100, where="mid", color="C0", lw=0.8,
                label="V1 (supply → 1)")
        ax.step(duty["t"], duty["v2"] * 100, where="mid", color="C1", lw=0.8,
                label="V2 (1 → atm)")
        ax.axvline(w0, color="0.3", lw=3, alpha=0.35, label="window shown at left")
        _mark_leak(ax, scenario, label=i == 0)
        ax.set_ylim(-3, 103)
        ax.set_xlim(0, duty["t"][-1] + DUTY_BIN / 2)
        ax.set_ylabel(f"open per {DUTY_BIN * 1e3:g} ms [%]")
        ax.set_title("duty cycle, whole run", loc="left")
    axes[0, 1].legend(**_OUTSIDE)
    axes[-1, 0].set_xlabel(f"time − {w0 * 1e3:g} ms [µs] (one step per 1 µs sample)"
                           + (", dotted: leak onset" if scenario == "leak" else ""))
    axes[-1, 1].set_xlabel("time [s]")
    return fig


def _eso_fig(runs: Runs, zoom: tuple[float, float] = (0.2, 0.25)) -> Figure:
    """Figure 28: ESO estimate z1 of P1 against P1 [kPa], whole run and a zoom."""
    fig, axes = plt.subplots(2, 2, figsize=(11.5, 6.2), sharex="col", layout="constrained")
    fig.suptitle("ESO estimate of the chamber-1 pressure — free motion", fontsize=11)
    for i, c in enumerate(_estimators()):
        tr = runs[c, "free"].trajectory
        for j, (t0, t1) in enumerate(((0.0, tr["t"][-1]), zoom)):
            ax, part = axes[i, j], _span(tr, t0, t1)
            ax.plot(part["t"], part["p1"] / 1e3, color="C0", lw=0.8, label="$P_1$ (plant)")
            ax.plot(part["t"], part["z1_1"] / 1e3, color="C3", lw=1.0, ls="--",
                    label="$\\hat P_1 = z_{1,1}$ (ESO)")
            ax.set_xlim(t0, t1)
            where = "whole run" if j == 0 else f"zoom {t0:g}–{t1:g} s"
            ax.set_title(f"({'ab'[i]}) {label(c)} — {where}", loc="left")
        axes[i, 0].set_ylabel("pressure [kPa]")
    axes[0, 1].legend(**_OUTSIDE)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    return fig


def _sweep_fig(sweep: list[SweepPoint]) -> Figure:
    """Chamber-1 switching rate vs T_s (log-log) per controller beside the thesis's chamber-1
    rates (like with like: V1 + V2 on-switches per second), with a 1/T_s guide."""
    fig, ax = plt.subplots(figsize=(9.0, 6.8), layout="constrained")
    ax.set_title("Chamber-1 valve switching rate vs controller period $T_s$ — free motion, "
                 "thesis gains")
    unstable_label = "unstable at this $T_s$ (run failed)"
    for c in thesis_controllers():
        pts = sorted((p for p in sweep if p.controller == c), key=lambda p: p.sample_time)
        ok = [p for p in pts if p.chamber1_per_second is not None]
        bad = [p.sample_time * 1e6 for p in pts if p.switches_per_second is None]
        ax.plot([p.sample_time * 1e6 for p in ok], [p.chamber1_per_second for p in ok], "o-",
                color=color(c), lw=1.2, ms=5,
                label=f"{label(c)}, this model (V1 + V2)")
        if bad:  # drawn at the top edge: x in data, y in axes coordinates
            ax.plot(bad, [0.97] * len(bad), "x", color=color(c), ms=9, mew=2,
                    transform=ax.get_xaxis_transform(), clip_on=False, label=unstable_label)
            unstable_label = None
    ts = np.array(sorted({p.sample_time for p in sweep})) * 1e6
    rates = [p.chamber1_per_second for p in sweep if p.chamber1_per_second]
    if len(ts) and rates:  # through the geometric means of the data
        anchor = float(np.exp(np.mean(np.log(rates)))) * np.sqrt(ts[0] * ts[-1])
        ax.plot(ts, anchor / ts, color="0.4", lw=1.0, ls=":", label="∝ $1/T_s$ (guide)")
    for c in thesis_controllers():
        rate = reference_result(c, "chamber1_excitations")["free"] / THESIS_DURATION
        ax.axhline(rate, color=color(c), lw=1.0, ls="--",
                   label=f"{label(c)}, thesis (chamber 1, unknown solver step): "
                         f"{rate:,.0f} /s")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("controller period $T_s$ [µs]")
    ax.set_ylabel("chamber-1 valve on-switches (V1 + V2) per second [1/s]")
    if len(ts):
        ax.set_xticks(ts, [f"{v:g}" for v in ts])
        ax.xaxis.set_minor_locator(NullLocator())
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2, borderaxespad=0.0)
    return fig


def _builders(runs: Runs, sweep: list[SweepPoint]) -> dict[str, Callable[[], Figure]]:
    """Figure key -> function drawing it."""
    def per(scenario: str, kind: str) -> Callable[[], Figure]:
        title, ylabel, draw = {
            "force": ("Piston force", "force [N]", _draw_force),
            "pressures": ("Desired and actual chamber pressures", "pressure [kPa]",
                          _draw_pressures),
            "effort": ("Control effort $u_1$ (y-range clipped at 1.2 × 99.5th percentile "
                       "of |$u_1$|)", "$u_1 = \\dot m_1$ [kg/s]", _draw_effort),
        }[kind]
        return lambda: _per_controller_fig(runs, scenario, title, ylabel, draw)

    return {
        "fig22_position": lambda: _position_fig(runs, "free", (0.0, 0.05), step=0),
        "fig23_steady_state_error": lambda: _sse_fig(runs),
        "fig24_force": per("free", "force"),
        "fig25_pressures": per("free", "pressures"),
        "fig26_valves": lambda: _valve_fig(runs, "free"),
        "fig27_control_effort": per("free", "effort"),
        "fig28_eso_estimate": lambda: _eso_fig(runs),
        "fig29_contact_position": lambda: _position_fig(
            runs, "contact", (0.015, 0.035), None, ylim=(76.0, 81.0),
            note=" on the wall contact ($x_d$ = 100 mm lies above this range)"),
        "fig30_contact_force": per("contact", "force"),
        "fig31_contact_pressures": per("contact", "pressures"),
        "fig32_contact_valves": lambda: _valve_fig(runs, "contact"),
        "fig33_variation_position": lambda: _position_fig(runs, "impedance-variation",
                                                          (0.2, 0.3), step=1),
        "fig34_variation_pressures": per("impedance-variation", "pressures"),
        "fig35_variation_effort": per("impedance-variation", "effort"),
        "fig36_variation_force": per("impedance-variation", "force"),
        "fig37_leak_position": lambda: _leak_position_fig(runs),
        "fig38_leak_pressures": per("leak", "pressures"),
        "fig39_leak_effort": per("leak", "effort"),
        "fig40_leak_valves": lambda: _valve_fig(runs, "leak"),
        "fig_ts_sweep": lambda: _sweep_fig(sweep),
    }


def thesis_figures(runs: list[RunSummary], sweep: list[SweepPoint], out_dir: Path,
                   gain_set: str = "thesis") -> dict[str, Path]:
    """Write the thesis-figure PNGs of ``gain_set`` into ``out_dir``.

    Parameters
    ----------
    runs : comparison runs; those of ``gain_set`` must cover 3 controllers x 4 scenarios.
    sweep : T_s sweep points (free scenario); points without a rate are drawn as unstable.
        Without any point the sweep figure is not drawn.
    out_dir : folder for the PNGs (created). gain_set : name of the gain set to draw.

    Returns
    -------
    dict
        Figure key (see `FIGURE_KEYS`) -> path of its PNG, ``out_dir / f"{key}.png"``.
    """
    chosen = _select(runs, gain_set)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    with plt.rc_context(_RC):
        for key, build in _builders(chosen, sweep).items():
            if key == "fig_ts_sweep" and not sweep:
                continue
            fig = build()
            paths[key] = out_dir / f"{key}.png"
            fig.savefig(paths[key])
            plt.close(fig)
    return paths
