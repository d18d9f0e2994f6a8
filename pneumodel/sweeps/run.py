"""`pneumodel sweep`: every gain set x controller x scenario x design point, on an executor.

Each run is one row of ``results.parquet``: its identification, the varied inputs (one column
each, named after the input), every metric of ``simulate`` and, for a failed run, the reason
and time (a failed run is a row, not a crash). Optional trajectories go to
``trajectories.nc`` (one xarray dataset, run as a dimension). ``sweep.json`` records the sweep,
model hashes, versions and counts. Results do not depend on the executor or the number of
workers (the runs are deterministic and kept in task order).
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..executors import Interrupted, open_executor, run_all
from ..io import atomic_write_text
from ..parameters import InputError
from ..simulation.scenarios import Scenario
from .files import Sweep

#: Rows of the record kept for trajectories.nc.
TRAJECTORY_SIGNALS = ("x", "x_d", "v", "p1", "p2", "p1_d", "p2_d", "u1", "u2", "mode1", "mode2")
#: Samples per run in trajectories.nc (resampled on [0, duration]).
TRAJECTORY_SAMPLES = 2000


@dataclass(frozen=True)
class PointTask:
    """One run of a sweep (picklable: names, numbers, a preset and a scenario)."""

    run: int
    point: int
    gain_set: str
    controller: str
    scenario: Scenario
    inputs: dict[str, float]
    preset: Any
    params: dict[str, float] = field(default_factory=dict)
    gains: dict[str, float | str] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)
    trajectory: bool = False


def metric_columns(metrics: dict[str, Any] | None, n_steps: int) -> dict[str, Any]:
    """The metrics of a run as flat columns (None where the run failed)."""
    m = metrics or {}
    exc = m.get("valve_excitations") or [None] * 4
    rms = m.get("rms_pressure_error_pa") or [None, None]
    peak = m.get("max_pressure_error_pa") or [None, None]
    settle = list(m.get("settling_time_s") or []) + [None] * n_steps
    out = {"sse_position_m": m.get("sse_position_m"),
           "iae_position_m_s": m.get("iae_position_m_s"),
           **{f"valve_excitations_v{j + 1}": exc[j] for j in range(4)},
           "chamber1_excitations": m.get("chamber1_excitations"),
           "switches_per_second": m.get("switches_per_second"),
           "control_effort": m.get("control_effort"),
           "delivered_effort_kg": m.get("delivered_effort_kg"),
           "rms_pressure_error_ch1_pa": rms[0], "rms_pressure_error_ch2_pa": rms[1],
           "max_pressure_error_ch1_pa": peak[0], "max_pressure_error_ch2_pa": peak[1],
           "max_wall_force_n": m.get("max_wall_force_n")}
    out.update({f"settling_time_step{j + 1}_s": settle[j] for j in range(n_steps)})
    return out


def run_point(task: PointTask) -> tuple[dict[str, Any], dict[str, np.ndarray] | None]:
    """Simulate one run (top level: executors pickle it); a failure is a row."""
    from ..simulation.runner import SimulationFailure, simulate

    try:
        r = simulate(task.controller, task.scenario, task.preset, task.params, task.gains,
                     task.settings)
    except SimulationFailure as exc:
        return _row(task, exc)
    return _row(task, r)


#: Runs per compiled call (:func:`run_batch`) unless ``pneumodel sweep --batch`` says.
BATCH_RUNS = 4


def run_batch(tasks: tuple[PointTask, ...]) -> list[tuple[dict[str, Any],
                                                          dict[str, np.ndarray] | None]]:
    """Simulate several runs with one compiled loop per loop structure (top level:
    executors pickle it): :func:`pneumodel.simulation.runner.simulate_batch`, whose results
    are those of :func:`run_point` number for number. Rows come back in task order."""
    from ..simulation.runner import RunRequest, simulate_each

    if len(tasks) == 1:
        return [run_point(tasks[0])]
    results = simulate_each([RunRequest(t.controller, t.scenario, t.preset, t.params, t.gains,
                                        t.settings) for t in tasks])
    return [_row(t, r) for t, r in zip(tasks, results)]


def batches_of(tasks: list[PointTask], size: int) -> list[tuple[PointTask, ...]]:
    """Consecutive runs of the same gain set, controller and scenario, ``size`` at most per
    batch (the design points of one scenario usually share one loop structure)."""
    batches: list[list[PointTask]] = []
    for t in tasks:
        last = batches[-1] if batches else None
        if last and len(last) < size and (last[0].gain_set, last[0].controller,
                                          last[0].scenario.name) == \
                (t.gain_set, t.controller, t.scenario.name):
            last.append(t)
        else:
            batches.append([t])
    return [tuple(b) for b in batches]


def _row(task: PointTask, result) -> tuple[dict[str, Any], dict[str, np.ndarray] | None]:
    """A run's row (and resampled trajectory) from its SimulationResult or failure."""
    from ..simulation.runner import SimulationFailure, prepare

    n_steps = len(task.scenario.reference_steps)
    row: dict[str, Any] = {"run": task.run, "point": task.point, "gain_set": task.gain_set,
                           "controller": task.controller, "scenario": task.scenario.name,
                           **task.inputs}
    if isinstance(result, SimulationFailure):
        from ..codegen.functions import model_fingerprint

        _, _, options, _ = prepare(task.controller, task.scenario, task.preset, task.params,
                                   task.gains, task.settings)
        row.update(model_hash=model_fingerprint(options), failure=result.reason,
                   failure_time_s=result.t, **metric_columns(None, n_steps))
        return row, None
    r = result
    row.update(model_hash=r.model_hash, failure=None, failure_time_s=None,
               **metric_columns(r.metrics, n_steps))
    traj = None
    if task.trajectory:
        from .output import resample

        traj = resample({"t": r.trajectory["t"],
                         **{k: r.trajectory[k] for k in TRAJECTORY_SIGNALS}},
                        TRAJECTORY_SAMPLES)
    return row, traj


def tasks_of(sweep: Sweep) -> list[PointTask]:
    """Every run of ``sweep`` in a fixed order: gain set, controller, scenario, point."""
    from ..parameters import gain_specs

    points = sweep.points()
    driver = sweep.preset.simulation.driver
    tasks = []
    for gs in sweep.gain_sets:
        for c in sweep.controllers:
            if c not in gs.gains:
                continue
            own = gain_specs(c, driver)
            for sc in sweep.scenarios:
                for k, point in enumerate(points):
                    params = {n: v for n, v in point.items()
                              if sweep.targets[n] == "parameter"}
                    gains = {**gs.gains[c], **{n: v for n, v in point.items()
                                               if sweep.targets[n] == "gain" and n in own}}
                    settings = {**sweep.settings, **{n: (int(round(v)) if n == "substeps"
                                                         else v) for n, v in point.items()
                                                     if sweep.targets[n] == "setting"}}
                    tasks.append(PointTask(len(tasks), k, gs.name, c, sc, dict(point),
                                           sweep.preset, params, gains, settings,
                                           sweep.trajectories))
    return tasks


def check_tasks(tasks: list[PointTask], announce: Callable | None = None) -> list[str]:
    """Validate every run before any work (one line naming the point on a bad value) and
    build each needed library once here, so that workers only load them."""
    from ..simulation.runner import build_loop, chunk_length, prepare
    from ..validation import InputError

    options, notes = {}, set()
    for t in tasks:
        try:
            _, cfg, opt, n = prepare(t.controller, t.scenario, t.preset, t.params, t.gains,
                                     t.settings)
        except InputError as exc:
            shown = ", ".join(f"{k} = {v:g}" for k, v in t.inputs.items())
            raise InputError(f"sweep point {t.point} ({shown}): {exc}") from None
        chunk = chunk_length(opt, cfg.simulation.sample_time)
        options[(opt.tag(), chunk)] = (opt, chunk)
        notes.update(n)
    for opt, chunk in options.values():
        build_loop(opt, announce=announce, chunk=chunk)
    return sorted(notes)


#: Metrics summarised per group in sweep.json.
SUMMARY_METRICS = ("iae_position_m_s", "switches_per_second", "sse_position_m",
                   "delivered_effort_kg")


def group_statistics(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (gain set, controller, scenario): runs, failures, failure rate, and the median and
    95th percentile of the main metrics over the successful runs."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["gain_set"], r["controller"], r["scenario"]), []).append(r)
    out = []
    for (gs, c, sc), members in groups.items():
        ok = [r for r in members if r["failure"] is None]
        entry = {"gain_set": gs, "controller": c, "scenario": sc, "runs": len(members),
                 "failed": len(members) - len(ok),
                 "failure_rate": (len(members) - len(ok)) / len(members)}
        for m in SUMMARY_METRICS:
            values = np.array([r[m] for r in ok], dtype=float)
            entry[m] = ({"median": float(np.median(values)),
                         "p95": float(np.percentile(values, 95))} if values.size else None)
        out.append(entry)
    return out


def point_statistics(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (gain set, controller), over the design points (plants): a point fails if any of
    its scenarios fails; otherwise its IAE and switching are summed over the scenarios. The
    failure rate and the median and 95th percentile of those sums over the points."""
    by_point: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        by_point.setdefault((r["gain_set"], r["controller"], r["point"]), []).append(r)
    groups: dict[tuple, list[list[dict[str, Any]]]] = {}
    for (gs, c, _), members in by_point.items():
        groups.setdefault((gs, c), []).append(members)
    out = []
    for (gs, c), points in groups.items():
        ok = [p for p in points if all(r["failure"] is None for r in p)]
        entry = {"gain_set": gs, "controller": c, "points": len(points),
                 "failed": len(points) - len(ok),
                 "failure_rate": (len(points) - len(ok)) / len(points)}
        for m in ("iae_position_m_s", "switches_per_second"):
            sums = np.array([sum(r[m] for r in p) for p in ok], dtype=float)
            entry[f"{m}_sum_over_scenarios"] = (
                {"median": float(np.median(sums)), "p95": float(np.percentile(sums, 95))}
                if sums.size else None)
        out.append(entry)
    return out


def run_sweep(sweep: Sweep, out_dir: Path, scheduler: str | None = None,
              workers: int | None = None, progress: Callable[[int, int], None] | None = None,
              announce: Callable | None = None, command: str = "pneumodel sweep",
              batch: int = BATCH_RUNS) -> dict[str, Path]:
    """Run ``sweep`` into ``out_dir``; returns the paths written.

    ``batch`` runs of one scenario share a compiled call (:func:`run_batch`), fewer where
    that would leave a worker of a local pool idle; the results do not depend on it.

    Ctrl-C keeps the finished rows: ``results.parquet`` holds them, ``sweep.json`` says
    ``complete: false``, and :class:`~pneumodel.executors.Interrupted` is raised again.
    """
    from ..report.outputs import versions
    from .output import require_scale, write_table, write_trajectories

    require_scale()
    tasks = tasks_of(sweep)
    check_tasks(tasks, announce)
    if not isinstance(batch, int) or batch < 1:
        raise InputError(f"batch = {batch!r}: allowed range [1, inf) (integer)")
    if scheduler is None:  # a local pool: keep every worker busy
        pool = workers or os.cpu_count() or 1
        batch = max(1, min(batch, math.ceil(len(tasks) / pool)))
    groups = batches_of(tasks, batch)
    start = time.perf_counter()
    complete = True
    try:
        with open_executor(scheduler, workers) as executor:
            results = [r for group in run_all(run_batch, groups, executor, progress,
                                              sizes=[len(g) for g in groups]) for r in group]
    except Interrupted as exc:
        results = [r for i in sorted(exc.finished) for r in exc.finished[i]]
        complete = False
    wall = time.perf_counter() - start
    rows = [r for r, _ in results]
    out_dir.mkdir(parents=True, exist_ok=True)
    inputs = [v.name for v in sweep.variables]
    columns = ["run", "gain_set", "controller", "scenario", "point", *inputs, "model_hash",
               "failure", "failure_time_s"]
    columns += [k for k in (rows[0] if rows else {}) if k not in columns]
    meta = {"sweep": json.dumps(sweep.document, sort_keys=True, default=str),
            "versions": json.dumps(versions(), sort_keys=True)}
    paths = {"table": out_dir / "results.parquet", "summary": out_dir / "sweep.json"}
    write_table(rows, paths["table"], columns, meta)
    if sweep.trajectories and complete:
        paths["trajectories"] = out_dir / "trajectories.nc"
        write_trajectories([(r["run"], t) for r, t in results if t is not None],
                           paths["trajectories"], TRAJECTORY_SAMPLES)
    if complete and rows:
        from .figures import sweep_figures
        from .output import read_table

        figures = sweep_figures(read_table(paths["table"]), inputs, out_dir / "figures")
        paths.update(figures)
    failed = sum(1 for r in rows if r["failure"] is not None)
    summary = {
        "groups": group_statistics(rows),
        "points": point_statistics(rows),
        "name": sweep.name, "source": sweep.source, "command": command, "complete": complete,
        "runs": len(tasks), "finished": len(rows), "failed": failed,
        "failure_rate": failed / len(rows) if rows else None,
        "inputs": inputs, "design": sweep.design.as_dict(),
        "variables": [v.as_dict() for v in sweep.variables],
        "preset": sweep.preset.source, "preset_lineage": list(sweep.preset.lineage),
        "model_hashes": sorted({r["model_hash"] for r in rows}),
        "executor": scheduler or "local process pool", "workers": workers,
        "runs_per_call": batch,
        "wall_time_s": wall, "runs_per_second": len(rows) / wall if wall > 0 else None,
        "versions": versions(), "sweep": sweep.document,
    }
    atomic_write_text(paths["summary"], json.dumps(summary, indent=2, default=str) + "\n")
    if not complete:
        raise Interrupted({})
    return paths
