"""Runs behind `pneumodel compare`: gain sets x controllers x scenarios, and the T_s sweep.

A *gain set* is a named source of gains: ``thesis`` (the preset's Table II gains) or a result
file (a `pneumodel tune` result.json with ``controller`` and ``tuned.gains``, or a `simulate`
metrics.json with ``controller`` and ``gains``). Runs go to a process pool; each run is
deterministic and results are ordered by job, so the output does not depend on ``jobs``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..components.registry import controllers
from ..executors import open_executor, run_all
from ..parameters import InputError, Preset, check_controller, load_preset
from ..simulation.scenarios import SCENARIOS, Scenario

#: Full-resolution windows kept for the valve-switching figures, per scenario [s].
VALVE_WINDOWS: dict[str, tuple[float, float]] = {
    "free": (0.45, 0.4505),
    "contact": (0.1, 0.1005),
    "impedance-variation": (0.45, 0.4505),
    "leak": (0.4998, 0.5003),
}
#: Controller periods of the T_s sweep [s]; the plant step stays <= SWEEP_MAX_STEP.
#: It reaches 1 ms, where the thesis's counts belong (the plant steps are a loop in the code).
SWEEP_SAMPLE_TIMES: tuple[float, ...] = (0.5e-6, 1e-6, 2e-6, 5e-6, 10e-6, 20e-6, 50e-6, 100e-6,
                                         200e-6, 500e-6, 1e-3)
SWEEP_MAX_STEP = 0.5e-6


@dataclass(frozen=True)
class GainSet:
    """Named gains for some controllers: ``gains[controller]`` maps gain name to value."""

    name: str
    gains: dict[str, dict[str, float | str]]
    source: str
    #: Simulation settings the gains belong to (a tuning job's valve driver).
    settings: dict = field(default_factory=dict)


@dataclass
class RunSummary:
    """What the report needs of one run (picklable: crosses the process pool)."""

    gain_set: str
    controller: str
    scenario: str
    gains: dict
    metrics: dict
    sample_time: float
    substeps: int
    parameters: dict
    model_hash: str
    trajectory: dict[str, np.ndarray] = field(repr=False)
    window: dict[str, np.ndarray] = field(repr=False)
    valve_duty: dict[str, np.ndarray] = field(repr=False)
    failure: str | None = None  # set (and metrics empty) when the run failed
    driver: str = ""


@dataclass(frozen=True)
class SweepPoint:
    """Switching of one controller at one T_s (free scenario, thesis gains)."""

    controller: str
    sample_time: float
    substeps: int
    switches_per_second: float | None  # None: the run failed (unstable at this T_s)
    iae_position_m_s: float | None
    failure: str | None = None
    chamber1_per_second: float | None = None  # V1 + V2 on-switches per second (the thesis's)


def preset_gain_set(preset: Preset | None = None,
                    names: Sequence[str] | None = None) -> GainSet:
    """The preset's gains of ``names`` (default: every registered controller), called
    ``thesis`` for the thesis preset (its Table II gains) and ``preset`` otherwise."""
    preset = preset or load_preset()
    names = tuple(controllers()) if names is None else tuple(names)
    label = "thesis" if preset.source == "thesis" else "preset"
    return GainSet(label, {c: preset.gains[c].as_dict() for c in names}, preset.source)


def thesis_gain_set() -> GainSet:
    """The Table II gains of the built-in preset."""
    return preset_gain_set(load_preset())


def _recorded_preset(doc: dict) -> str | None:
    """The preset a result file was made with: result.json ``preset`` (resolved against the
    job file), metrics.json ``settings.preset``."""
    return doc.get("preset") or (doc.get("settings") or {}).get("preset")


def _same_preset(recorded: str, preset: Preset) -> bool:
    if recorded == preset.source:
        return True
    try:
        return Path(recorded).resolve() == Path(preset.source).resolve()
    except OSError:
        return False


def load_gain_set(path: str | Path, preset: Preset | None = None) -> GainSet:
    """Read a gain set from a tune result.json or a simulate metrics.json.

    The file must have been made on ``preset`` (default: thesis): gains tuned for one plant
    re-run on another would be a silent, meaningless comparison.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not JSON ({exc.msg} at line {exc.lineno})") from None
    preset = preset or load_preset()
    controller = doc.get("controller")
    check_controller(controller, f"{path}: ")
    recorded = _recorded_preset(doc) or "thesis"
    if not _same_preset(recorded, preset):
        raise InputError(f"{path}: made on preset '{recorded}', not on '{preset.source}'; "
                         f"compare it with --preset {recorded}")
    gains = (doc.get("recommended") or doc.get("tuned") or {}).get("gains") or doc.get("gains")
    if not isinstance(gains, dict):
        raise InputError(f"{path}: no 'tuned.gains' or 'gains' object")
    driver = (doc.get("job") or {}).get("driver") or doc.get("driver")
    settings = {"driver": driver} if driver and driver != preset.simulation.driver else {}
    preset.with_overrides(controller, gains=gains, simulation=settings)  # validates the names
    return GainSet(path.stem, {controller: dict(gains)}, str(path), settings)


@dataclass(frozen=True)
class Job:
    """One simulation of the comparison."""

    gain_set: str
    controller: str
    scenario: Scenario | str
    gains: dict
    settings: dict = field(default_factory=dict)
    preset: Preset | None = None  # None: thesis


def jobs_for(
    gain_sets: Sequence[GainSet], scenarios: Sequence[str | Scenario] = tuple(SCENARIOS),
    preset: Preset | None = None, names: Sequence[str] | None = None,
) -> list[Job]:
    """Every (gain set, controller it has, scenario), in a fixed order."""
    from ..simulation.scenarios import get_scenario

    names = tuple(controllers()) if names is None else tuple(names)
    scs = [get_scenario(s) for s in scenarios]
    return [
        Job(g.name, c, s, g.gains[c], settings=dict(g.settings), preset=preset)
        for g in gain_sets
        for c in names
        if c in g.gains
        for s in scs
    ]


def run_job(job: Job) -> RunSummary:
    """Simulate one job (top level, so that worker processes can pickle it)."""
    from ..simulation.runner import SimulationFailure, simulate
    from ..simulation.scenarios import get_scenario

    job = replace(job, scenario=get_scenario(job.scenario))
    try:
        r = simulate(job.controller, job.scenario, job.preset, gains=job.gains,
                     settings=job.settings, window=VALVE_WINDOWS.get(job.scenario.name))
    except SimulationFailure as exc:
        if job.gain_set == "thesis" and job.scenario.name in VALVE_WINDOWS \
                and controllers()[job.controller].reference_results:
            raise  # the reproduction itself failed: nothing to report
        # A tuned gain set (or a controller beyond the thesis) may fail in a scenario: a row,
        # not an abort.
        driver = job.settings.get("driver") or (job.preset.simulation.driver if job.preset
                                                 else "relay")
        return RunSummary(job.gain_set, job.controller, job.scenario.name, dict(job.gains), {},
                          float("nan"), 0, {}, "", {}, {}, {}, failure=str(exc), driver=driver)
    return RunSummary(
        gain_set=job.gain_set,
        controller=job.controller,
        scenario=job.scenario.name,
        gains=r.preset.gains[job.controller].as_dict(),
        metrics=r.metrics,
        sample_time=r.preset.simulation.sample_time,
        substeps=r.info["substeps"],
        parameters=r.preset.parameters.as_dict(),
        model_hash=r.model_hash,
        trajectory=r.trajectory,
        window=r.window,
        valve_duty=r.valve_duty,
        driver=r.info["driver"],
    )


def sweep_jobs(
    names: Sequence[str] | None = None, sample_times: Sequence[float] = SWEEP_SAMPLE_TIMES,
    preset: Preset | None = None,
) -> list[Job]:
    """The T_s sweep: free scenario, preset gains, plant step <= SWEEP_MAX_STEP."""
    gains = preset_gain_set(preset, names)
    free = SCENARIOS["free"]
    return [
        Job(
            gains.name,
            c,
            free,
            gains.gains[c],
            {"sample_time": ts, "substeps": max(1, math.ceil(ts / SWEEP_MAX_STEP - 1e-9))},
            preset,
        )
        for c in gains.gains
        for ts in sample_times
    ]


def run_sweep_job(job: Job) -> SweepPoint:
    """One sweep point; a failed (unstable) run is a point without a value, not an error."""
    from ..simulation.runner import SimulationFailure, simulate

    ts, n = job.settings["sample_time"], job.settings["substeps"]
    try:
        r = simulate(job.controller, job.scenario, job.preset, gains=job.gains,
                     settings=job.settings)
    except SimulationFailure as exc:
        return SweepPoint(job.controller, ts, n, None, None, str(exc))
    return SweepPoint(
        job.controller, ts, n, r.metrics["switches_per_second"], r.metrics["iae_position_m_s"],
        chamber1_per_second=r.metrics["chamber1_excitations"] / job.scenario.duration,
    )


def _prebuild(jobs: Sequence[Job], announce: Callable | None = None) -> None:
    """Compile every needed loop once in this process, so workers only load from the cache."""
    from ..simulation.runner import build_loop, chunk_length, prepare

    options = set()
    for job in jobs:
        _, cfg, opt, _ = prepare(job.controller, job.scenario, job.preset, gains=job.gains,
                                 settings=job.settings)
        options.add((opt, chunk_length(opt, cfg.simulation.sample_time)))
    for opt, chunk in sorted(options, key=lambda oc: (oc[0].tag(), oc[1])):
        build_loop(opt, announce=announce, chunk=chunk)


def run_parallel(
    fn: Callable,
    jobs: Sequence[Job],
    n_jobs: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    announce: Callable | None = None,
    scheduler: str | None = None,
) -> list:
    """``[fn(job) for job in jobs]`` on the executor of ``scheduler`` with ``n_jobs`` workers
    (default: a local process pool, one per core); see :mod:`pneumodel.executors`.

    Ctrl-C raises :class:`~pneumodel.executors.Interrupted` with the finished results."""
    _prebuild(jobs, announce)
    with open_executor(scheduler, n_jobs) as executor:
        return run_all(fn, jobs, executor, progress)
