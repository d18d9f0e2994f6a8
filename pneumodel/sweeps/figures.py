"""The figures of a sweep: metric distributions, failure rates, and the rank sensitivity of
each metric to each varied input.

Every figure groups the runs by (controller, gain set). pandas is part of the optional
``[scale]`` extra, so it is imported inside the functions.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.stats import rankdata  # noqa: E402

from ..validation import InputError  # noqa: E402
from .output import _atomic, require_scale  # noqa: E402

if TYPE_CHECKING:
    import pandas

__all__ = ["sweep_figures", "rank_correlations", "metric_label", "STYLE"]

#: As in :mod:`pneumodel.report.figures` (not imported: that module loads the simulator).
STYLE = {"figure.dpi": 110, "axes.grid": True, "grid.alpha": 0.3, "font.size": 9,
         "axes.titlesize": 10, "legend.fontsize": 8, "legend.framealpha": 0.9}

#: Axis labels (with units) of the metrics; others are labelled from their unit suffix.
_LABELS = {"iae_position_m_s": "IAE of position [m s]", "control_effort": "control effort [kg]",
           "switches_per_second": "switches per second [1/s]",
           "sse_position_m": "mean position error [m]",
           "delivered_effort_kg": "delivered effort [kg]"}
_SUFFIX_UNITS = (("_m_s", "m s"), ("_pa", "Pa"), ("_kg", "kg"), ("_n", "N"), ("_s", "s"),
                 ("_m", "m"))
#: Metrics spanning decades between gain sets: a linear axis would hide all but the largest.
_LOG_METRICS = frozenset({"switches_per_second"})
#: (label, row mask) of each (controller, gain set) group.
_Groups = list[tuple[str, np.ndarray]]


def metric_label(name: str) -> str:
    """The axis label of metric ``name`` with its unit, e.g. "IAE of position [m s]"."""
    if name in _LABELS:
        return _LABELS[name]
    for suffix, unit in _SUFFIX_UNITS:
        if name.endswith(suffix):
            return f"{name[: -len(suffix)].replace('_', ' ')} [{unit}]"
    return name.replace("_", " ")


def _short(name: str) -> str:
    """The metric's label without the unit (heatmap columns, panel titles)."""
    return metric_label(name).split(" [")[0]


def _values(series: pandas.Series) -> np.ndarray:
    """float64 values of a (possibly nullable) column, NaN where missing."""
    return series.to_numpy(dtype=float, na_value=np.nan)


def _check(table: pandas.DataFrame, names: Sequence[str]) -> None:
    if missing := [n for n in names if n not in table.columns]:
        raise InputError(f"sweep figures: {missing} are not columns of the table")


def _ok(table: pandas.DataFrame) -> np.ndarray:
    """Boolean mask of the successful runs (no ``failure`` column: all of them)."""
    if "failure" not in table.columns:
        return np.ones(len(table), dtype=bool)
    return table["failure"].isna().to_numpy()


def rank_correlations(table: pandas.DataFrame, inputs: Sequence[str],
                      metrics: Sequence[str]) -> pandas.DataFrame:
    """Spearman rank correlation of each input (rows) with each metric (columns).

    Parameters
    ----------
    table : sweep rows (:func:`pneumodel.sweeps.output.read_table`); only the successful
        runs (``failure`` null) count, and of those the pairs where both values exist.
    inputs, metrics : column names.

    Returns
    -------
    pandas.DataFrame
        Values in [-1, 1] (average ranks for ties, as :func:`scipy.stats.spearmanr`); NaN
        where the input or the metric is constant or fewer than 3 pairs exist.
    """
    require_scale()
    import pandas as pd

    _check(table, [*inputs, *metrics])
    ok = table[_ok(table)]
    out = pd.DataFrame(np.nan, index=list(inputs), columns=list(metrics), dtype=float)
    for i in inputs:
        x_all = _values(ok[i])
        for m in metrics:
            y_all = _values(ok[m])
            both = np.isfinite(x_all) & np.isfinite(y_all)
            if np.count_nonzero(both) < 3:
                continue
            rx, ry = rankdata(x_all[both]), rankdata(y_all[both])
            rx, ry = rx - rx.mean(), ry - ry.mean()
            # Checked rather than divided: a constant column carries no information (NaN),
            # which is no reason for the RuntimeWarning of 0/0 (or spearmanr's warning).
            denom = np.sqrt(np.sum(rx**2) * np.sum(ry**2))
            if denom > 0:
                out.loc[i, m] = float(np.clip(np.sum(rx * ry) / denom, -1.0, 1.0))
    return out


def _group_label(controller: str, gain_set: str) -> str:
    from ..components.registry import controllers

    spec = controllers().get(controller)  # one not in this installation: its own name
    return f"{spec.label if spec else controller} / {gain_set}"


def _groups(table: pandas.DataFrame) -> _Groups:
    """(label, row mask) per (controller, gain set), in order of first appearance."""
    keys = dict.fromkeys(zip(table["controller"], table["gain_set"]))
    ctrl, gains = table["controller"].to_numpy(), table["gain_set"].to_numpy()
    return [(_group_label(c, g), (ctrl == c) & (gains == g)) for c, g in keys]


def _save(fig: plt.Figure, path: Path) -> None:
    """Write ``fig`` as PNG atomically, like the data files, and close it."""
    try:
        with _atomic(path) as tmp:
            fig.savefig(tmp, format="png")
    finally:
        plt.close(fig)


def _bins(values: np.ndarray, log: bool) -> np.ndarray:
    """Bin edges shared by every group of a panel, so their bars compare."""
    n = int(np.clip(np.sqrt(values.size) * 2, 10, 40))
    if log:
        lo, hi = values.min(), values.max()
        if hi <= lo * 1.01:  # (nearly) one value: widened, as histogram_bin_edges does
            lo, hi = lo / 1.5, hi * 1.5
        return np.geomspace(lo, hi, n + 1)
    return np.histogram_bin_edges(values, bins=n)


def _distributions(table: pandas.DataFrame, metrics: Sequence[str], ok: np.ndarray,
                   groups: _Groups, path: Path) -> None:
    ncols = 2 if len(metrics) > 1 else 1
    nrows = -(-len(metrics) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.2 * ncols + 2.2, 3.4 * nrows),
                             layout="constrained", squeeze=False)
    fig.suptitle(f"Metric distributions of {int(ok.sum())} successful runs "
                 f"({int((~ok).sum())} failed runs excluded)", fontsize=11)
    handles = {}
    for ax, metric in zip(axes.flat, metrics):
        values = _values(table[metric])
        log = metric in _LOG_METRICS
        usable = ok & np.isfinite(values) & ((values > 0) if log else True)
        notes = []
        if n_missing := int(np.count_nonzero(ok & ~np.isfinite(values))):
            notes.append(f"{n_missing} without a value")
        if log and (n_zero := int(np.count_nonzero(ok & np.isfinite(values) & (values <= 0)))):
            notes.append(f"{n_zero} at 0 not shown")
        ax.set_title(_short(metric) + (f" ({', '.join(notes)})" if notes else ""))
        ax.set_xlabel(metric_label(metric))
        ax.set_ylabel("runs")
        if not usable.any():
            ax.text(0.5, 0.5, "no values", transform=ax.transAxes, ha="center", va="center")
            continue
        bins = _bins(values[usable], log)
        for j, (name, mask) in enumerate(groups):
            sel = values[usable & mask]
            color = f"C{j % 10}"
            ax.hist(sel, bins=bins, histtype="stepfilled", color=color, alpha=0.18)
            _, _, patches = ax.hist(sel, bins=bins, histtype="step", color=color, lw=1.5)
            handles.setdefault(f"{name} ({int(np.count_nonzero(ok & mask))} runs)", patches[0])
        if log:
            ax.set_xscale("log")
        else:  # 1e-4 m rather than 0.00010: the digits of small SI values stay readable
            ax.ticklabel_format(axis="x", style="sci", scilimits=(-2, 4), useMathText=True)
    for ax in axes.flat[len(metrics):]:
        ax.set_visible(False)
    if handles:
        fig.legend(list(handles.values()), list(handles), loc="outside right upper",
                   title="controller / gain set")
    _save(fig, path)


def _failures(table: pandas.DataFrame, ok: np.ndarray, groups: _Groups, path: Path) -> None:
    scenarios = list(dict.fromkeys(table["scenario"]))
    scen = table["scenario"].to_numpy()
    n_bars = len(scenarios) * len(groups)
    fig, ax = plt.subplots(figsize=(max(6.5, 0.45 * n_bars + 4.0), 4.2), layout="constrained")
    width = 0.8 / max(len(groups), 1)
    top = 0.0
    for j, (name, mask) in enumerate(groups):
        rates, texts, xs = [], [], []
        for s, scenario in enumerate(scenarios):
            sel = mask & (scen == scenario)
            if not sel.any():
                continue
            n, k = int(sel.sum()), int((~ok & sel).sum())
            xs.append(s + (j - (len(groups) - 1) / 2) * width)
            rates.append(100.0 * k / n)
            texts.append(f"{k}/{n}")
        bars = ax.bar(xs, rates, width=width * 0.92, color=f"C{j % 10}", label=name)
        ax.bar_label(bars, texts, padding=2, fontsize=8, rotation=90 if n_bars > 10 else 0)
        top = max([top, *rates])
    ax.set_xticks(range(len(scenarios)), scenarios)
    ax.set_xlabel("scenario")
    ax.set_ylabel("failed runs [%]")
    # Room above the tallest bar for its "failed/total" label.
    ax.set_ylim(0, min(100.0, max(top, 8.0)) * 1.3)
    ax.grid(axis="x", visible=False)
    ax.set_title(f"Failure rate per scenario: {int((~ok).sum())} of {len(table)} runs failed "
                 "(bar labels: failed/total)")
    if groups:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
                  title="controller / gain set")
    _save(fig, path)


def _sensitivity(table: pandas.DataFrame, inputs: Sequence[str], metrics: Sequence[str],
                 ok: np.ndarray, groups: _Groups, path: Path) -> None:
    ncols = min(len(groups), 2) or 1
    nrows = max(-(-len(groups) // ncols), 1)
    cell_w, cell_h = 1.05, 0.55
    fig, axes = plt.subplots(nrows, ncols, squeeze=False, layout="constrained",
                             figsize=(ncols * (cell_w * len(metrics) + 1.6) + 1.2,
                                      nrows * (cell_h * len(inputs) + 2.2)))
    fig.suptitle("Sensitivity: Spearman rank correlation of each varied input with each "
                 "metric (successful runs; — : constant input or metric)", fontsize=11)
    # NaN (constant input or metric) as light grey, labelled "—".
    cmap = plt.get_cmap("RdBu_r").with_extremes(bad="0.88")
    image = None
    for ax, (name, mask) in zip(axes.flat, groups):
        rho = rank_correlations(table[mask], inputs, metrics).to_numpy()
        image = ax.imshow(np.ma.masked_invalid(rho), cmap=cmap, vmin=-1, vmax=1, aspect="auto")
        for (r, c), value in np.ndenumerate(rho):
            text = "—" if np.isnan(value) else f"{value:+.2f}"
            ax.text(c, r, text, ha="center", va="center", fontsize=9,
                    color="white" if abs(np.nan_to_num(value)) > 0.6 else "black")
        ax.set_xticks(range(len(metrics)), [_short(m) for m in metrics], rotation=30,
                      ha="right", rotation_mode="anchor")
        ax.set_yticks(range(len(inputs)), list(inputs))
        ax.grid(False)
        ax.set_title(f"{name} (n = {int((ok & mask).sum())})")
    for ax in axes.flat[len(groups):]:
        ax.set_visible(False)
    if image is not None:
        fig.colorbar(image, ax=axes, label="Spearman ρ [1]", shrink=0.9)
    _save(fig, path)


def sweep_figures(table: pandas.DataFrame, inputs: Sequence[str], out_dir: Path,
                  metrics: Sequence[str] = ("iae_position_m_s", "switches_per_second",
                                            "sse_position_m", "delivered_effort_kg"),
                  ) -> dict[str, Path]:
    """Write the three sweep figures as PNGs into ``out_dir``.

    Parameters
    ----------
    table : sweep rows (:func:`pneumodel.sweeps.output.read_table`) with the columns
        ``controller``, ``gain_set``, ``scenario``, ``failure``, ``inputs`` and ``metrics``.
    inputs : the varied inputs (rows of the sensitivity heatmaps).
    out_dir : folder of the PNGs (created if missing).
    metrics : the metrics shown (SI units, see :func:`metric_label`).

    Returns
    -------
    dict
        ``fig_sweep_distributions``, ``fig_sweep_failures``, ``fig_sweep_sensitivity``:
        the PNG paths.
    """
    require_scale()
    if not metrics:
        raise InputError("sweep figures: no metrics to show")
    _check(table, ["controller", "gain_set", "scenario", *inputs, *metrics])
    table = table.reset_index(drop=True)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ok, groups = _ok(table), _groups(table)
    paths = {name: out_dir / f"{name}.png" for name in
             ("fig_sweep_distributions", "fig_sweep_failures", "fig_sweep_sensitivity")}
    with plt.rc_context(STYLE):
        _distributions(table, metrics, ok, groups, paths["fig_sweep_distributions"])
        _failures(table, ok, groups, paths["fig_sweep_failures"])
        _sensitivity(table, inputs, metrics, ok, groups, paths["fig_sweep_sensitivity"])
    return paths
