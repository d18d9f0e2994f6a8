"""Pulse-width modulation of each chamber's commanded flow, at sample resolution.

Rule (per chamber i, commanded flow u_i [kg/s]; both chambers share one carrier):

* the carrier period T_pwm [s] (``pwm_period``, meant to be >= T_s) holds
  N = max(1, round(T_pwm / T_s)) samples (run constant ``pwm_samples``);
* at the first sample of each period the direction and the duty are latched:
  direction = +1 (charge) if u_i > delta, -1 (exhaust) if u_i < -delta, else 0 (no pulse)
  (``pwm_threshold`` = delta [kg/s]); duty = |u_i| / u_full clamped to [0, 1]
  (``pwm_full_flow`` = u_full [kg/s], the flow of a fully open valve);
* the pulse covers the first round(duty N) samples of the period (ties round down), the valve of
  the latched direction open, both closed for the rest of the period;
* minimum pulse n_min = ceil(t_pulse_min / T_s) samples (``pwm_pulse_min`` [s], run constant
  ``pwm_min_samples``): a pulse shorter than n_min samples is dropped (no pulse), and a pulse
  whose off-gap at the end of the period would be shorter than n_min is extended to the whole
  period (full on). With n_min <= N no valve is then ever commanded open or closed for less
  than n_min samples (a full-on period joins the next pulse); with n_min > N every pulse is
  dropped.

Why: a 2/2 solenoid valve cannot throttle; PWM makes its mean flow over a carrier period about
duty x u_full, proportional to the command, and switches each valve at most twice per period
(at most 1 / T_pwm excitations per second and valve) however noisy u is. The latched duty
delays the command by up to one period, which is why T_pwm is short against the loop's time
constants but long against the valve's switching time (the minimum pulse: shorter pulses are
not delivered by a real valve). Unlike the thesis relay the valves are not held open for a
small command: |u| is delivered only on average.

Timing is at sample resolution: the driver runs once per controller sample (period T_s),
commands change only at samples, the pulse length is a whole number of samples, and T_pwm and
t_pulse_min are rounded to whole samples (N to the nearest, n_min up, with a 1e-6-sample margin
against the round-off of t / T_s).

States: ``pwm_phase`` [-] (the sample's index within the period, 0 .. N - 1, shared by the
chambers), and per chamber ``pwm_on1``, ``pwm_on2`` [-] (the latched pulse length in samples
after the minimum-pulse rule, before rounding: the pulse covers the phases k with
k + 1/2 < pwm_on) and ``pwm_dir1``, ``pwm_dir2`` [-] (the latched direction). In the smooth
flavour (tuning surrogate) the relay and the comparisons are the smoothed operations and the
phase counter is continuous: the latching and the period wrap are an approximation that tends
to the exact rule as the widths go to 0. N and n_min are whole-sample constants, so the
surrogate has no gradient with respect to T_pwm and t_pulse_min.
"""

from __future__ import annotations

import sympy as sp

from ..declare import NONNEGATIVE, POSITIVE, Bound, Constant, Driver, Parameter, State

#: Margin [samples] against the round-off of t / T_s (0.003 / 0.001 = 2.9999999999999996).
_ROUND_OFF = sp.Rational(1, 10**6)
_HALF = sp.Rational(1, 2)


def _period_samples(p, t_s):
    """N = max(1, round(T_pwm / T_s)) [samples] (ties round up)."""
    return sp.Max(1, sp.floor(p.pwm_period / t_s + _HALF))


def _min_samples(p, t_s):
    """n_min = ceil(t_pulse_min / T_s) [samples]."""
    return sp.ceiling(p.pwm_pulse_min / t_s - _ROUND_OFF)


def law(d, p, s, ops):
    """Latch direction and duty at the period start; open the valve for the first samples."""
    n, n_min, phase = p.pwm_samples, p.pwm_min_samples, s.pwm_phase
    start = d.let("pwm_start", ops.step(_HALF - phase))  # 1 at phase 0, the period start
    modes, nxt = [], {}
    for i in (1, 2):
        u = d.u[i - 1]
        direction = d.let(f"pwm_relay{i}", ops.relay(u, p.pwm_threshold))
        # |u| / u_full inside the relay's band, 0 in the dead band.
        duty = ops.clamp(direction * u / p.pwm_full_flow, 0, 1)
        raw = duty * n  # round(raw) = ceil(raw - 1/2) samples for a whole pulse
        keep = ops.step(raw - n_min + _HALF)  # round(raw) >= n_min, else the pulse is dropped
        fill = ops.step(raw - n + n_min - _HALF)  # N - round(raw) < n_min: gap filled
        latched = keep * (fill * n + (1 - fill) * raw)
        on = d.let(f"pwm_len{i}", start * latched + (1 - start) * getattr(s, f"pwm_on{i}"))
        dir_i = d.let(f"pwm_way{i}",
                      start * direction + (1 - start) * getattr(s, f"pwm_dir{i}"))
        mode = d.let(f"pwm_out{i}", dir_i * ops.step(on - phase - _HALF))
        modes.append(mode)
        nxt[f"pwm_on{i}"] = on
        nxt[f"pwm_dir{i}"] = dir_i
    # The next sample's phase: phase + 1, or 0 after the period's last sample N - 1.
    nxt["pwm_phase"] = (phase + 1) * ops.step(n - phase - 1 - _HALF)
    return (modes[0], modes[1]), nxt


COMPONENTS = (
    Driver(
        name="pwm",
        label="PWM",
        description="per chamber: pulse of duty |u| / u_full in a carrier period, latched at "
                    "its start, minimum pulse enforced",
        parameters=(
            Parameter("pwm_period", "s", "PWM carrier period T_pwm (>= T_s)",
                      Bound(0.0, 10.0, lo_open=True), default=2.0e-2),
            Parameter("pwm_full_flow", "kg/s", "flow of a fully open valve u_full "
                      "(duty = |u| / u_full)", POSITIVE,
                      default=3.6e-3, tuning=(1.0e-4, 1.0e-1)),
            Parameter("pwm_threshold", "kg/s", "dead band delta of u: |u| <= delta gives no "
                      "pulse", NONNEGATIVE, default=0.0, tuning=(1.0e-6, 1.0e-2)),
            Parameter("pwm_pulse_min", "s", "minimum pulse (and off-gap) t_pulse_min",
                      Bound(0.0, 10.0), default=2.0e-3),
        ),
        states=(
            State("pwm_phase", "-", "sample index within the carrier period", 0.0),
            State("pwm_on1", "-", "latched pulse length of chamber 1 [samples]", 0.0),
            State("pwm_on2", "-", "latched pulse length of chamber 2 [samples]", 0.0),
            State("pwm_dir1", "-", "latched direction of chamber 1 (+1, 0, -1)", 0.0),
            State("pwm_dir2", "-", "latched direction of chamber 2 (+1, 0, -1)", 0.0),
        ),
        constants=(
            Constant("pwm_samples", "samples per carrier period, max(1, round(T_pwm / T_s))",
                     _period_samples),
            Constant("pwm_min_samples", "minimum pulse in whole samples, "
                     "ceil(t_pulse_min / T_s)", _min_samples),
        ),
        law=law,
    ),
)
