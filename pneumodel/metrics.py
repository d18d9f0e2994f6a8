"""Performance metrics of a closed-loop run, accumulated chunk by chunk (SPEC section 7).

Integrals are sums over controller samples times T_s: u and the valve states are held over a
sample (zero-order hold), so for them the sum is exact; for x - x_d it is the rectangle rule
at the controller rate (T_s = 1 us against millisecond dynamics).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Window of the thesis's steady-state error (Figure 23) [s]; scenarios set their own.
SSE_WINDOW: tuple[float, float] = (0.45, 0.6)
#: Settling band as a fraction of the step size (thesis: 0.0184 s for the nominal impedance).
SETTLING_BAND = 0.10


def format_settling(value: float | None) -> str:
    """A settling time for tables: seconds, "never" (None) or "already there" (0: the piston
    was inside the band when the step began)."""
    if value is None:
        return "never"
    return "already there" if value == 0.0 else f"{value:.4f}"


def valve_states(mode1: np.ndarray, mode2: np.ndarray) -> np.ndarray:
    """On/off states of V1 (supply->1), V2 (1->atm), V3 (supply->2), V4 (2->atm): 4 x n bool."""
    return np.vstack([mode1 > 0.5, mode1 < -0.5, mode2 > 0.5, mode2 < -0.5])


@dataclass
class MetricsAccumulator:
    """Streams record chunks (rows as in ``RECORD_NAMES``) into the SPEC metrics.

    Parameters
    ----------
    sample_time : s. duration : s. x0 : initial position [m].
    reference_steps : (start time [s], x_d [m]) of each reference step.
    error_window : (t0, t1) [s], window of the mean position error (thesis: 0.45-0.6 s).
    record_names : names of the record rows (``Layout.record_names``).
    """

    sample_time: float
    duration: float
    x0: float
    reference_steps: tuple[tuple[float, float], ...]
    error_window: tuple[float, float] = SSE_WINDOW
    record_names: tuple[str, ...] = ("x", "v", "p1", "p2", "x_d", "p1_d", "p2_d", "f_l", "u1",
                                     "u2", "mode1", "mode2")
    _iae: float = 0.0
    _effort: float = 0.0
    _sq_err: np.ndarray = field(default_factory=lambda: np.zeros(2))
    _n: int = 0
    _sse_sum: float = 0.0
    _sse_n: int = 0
    _excitations: np.ndarray = field(default_factory=lambda: np.zeros(4, dtype=np.int64))
    _last_valves: np.ndarray = field(default_factory=lambda: np.zeros(4, dtype=bool))
    _last_outside: list = field(default_factory=list)
    _ever_inside: list = field(default_factory=list)
    _max_wall_force: float = 0.0
    _delivered: float = 0.0
    _max_p_err: np.ndarray = field(default_factory=lambda: np.zeros(2))

    def __post_init__(self) -> None:
        self._idx = {n: i for i, n in enumerate(self.record_names)}
        n = len(self.reference_steps)
        self._last_outside = [None] * n
        self._ever_inside = [False] * n

    def update(self, k0: int, records: np.ndarray,
               delivered: np.ndarray | None = None) -> None:
        """Add samples k0 .. k0 + records.shape[1] - 1; ``delivered`` (2 x n, kg/s) is the
        valve flow into each chamber at the sample's measured pressure."""
        ts = self.sample_time
        n = records.shape[1]
        t = (k0 + np.arange(n)) * ts
        x, xd = records[self._idx["x"]], records[self._idx["x_d"]]
        err = x - xd
        self._iae += float(np.sum(np.abs(err))) * ts
        u_abs = np.abs(records[self._idx["u1"]]) + np.abs(records[self._idx["u2"]])
        self._effort += float(np.sum(u_abs)) * ts
        e1 = records[self._idx["p1"]] - records[self._idx["p1_d"]]
        e2 = records[self._idx["p2"]] - records[self._idx["p2_d"]]
        self._sq_err += [float(np.sum(e1**2)), float(np.sum(e2**2))]
        self._max_p_err = np.maximum(self._max_p_err, [np.max(np.abs(e1), initial=0.0),
                                                       np.max(np.abs(e2), initial=0.0)])
        self._n += n
        # Half a sample of tolerance at the edges: k * T_s may round just below 0.45 or 0.2.
        half = ts / 2
        win = (t >= self.error_window[0] - half) & (t < self.error_window[1] - half)
        self._sse_sum += float(np.sum(err[win]))
        self._sse_n += int(np.count_nonzero(win))

        valves = valve_states(records[self._idx["mode1"]], records[self._idx["mode2"]])
        previous = np.hstack([self._last_valves[:, None], valves[:, :-1]])
        self._excitations += np.count_nonzero(valves & ~previous, axis=1)
        self._last_valves = valves[:, -1].copy()

        if delivered is not None:
            self._delivered += float(np.sum(np.abs(delivered))) * ts
        f_l = records[self._idx["f_l"]]
        self._max_wall_force = max(self._max_wall_force, float(np.max(f_l, initial=0.0)))

        starts = [s for s, _ in self.reference_steps] + [np.inf]
        previous_target = self.x0
        for j, (start, target) in enumerate(self.reference_steps):
            band = SETTLING_BAND * abs(target - previous_target)
            previous_target = target
            if band == 0.0:  # no step: the piston is where it is asked to be from the start
                continue
            sel = (t >= start - half) & (t < starts[j + 1] - half)
            if not np.any(sel):
                continue
            outside = np.abs(x[sel] - target) > band
            if np.any(outside):
                self._last_outside[j] = float(t[sel][np.nonzero(outside)[0][-1]])
            if not np.all(outside):
                self._ever_inside[j] = True

    def settling_times(self) -> list[float | None]:
        """Per step: time after the step start at which x enters the +-10 % band for good."""
        out: list[float | None] = []
        ends = [s for s, _ in self.reference_steps[1:]] + [self.duration]
        for j, (start, _) in enumerate(self.reference_steps):
            last = self._last_outside[j]
            if last is None:
                out.append(0.0)
            elif last + self.sample_time >= ends[j] - 0.5 * self.sample_time:
                out.append(None)  # still outside at the end of the step
            else:
                out.append(last + self.sample_time - start)
        return out

    def result(self) -> dict:
        """The metrics as a JSON-ready dict (SI units)."""
        exc = [int(e) for e in self._excitations]
        return {
            "sse_position_m": self._sse_sum / self._sse_n if self._sse_n else None,
            "iae_position_m_s": self._iae,
            "valve_excitations": exc,
            "chamber1_excitations": exc[0] + exc[1],
            "switches_per_second": sum(exc) / self.duration,
            "control_effort": self._effort,
            "delivered_effort_kg": self._delivered,
            "rms_pressure_error_pa": [float(np.sqrt(v / self._n)) for v in self._sq_err],
            "max_pressure_error_pa": [float(v) for v in self._max_p_err],
            "settling_time_s": self.settling_times(),
            "max_wall_force_n": self._max_wall_force,
        }


def target_settling_time(m: float, b: float, k: float, band: float = SETTLING_BAND) -> float:
    """Settling time [s] of the unit step response of m e'' + b e' + k e = 0 into +-band.

    This is the closed loop with perfect pressure tracking (the target impedance): thesis
    0.0184 s for (0.1 kg, 500 N s/m, 6.25e4 N/m) and 0.0409 s for the varied parameters. The
    step response y(t) = 1 - e(t) is evaluated in closed form on a fine grid; the last exit
    from the band is refined by bisection.
    """
    wn = np.sqrt(k / m)
    zeta = b / (2 * np.sqrt(k * m))

    def err(t):
        t = np.asarray(t, dtype=float)
        if np.isclose(zeta, 1.0):
            return (1 + wn * t) * np.exp(-wn * t)
        if zeta > 1:
            s1 = -wn * (zeta - np.sqrt(zeta**2 - 1))
            s2 = -wn * (zeta + np.sqrt(zeta**2 - 1))
            return (s2 * np.exp(s1 * t) - s1 * np.exp(s2 * t)) / (s2 - s1)
        wd = wn * np.sqrt(1 - zeta**2)
        return np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta * wn / wd * np.sin(wd * t))

    horizon = 20.0 / (zeta * wn) if zeta < 1 else 20.0 * b / k + 20.0 / wn
    t = np.linspace(0.0, horizon, 200_001)
    outside = np.abs(err(t)) > band
    last = int(np.flatnonzero(outside)[-1])
    lo, hi = t[last], t[last + 1]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if abs(err(mid)) > band else (lo, mid)
    return float(hi)
