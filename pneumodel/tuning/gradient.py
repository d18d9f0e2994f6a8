"""Gradient-based tuning on the smoothed surrogate with casadi ``nlpsol``, judged on exact J.

The surrogate cost is J with the surrogate's metrics in place of the exact ones, normalised by
the same thesis-gain values (:class:`~pneumodel.tuning.objective.ExactObjective`):

    J_sur(z) = sum_s w_s [W_t IAE~_s/IAE_s(thesis) + W_sw SPS~_s/SPS_s(thesis)
                          + W_e EFF~_s/EFF_s(thesis)] / sum_s w_s

It is minimised over z = log(gains) within the job's bounds by IPOPT with a limited-memory
Hessian; its gradient is exact (forward sensitivities through the compiled rollout, see
:mod:`.surrogate`). Continuation: the valve-smoothing width shrinks stage by stage, each
stage starting from the previous solution; after each stage the exact J is computed at the
stage's solution, and the answer is the best by exact J (the start point included).

Multi-start: optionally a seeded Sobol design in the log box is first scored on the exact J
(:func:`screening_points`) and the continuation runs from the best points. Measured for
ESO-SMC, whose smoothed loop does not chatter at 3 and 10 x the typical |u| (5-20 switches/s
against the exact model's 1e3-4e5): from the job's start the surrogate leads away from the
exact optimum (exact J 1.17); from the best of 16 screened points (1.044) the first stage
reaches 1.022, below Nelder-Mead's 1.030.

Cost (issue #11): a full-horizon surrogate rollout of the thesis ADRC job (three scenarios,
three sensitivity directions) costs about three exact evaluations. The options ``horizons``
(a stage on a shorter surrogate horizon costs proportionally less), per-stage ``max_iter``,
``warm_start`` (a stage starts from the previous stage's multipliers, small barrier),
``stop_without_gain`` (a stage that does not improve the exact J ends the continuation) and
``restart_from_best`` (the stage after such a stage starts from the best point instead)
bound the stage's work. Measured on the thesis ADRC job: the narrower stages (1 and 0.3 x
|u|) spent 74 s of 100 s without improving the widest stage's exact J; the widest width on
the first reference step (0.2 s), then on the whole horizon, reaches a similar exact J
(1.045 against 1.041) with 28 instead of ~110 rollouts. On SMC the same 0.2 s stage leads
away (exact J 1.86 against 1.21 at the start), on ESO-SMC to a failing gain set (exact J =
inf): a short horizon is a per-job choice, not a default. On all three thesis jobs the
Nelder-Mead baseline reaches the gradient stage's best exact J within 5-26 exact
evaluations, i.e. faster than the gradient stage (``comparison`` in result.json).

Measured (ADRC, 20 ms): the surrogate's gradients equal finite differences for valve widths
down to ~0.3 x the typical |u|; narrower, the smoothed loop starts to chatter and its
tangent dynamics blow up, so the default continuation stops there.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .objective import Evaluation, risk_weights
from .surrogate import Surrogate, SurrogateSpec

#: Surrogate cost reported where the surrogate diverges (J is ~1 per unit weight elsewhere).
DIVERGED_COST = 1e3
#: Relative width of the components' smoothed sign/abs/step (``law_width``), fixed over the
#: continuation: 1e-3 x the scale each law declares (for pressures, 0.1 % of P_s - P_atm).
LAW_WIDTH = 1e-3
#: Default valve-smoothing widths, relative to the thesis gains' mean |u| per chamber.
DEFAULT_RELATIVE_WIDTHS: tuple[float, ...] = (3.0, 1.0, 0.3)


@dataclass
class Stage:
    """One continuation stage: its width, the surrogate and exact cost at its solution."""

    valve_width: float
    surrogate_cost: float
    exact_cost: float
    gains: dict
    status: str
    iterations: int
    wall_time_s: float
    start: int = 0  # index of the multi-start the stage belongs to
    horizon: float | None = None  # surrogate horizon [s] of the stage (None: the job's)
    rollouts: int = 0  # surrogate rollouts the stage ran (its normalising one included)


@dataclass
class GradientResult:
    """Outcome of the gradient-based tuning: best gains by exact J, screening, stage trace.

    ``start`` is the job's start point's evaluation, ``screening`` those of the design
    points; ``start_points`` are indices into [job start,
    screening points...] of the continuations' starts; ``source`` names where the answer
    came from.
    """

    gains: dict
    exact_cost: float
    source: str = "start point"
    start: Evaluation | None = None
    stages: list[Stage] = field(default_factory=list)
    screening: list[Evaluation] = field(default_factory=list)
    screening_wall_time_s: float = 0.0
    start_points: list[int] = field(default_factory=list)
    wall_time_s: float = 0.0
    #: Surrogate rollouts and exact evaluations (simulated, cache hits excluded) it ran.
    rollouts: int = 0
    exact_evaluations: int = 0
    #: (exact evaluations so far, best exact J so far, wall time [s]) after each exact
    #: evaluation of the stage (the screening batch counted as one entry).
    history: list[tuple[int, float, float]] = field(default_factory=list)


class _Cost(ca.Callback):
    """casadi callback: z -> J_sur(z), with an exact gradient (a second callback)."""

    def __init__(self, name: str, fn, nz: int) -> None:
        ca.Callback.__init__(self)
        self._fn, self._nz = fn, nz
        self._jac = None
        self.construct(name, {})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self._nz, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, 1)

    def eval(self, arg):
        return [self._fn(np.asarray(arg[0]).ravel())[0]]

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac = _Gradient(name, self._fn, self._nz, opts)
        return self._jac


class _Gradient(ca.Callback):
    def __init__(self, name: str, fn, nz: int, opts) -> None:
        ca.Callback.__init__(self)
        self._fn, self._nz = fn, nz
        self.construct(name, opts)

    def get_n_in(self):
        return 2  # z and the nominal output

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self._nz, 1) if i == 0 else ca.Sparsity.dense(1, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, self._nz)

    def eval(self, arg):
        return [ca.DM(self._fn(np.asarray(arg[0]).ravel())[1]).T]


class SurrogateObjective:
    """J_sur and its gradient, with the exact objective's normalisers and weights."""

    def __init__(self, exact, chunk: int = 2000, law_width: float = LAW_WIDTH) -> None:
        from ..simulation.runner import prepare

        job = exact.job
        self.exact = exact
        names = tuple(v.name for v in job.variables)
        self.weights = dict(job.scenarios)
        fixed = {k: v for k, v in exact.base_gains.items() if k not in names}
        scenarios = tuple(exact.scenarios.values())
        # The surrogate smooths the exact model the objective runs (same substeps, driver).
        _, _, options, _ = prepare(job.controller, scenarios[0], exact.preset,
                                   settings=job.simulation_settings())
        spec = SurrogateSpec(job.controller, names, options.eso_input, options.impedance_form,
                             options.substeps, options.driver, options.pressure_split)
        #: One rollout per plant and scenario (plant-major, as the exact objective); they run
        #: in threads (the Surrogate's executor).
        self.plants = exact.plants
        entries = tuple((sc, plant) for plant in self.plants for sc in scenarios)
        self.surrogate = Surrogate(spec, entries, job.horizon, preset=exact.preset,
                                   fixed=fixed, sample_time=job.sample_time, chunk=chunk)
        effort = [exact.reference_metrics[s]["control_effort"] for s in self.weights]
        duration = job.horizon
        # typical |u| per chamber at the reference gains [kg/s]: sets the smoothing widths
        self.u_scale = float(np.mean(effort) / (2 * duration))
        self.law_width = law_width
        self._cache: dict[tuple, tuple[float, np.ndarray]] = {}
        # The reference point in log space (a gain of 0, such as the thesis's threshold, has
        # no logarithm: it is taken as 1e-12).
        start = dict(job.start)
        self._z_thesis = exact.log_from_gains({
            k: (max(float(v), 1e-12) if not isinstance(v, str) else start[k])
            for k, v in exact.reference_gains.items() if k in names})
        self.widths = (self.u_scale, 1e-7, 0.1, 0.01 * self.u_scale, law_width)
        self.normalisers = dict(exact.normalisers)
        #: With normalise = "none" the scales are fixed; else each stage re-normalises by the
        #: surrogate's own metrics at the reference gains.
        self.fixed_scales = job.normalise == "none"
        #: Surrogate rollouts allowed per stage (each costs seconds at the full horizon).
        self.budget = 10**9
        self.rollouts = 0
        #: Every rollout run, normalising ones included (the stage's cost).
        self.total_rollouts = 0
        #: The surrogate horizon [s] (None: the job's); see :meth:`set_widths`.
        self.horizon: float | None = None
        self._normalisers: dict[tuple, dict] = {}
        #: ``on_rollout(task, rollouts, budget, info)`` after each rollout (a progress bar).
        self.on_rollout = None
        self.task = "surrogate rollouts"

    def set_widths(self, valve_width: float, horizon: float | None = None) -> None:
        """Set the smoothing widths (and the surrogate horizon [s], None: the job's); the
        normalisers become the surrogate's own at the thesis gains over that horizon, so
        that J_sur(thesis) = sum of the weights at every width (and, as the widths shrink,
        the normalisers tend to the exact ones). They are computed once per (width,
        horizon): a later multi-start reuses them."""
        self.widths = (valve_width, 1e-7, 0.1, 0.01 * self.u_scale, self.law_width)
        self.horizon = horizon
        self.rollouts = 0
        if self.fixed_scales:
            return
        key = (self.widths, horizon)
        if key in self._normalisers:
            self.normalisers = self._normalisers[key]
            return
        self.total_rollouts += 1
        metrics = self.surrogate.evaluate(self._z_thesis, self.widths, horizon)
        # The nominal plant's rollouts come first: they normalise, as in the exact objective.
        self.normalisers = {s: {k: getattr(m, k) for k in ("iae_position_m_s",
                                                           "switches_per_second",
                                                           "control_effort")}
                            for s, m in zip(self.weights, metrics)}
        self._normalisers[key] = self.normalisers

    def _aggregate(self, per_plant: list[tuple[float, np.ndarray]]) -> tuple[float, np.ndarray]:
        """J_sur and its gradient over the plants, as the exact objective aggregates them."""
        job = self.exact.job
        weights = risk_weights([c for c, _ in per_plant], job.risk, job.alpha)
        cost = float(sum(wt * c for wt, (c, _) in zip(weights, per_plant)))
        grad = sum(wt * g for wt, (_, g) in zip(weights, per_plant))
        return cost, np.asarray(grad, dtype=float)

    def value_and_gradient(self, z: np.ndarray) -> tuple[float, np.ndarray]:
        """J_sur(z) and dJ_sur/dz at the current widths.

        Where the surrogate diverges, or once the stage's rollout budget is spent, the cost is
        :data:`DIVERGED_COST` (the line search then rejects the step, and IPOPT stops at its
        last accepted iterate): a deterministic bound on the stage's run time.
        """
        key = (tuple(np.round(z, 15)), self.widths, self.horizon)
        if key in self._cache:
            return self._cache[key]
        if self.rollouts >= self.budget:
            return DIVERGED_COST, np.zeros(len(z))
        self.rollouts += 1
        self.total_rollouts += 1
        job, norm = self.exact.job, self.normalisers
        w = job.weights
        try:
            metrics = self.surrogate.evaluate(z, self.widths, self.horizon)
        except FloatingPointError:
            # A diverged surrogate (state or sensitivities) at a trial point: a large finite
            # cost makes IPOPT's line search reject the step instead of aborting on NaN.
            out = (DIVERGED_COST, np.zeros(len(z)))
            self._cache[key] = out
            return out
        total = sum(self.weights.values())
        n_sc = len(self.weights)
        per_plant = []
        for p in range(len(self.plants)):
            cost, grad = 0.0, np.zeros(len(z))
            for sc, m in zip(self.weights, metrics[p * n_sc:(p + 1) * n_sc]):
                ws = self.weights[sc] / total
                for weight, key_m in ((w.tracking, "iae_position_m_s"),
                                      (w.switching, "switches_per_second"),
                                      (w.effort, "control_effort")):
                    if weight:
                        cost += ws * weight * getattr(m, key_m) / norm[sc][key_m]
                        grad += ws * weight * m.gradient[key_m] / norm[sc][key_m]
            per_plant.append((cost, grad))
        cost, grad = self._aggregate(per_plant)
        self._cache[key] = (cost, grad)
        if self.on_rollout is not None:
            self.on_rollout(self.task, self.rollouts, self.budget, f"surrogate J {cost:.4f}")
        return cost, grad


def screening_points(lower: np.ndarray, upper: np.ndarray, n: int, seed: int) -> np.ndarray:
    """``n`` points of a scrambled Sobol sequence (seeded) in the log box [lower, upper].

    The first n points of a 2^m sequence, so that any n is allowed (scipy warns on a
    non-power-of-2 ``random(n)``) and a larger n extends a smaller one.
    """
    from scipy.stats import qmc

    m = max(0, int(np.ceil(np.log2(max(n, 1)))))
    unit = qmc.Sobol(len(lower), scramble=True, seed=seed).random_base2(m)[:n]
    return lower + unit * (upper - lower)


def _per_stage(value, n: int) -> list:
    """A scalar option repeated per stage, or its per-stage list as is."""
    return list(value) if isinstance(value, list | tuple) else [value] * n


def _continuation(exact, sur: SurrogateObjective, z: np.ndarray, lo: np.ndarray,
                  hi: np.ndarray, relative_widths, max_iter, start_index: int,
                  progress, horizons=None, budgets=None, warm_start: bool = False,
                  stop_without_gain: bool = False, best_cost: float = np.inf,
                  on_exact=None, restart_from_best: bool = False) -> list[Stage]:
    """The continuation stages from decision vector ``z``: one IPOPT solve per width.

    ``max_iter``, ``horizons`` (surrogate horizon [s] per stage, None: the job's) and
    ``budgets`` (rollouts per stage) are scalars or per-stage lists. ``warm_start``: a
    stage after the first starts IPOPT from the previous stage's bound multipliers with a
    small barrier parameter, instead of a cold interior-point start. ``stop_without_gain``:
    the continuation ends after a stage whose exact J does not improve on ``best_cost`` (the
    best exact J so far), since the narrower, costlier stages start from the same point.
    ``restart_from_best``: a stage after one that did not improve the exact J starts from
    the best point of this continuation by exact J (its start included), not from the
    failed stage's solution (a short-horizon stage can lead away). ``on_exact()`` is
    called after each stage's exact evaluation.
    """
    n = len(relative_widths)
    iters, horizons = _per_stage(max_iter, n), _per_stage(horizons, n)
    budgets = _per_stage(budgets if budgets is not None else [3 * m for m in iters], n)
    stages: list[Stage] = []
    lam_x = None
    best_z, own_best = z, exact.evaluate(exact.gains_from_log(z)).cost  # a cache hit
    for k, rel in enumerate(relative_widths):
        t0 = time.perf_counter()
        if restart_from_best and stages and not stages[-1].exact_cost <= own_best:
            z, lam_x = best_z, None
        r0 = sur.total_rollouts
        sur.budget = budgets[k]
        try:
            sur.set_widths(rel * sur.u_scale, horizons[k])
        except FloatingPointError as exc:
            # No normaliser at this width: the stage is skipped and recorded as such.
            ev = exact.evaluate(exact.gains_from_log(z))
            stages.append(Stage(rel * sur.u_scale, float("nan"), ev.cost, ev.gains,
                                f"skipped: surrogate diverged at the reference gains ({exc})", 0,
                                time.perf_counter() - t0, start_index, horizons[k],
                                sur.total_rollouts - r0))
            if on_exact is not None:
                on_exact()
            if progress is not None:  # said in the log, not only in result.json
                progress(start_index, k, stages[-1].valve_width, float("nan"), ev.cost)
            continue
        sur.task = (f"start {start_index + 1} stage {k + 1}/{n} "
                    f"(valve width {sur.widths[0]:.3g} kg/s) rollouts")
        cb = _Cost(f"surrogate_cost_{start_index}_{k}", sur.value_and_gradient, len(z))
        x = ca.MX.sym("z", len(z))
        ipopt = {
            "ipopt.hessian_approximation": "limited-memory", "ipopt.max_iter": iters[k],
            # J is O(1) and gains matter to a few per cent: a loose tolerance saves surrogate
            # rollouts (seconds each at the full horizon).
            "ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-4,
            "ipopt.sb": "yes",
        }
        args = {"x0": z, "lbx": lo, "ubx": hi}
        if warm_start and lam_x is not None:
            # The previous stage's solution is near-optimal for this one: start on its
            # multipliers with a small barrier, not from mu = 0.1 pushing z off the bounds.
            ipopt.update({"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-4,
                          "ipopt.warm_start_bound_push": 1e-6,
                          "ipopt.warm_start_mult_bound_push": 1e-6})
            args["lam_x0"] = lam_x
        solver = ca.nlpsol(f"tune_{start_index}_{k}", "ipopt", {"x": x, "f": cb(x)}, ipopt)
        sol = solver(**args)
        stats = solver.stats()
        z_new = np.asarray(sol["x"]).ravel()
        if np.all(np.isfinite(z_new)):
            z = z_new
            lam = np.asarray(sol["lam_x"]).ravel()
            lam_x = lam if np.all(np.isfinite(lam)) else None
        ev = exact.evaluate(exact.gains_from_log(z))
        if on_exact is not None:
            on_exact()
        status = stats["return_status"]
        if sur.rollouts >= sur.budget:
            status = f"rollout budget ({sur.budget}) spent; {status}"
        stage = Stage(valve_width=sur.widths[0], surrogate_cost=float(sol["f"]),
                      exact_cost=ev.cost, gains=ev.gains, status=status,
                      iterations=int(stats["iter_count"]),
                      wall_time_s=time.perf_counter() - t0, start=start_index,
                      horizon=horizons[k], rollouts=sur.total_rollouts - r0)
        stages.append(stage)
        if progress is not None:
            progress(start_index, k, stage.valve_width, stage.surrogate_cost, stage.exact_cost)
        if ev.cost < own_best:
            best_z, own_best = z, ev.cost
        if stop_without_gain and k + 1 < n and not ev.cost < best_cost:
            break
        best_cost = min(best_cost, ev.cost)
    return stages


def tune_gradient(exact, relative_widths=DEFAULT_RELATIVE_WIDTHS, max_iter=30,
                  progress=None, rollouts_per_stage=None,
                  screening: int = 0, starts: int = 1, on_rollout=None, horizons=None,
                  warm_start: bool = False, stop_without_gain: bool = False,
                  restart_from_best: bool = False) -> GradientResult:
    """Continuation of IPOPT (L-BFGS) solves on the surrogate; best by exact J.

    Parameters
    ----------
    exact : :class:`~pneumodel.tuning.objective.ExactObjective` of the job.
    relative_widths : valve-smoothing widths per stage, relative to the thesis mean |u|.
    max_iter : IPOPT iterations per stage (an integer, or one per stage).
    rollouts_per_stage : surrogate rollouts per stage (default 3 x max_iter; an integer, or
        one per stage): line searches can otherwise take many trial points in a rugged stage.
    horizons : surrogate horizon [s] per stage (None or a list with None entries: the job's
        horizon). A shorter early stage costs proportionally less; every stage is still
        judged on the exact J over the job's horizon.
    warm_start : start each stage after the first from the previous stage's multipliers.
    stop_without_gain : end a continuation after a stage that does not improve the best
        exact J so far.
    restart_from_best : a stage after one that did not improve the exact J starts from the
        continuation's best point by exact J.
    screening : exact evaluations of a seeded Sobol design in the log box before the
        continuation (0: none). The job's start point and these are ranked by exact J.
    starts : continuations run from the ``starts`` best of the ranked points (multi-start).
    progress : called as ``progress(start, stage, width, surrogate_cost, exact_cost)``.
    on_rollout : called as ``on_rollout(task, rollouts, budget, info)`` after each surrogate
        rollout (the stage's IPOPT function evaluations).

    Returns
    -------
    The best point by exact J among the start point, the screened points and every stage's
    solution; ``source`` says which.
    """
    start = time.perf_counter()
    job = exact.job
    sur = SurrogateObjective(exact)
    sur.on_rollout = on_rollout
    n_before = len(exact.evaluations)

    def record() -> None:
        best_so_far = min([result.exact_cost, *[e.cost for e in exact.evaluations[n_before:]]])
        result.history.append((len(exact.evaluations) - n_before, best_so_far,
                               time.perf_counter() - start))
    lo, hi = exact.log_lower, exact.log_upper
    candidates = [np.array(exact.z_start, dtype=float)]
    if screening > 0:
        candidates += list(screening_points(lo, hi, screening, job.seed))
    evaluations = exact.evaluate_many([exact.gains_from_log(z) for z in candidates])
    screened = [(ev.cost, i) for i, ev in enumerate(evaluations)]
    # Stable ranking (ties by design index) so that the run is deterministic.
    ranked = [i for cost, i in sorted(screened) if np.isfinite(cost)] or [0]
    best = evaluations[ranked[0]]
    result = GradientResult(gains=best.gains, exact_cost=best.cost,
                            source="start point" if ranked[0] == 0 else
                            f"screening point {ranked[0]}")
    result.start, result.screening = evaluations[0], evaluations[1:]
    result.screening_wall_time_s = time.perf_counter() - start
    record()
    for j, i in enumerate(ranked[:max(starts, 1)]):
        result.start_points.append(i)
        stages = _continuation(exact, sur, candidates[i], lo, hi, relative_widths, max_iter,
                               j, progress, horizons=horizons, budgets=rollouts_per_stage,
                               warm_start=warm_start, stop_without_gain=stop_without_gain,
                               best_cost=result.exact_cost, on_exact=record,
                               restart_from_best=restart_from_best)
        for k, stage in enumerate(stages):
            if stage.exact_cost < result.exact_cost:
                result.gains, result.exact_cost = stage.gains, stage.exact_cost
                result.source = f"start {j}, stage {k}"
        result.stages += stages
    result.rollouts = sur.total_rollouts
    result.exact_evaluations = len(exact.evaluations) - n_before
    result.wall_time_s = time.perf_counter() - start
    return result
