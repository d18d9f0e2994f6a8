"""Derivative-free baseline: Nelder-Mead on the exact J, in the log-space decision vector.

The exact J is piecewise constant in the gains at fine scale (the valves follow a threshold
decision) and has no useful gradient, which is what a simplex method tolerates. The run is
deterministic: the initial simplex comes from ``np.random.default_rng(seed)`` and every
evaluation is a deterministic simulation, so the same job and seed give the same result.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

from ..parameters import InputError
from .objective import Evaluation, ExactObjective

#: Edge length of the initial simplex as a fraction of each variable's log-range.
SIMPLEX_SCALE = 0.10


@dataclass(frozen=True)
class BaselineResult:
    """Outcome of a derivative-free run.

    Attributes
    ----------
    gains : full gain dict of the best point found. exact_cost : its J (dimensionless).
    evaluations : exact evaluations this run simulated (cache hits excluded).
    wall_time_s : wall time of the run [s].
    history : (evaluation index, best J so far) after each simulated evaluation, index from 1.
    history_times : wall time [s] since the run's start at each entry of ``history``.
    best : the :class:`~pneumodel.tuning.objective.Evaluation` of the best point.
    message : the optimiser's termination message.
    """

    gains: dict[str, float | str]
    exact_cost: float
    evaluations: int
    wall_time_s: float
    history: list[tuple[int, float]] = field(default_factory=list)
    best: Evaluation | None = None
    message: str = ""
    history_times: list[float] = field(default_factory=list)

    def first_reaching(self, cost: float) -> tuple[int, float] | None:
        """(simulated evaluations, wall time [s]) at which the best J so far first was
        <= ``cost``; None if the run never got there."""
        for (n, best), t in zip(self.history, self.history_times):
            if best <= cost:
                return n, t
        return None


def initial_simplex(
    z0: np.ndarray, lower: np.ndarray, upper: np.ndarray, seed: int,
    scale: float = SIMPLEX_SCALE,
) -> np.ndarray:
    """n + 1 vertices: z0 and z0 + scale * range * q_i for a seeded random orthonormal basis q.

    A rotated basis (not the coordinate axes) so that the seed matters; a component that
    would leave the bounds is mirrored to the other side of z0 (|step| <= 10 % of the range,
    so one side is always inside).
    """
    n = z0.size
    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.standard_normal((n, n)))
    q = q * np.sign(np.diag(r))  # unique (Haar-distributed) orthonormal basis
    steps = scale * (upper - lower)[:, None] * q
    vertices = [z0]
    for i in range(n):
        v = z0 + steps[:, i]
        outside = (v < lower) | (v > upper)
        v[outside] = z0[outside] - steps[outside, i]
        vertices.append(np.clip(v, lower, upper))
    simplex = np.array(vertices)
    if np.linalg.matrix_rank(simplex[1:] - simplex[0]) < n:
        # Mirroring can, in degenerate corners, flatten the simplex: use signed axis steps.
        span = scale * (upper - lower)
        simplex = np.vstack([z0, z0 + np.diag(np.where(z0 + span <= upper, span, -span))])
    return simplex


def nelder_mead(objective: ExactObjective, budget: int, seed: int,
                progress: Callable[..., None] | None = None) -> BaselineResult:
    """Minimise the exact J by bounded Nelder-Mead in log space from the job's start point.

    Parameters
    ----------
    objective : the exact objective (its cache is shared with other stages).
    budget : at most this many objective calls (scipy ``maxfev``); cache hits count against
        it but are not simulated, so ``evaluations <= budget``.
    seed : seeds the initial simplex.
    progress : called as ``progress(task, evaluations, budget, info)`` after each call.
    """
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise InputError(f"baseline budget = {budget}: allowed range [1, inf) (integer)")
    z0 = objective.z_start
    lower, upper = objective.log_lower, objective.log_upper
    n_before = len(objective.evaluations)
    history: list[tuple[int, float]] = []
    times: list[float] = []
    best: list[Evaluation] = []

    def f(z: np.ndarray) -> float:
        evaluation = objective.evaluate_log(z)
        if not best or evaluation.cost < best[0].cost:
            best[:] = [evaluation]
        done = len(objective.evaluations) - n_before
        if history and history[-1][0] == done:
            # A cache hit (or the same count): only the best-so-far can have changed.
            history[-1] = (done, best[0].cost)
        else:
            history.append((done, best[0].cost))
            times.append(0.0)
        times[-1] = time.perf_counter() - start
        if progress is not None:
            progress("baseline (Nelder-Mead) evaluations", done, budget,
                     f"best exact J {best[0].cost:.4f}")
        # scipy's simplex arithmetic copes with inf; keep it a plain float.
        return float(evaluation.cost)

    start = time.perf_counter()
    res = minimize(
        f, z0, method="Nelder-Mead", bounds=list(zip(lower, upper)),
        options={"maxfev": budget, "initial_simplex": initial_simplex(z0, lower, upper, seed),
                 "xatol": 1e-6, "fatol": 0.0},
    )
    wall = time.perf_counter() - start
    winner = best[0]
    return BaselineResult(
        gains=dict(winner.gains), exact_cost=winner.cost,
        evaluations=len(objective.evaluations) - n_before, wall_time_s=wall,
        history=history, best=winner, message=str(res.message), history_times=times,
    )


def run_baseline(objective: ExactObjective,
                 progress: Callable[..., None] | None = None) -> BaselineResult:
    """The job's baseline (method, budget = max_evaluations, seed) on ``objective``."""
    options = objective.job.baseline
    if options.method == "nelder-mead":
        return nelder_mead(objective, options.max_evaluations, objective.job.seed, progress)
    raise InputError(f"job.baseline.method: '{options.method}' is unknown")  # pragma: no cover

