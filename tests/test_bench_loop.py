"""The realistic valve bench in closed loop, through :func:`pneumodel.simulation.runner.simulate`.

Preset ``bench-fast`` with the ADRC gains that run on the bench (omega_c = 300, omega_o =
1500; the thesis gains are unstable there). Each check reads the recorded trajectory (one row
per sample, at the sample start; ``m_supply`` and ``m_effort`` after the sample) and compares it
with what the bench model says it must be, recomputed here with numpy from the preset:

* end stops with a stiff dead volume (x_inact = 0.1 mm): the chamber pressures stay between
  the port pressures while the piston rests on a stop; classical RK4 cannot do it;
* sensors: encoder counts, the pressure filter and noise reproduced sample by sample;
* valves: the openings at every sample from the recorded commands, the dead time and the
  stroke times (an exact event-based reference);
* air: the supply quadrature and the reported litres;
* backends, the thesis model hash, reproducibility.

The first bench build of each structural option (integrator, substeps) takes a few seconds;
the runs themselves take ~0.05 s.
"""

from __future__ import annotations

import bisect
import math
from fractions import Fraction

import numpy as np
import pytest

from pneumodel.parameters import load_preset
from pneumodel.simulation.inputs import bench_constants, sensor_noise, zero_force_pressures
from pneumodel.simulation.runner import SimulationFailure, simulate

PRESET = load_preset("bench-fast")
PAR, BENCH, SIM = PRESET.parameters, PRESET.bench, PRESET.simulation
TS = SIM.sample_time
GAINS = {"omega_c": 300, "omega_o": 1500}
P_ATM, P_S, STROKE = PAR.p_atm, PAR.p_supply, PAR.stroke
#: The band a chamber connected to the supply or the atmosphere stays in when the piston
#: does not move (no compression): [p_atm, p_supply], with 2 % for the integrator's error.
BAND = (0.98 * P_ATM, 1.02 * P_S)
X_INACT = 1e-4  # m: 0.1 mm dead length, ~0.03 cm^3 per chamber (stiff at a stop)


def run(scenario, **kw):
    return simulate("adrc", scenario, preset=PRESET, gains=GAINS, **kw)


@pytest.fixture(scope="module")
def steps():
    """bench-steps at the preset's settings (compiled)."""
    return run("bench-steps")


# ---------------------------------------------------------------------------------------------
# 5. End stops with the stiff dead volume
# ---------------------------------------------------------------------------------------------

_STOPS = """\
description = "into x = 0, then into x = stroke"
duration = 0.6
x0 = 0.05
sse_window = [0.5, 0.6]

[reference]
kind = "steps"
times = [0.0, 0.3]
positions = [0.0, {stroke}]
"""
# At rest on one stop from the start, held there by a rod load the cylinder cannot hold
# (1.5 x its largest force A1 (p_supply - p_atm)); the reference is the stop, so the
# controller keeps working the valves of the chamber closed by the stop (~0.03 cm^3).
_LOAD = 1.5 * math.pi / 4 * PAR.d_piston**2 * (P_S - P_ATM)
_PRESSED = """\
description = "held on a stop by a load"
duration = 0.3
x0 = {x}

[reference]
kind = "steps"
times = [0.0]
positions = [{x}]

[[loads]]
start = 0.0
force = {force:.1f}
"""


@pytest.fixture(scope="module")
def stop_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("stops")
    files = {"free": d / "stops.toml", "low": d / "pressed-low.toml",
             "high": d / "pressed-high.toml"}
    files["free"].write_text(_STOPS.format(stroke=STROKE))
    files["low"].write_text(_PRESSED.format(x=0.0, force=_LOAD))  # + pushes towards x = 0
    files["high"].write_text(_PRESSED.format(x=STROKE, force=-_LOAD))
    return files


def _resting(result):
    tr = result.trajectory
    x, v = tr["x"], tr["v"]
    return (v == 0) & ((x == 0) | (x == STROKE))


def _check_band(result):
    """The chamber pressures in the band at every sample at rest on a stop."""
    tr = result.trajectory
    rest = _resting(result)
    for name in ("p1", "p2"):
        p = tr[name][rest]
        worst = np.flatnonzero((p < BAND[0]) | (p > BAND[1]))
        assert worst.size == 0, (
            f"{name} = {p[worst[0]] / P_S:.4f} p_supply at rest on a stop (t = "
            f"{tr['t'][rest][worst[0]]:.4f} s), outside [{BAND[0] / P_ATM:.2f} p_atm, "
            f"{BAND[1] / P_S:.2f} p_supply]")


def _check_stops(result):
    """Both stops reached (at rest on each); the band at rest."""
    tr = result.trajectory
    rest = _resting(result)
    assert np.any(rest & (tr["x"] == 0)), "never at rest on the stop at x = 0"
    assert np.any(rest & (tr["x"] == STROKE)), "never at rest on the stop at x = stroke"
    _check_band(result)


def _check_held(result, x):
    """The load holds the piston on the stop at ``x`` for the whole run; the band at rest."""
    rest = _resting(result)
    assert rest.all() and np.all(result.trajectory["x"] == x)
    _check_band(result)


def _switches_on(result):
    return np.array(result.metrics["valve_excitations"])


def _check_refinement(coarse, fine):
    """Valve on-switch counts within 5 % (or 1) and max pressures within 1 %."""
    a, b = _switches_on(coarse), _switches_on(fine)
    assert np.all(np.abs(a - b) <= np.maximum(1, 0.05 * b)), (a, b)
    for name in ("p1", "p2"):
        pa, pb = coarse.trajectory[name].max(), fine.trajectory[name].max()
        assert pa == pytest.approx(pb, rel=0.01), name


PARAMS = {"x_inact": X_INACT}


@pytest.mark.xfail(strict=True, raises=SimulationFailure, reason=(
    "package bug: the end stops are only a projection after each plant step; in the RK stages "
    "the piston runs on into the dead volume, and an impact faster than ~x_inact / h (here "
    "1.8 m/s against 0.1 mm / 0.1 ms) makes a stage volume A1 (x + x_inact) negative: "
    "SimulationFailure 'non-positive chamber pressure' at t = 0.241 s (x = 0, p1 = -5.7e6 Pa)"))
def test_end_stops_default_etdrk4(stop_files):
    result = run(stop_files["free"], params=PARAMS)
    _check_stops(result)
    _check_refinement(result, run(stop_files["free"], params=PARAMS, refine=4))


@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "package bug: at rest on a stop with the load pressing into it, each plant step's stages "
    "move the piston into the dead volume (by h^2 a / 2, a few % of 0.1 mm) and compress it; "
    "the projection resets x and v but keeps that pressure, so the chamber is pumped above "
    "the supply it is open to (p1 up to 1.06 p_supply at x = 0, p2 1.05 p_supply at x = L)"))
@pytest.mark.parametrize("end", ["low", "high"])
def test_end_stop_rest_band_pressed_default_etdrk4(stop_files, end):
    result = run(stop_files[end], params=PARAMS)
    _check_held(result, 0.0 if end == "low" else STROKE)
    _check_refinement(result, run(stop_files[end], params=PARAMS, refine=4))


def test_end_stops_refined_etdrk4(stop_files):
    """With 4 x the plant steps (h = 25 us) ETDRK4 keeps the pressures in the band at rest in
    all three scenarios, and the held ones have converged (refine 4 vs 8)."""
    free = run(stop_files["free"], params=PARAMS, refine=4)
    assert free.info["substeps"] == 4 * SIM.substeps
    _check_stops(free)
    for end, x in (("low", 0.0), ("high", STROKE)):
        held = run(stop_files[end], params=PARAMS, refine=4)
        _check_held(held, x)
        _check_refinement(held, run(stop_files[end], params=PARAMS, refine=8))


@pytest.mark.parametrize("which", ["free", "low", "high"])
def test_end_stops_rk4_fails(stop_files, which):
    """The check can fail: classical RK4 at the same plant step is unstable on the stiff
    pressure rows at a stop (h |lambda| >> 2.8)."""
    try:
        result = run(stop_files[which], params=PARAMS, settings={"integrator": "rk4"})
    except SimulationFailure as exc:
        assert "pressure" in exc.reason or "non-finite" in exc.reason
        return
    assert result.info["substeps"] == SIM.substeps
    with pytest.raises(AssertionError):
        _check_band(result)


@pytest.mark.xfail(strict=True, reason=(
    "package bug (minimal form of the one above): piston held on the stop x = L by the load, "
    "V3 (supply -> 2) fully open, p2 = p_supply: the exact solution stays at p_supply, but 10 "
    "ETDRK4 plant steps of 0.1 ms (with the end-stop projection) give p2 = 1.0023 p_supply "
    "(1.0006 at 25 us): the stages compress the dead volume, the projection keeps it"))
def test_stop_projection_keeps_the_pressure_at_the_port():
    from pneumodel.codegen.bench_loop import _substep_function
    from pneumodel.simulation.inputs import parameter_vector
    from pneumodel.simulation.runner import prepare

    sc, cfg, options, _ = prepare("adrc", "bench-steps", PRESET, PARAMS, GAINS)
    layout = options.layout
    pp = parameter_vector(layout, cfg.parameters, cfg.gains["adrc"].as_dict(), cfg.simulation,
                          sc, cfg.bench)[:len(layout.plant_vector)]
    c = bench_constants(cfg.parameters, cfg.bench, TS)
    shut = [0.0, -c["rate_close"]] * 3
    open_ = [1.0, c["rate_open"]] * 3
    profile = np.array(shut + shut + open_ + shut)  # valves V1..V4: only V3 open
    step = _substep_function(SIM.integrator)
    y = np.array([STROKE, 0.0, 3.0e5, P_S, 0.0, 0.0])
    h = TS / SIM.substeps
    for k in range(SIM.substeps):
        y = np.asarray(step(y, k * h, profile, [0.0, 0.0, -_LOAD], pp, h)).ravel()
        assert y[0] == STROKE and y[1] == 0.0  # held on the stop
    assert y[3] == pytest.approx(P_S, rel=1e-6)


# ---------------------------------------------------------------------------------------------
# 6. Sensors
# ---------------------------------------------------------------------------------------------


def _quantise(value, step):
    return step * np.floor(value / step + 0.5)


def test_position_sensor_counts(steps):
    tr, q = steps.trajectory, BENCH.position_resolution
    xm = tr["x_m"]
    counts = np.round(xm / q)
    assert np.all(np.abs(xm - counts * q) <= 1e-9 * np.abs(xm))
    np.testing.assert_array_equal(xm, _quantise(tr["x"], q))
    assert np.all(np.abs(xm - tr["x"]) <= 0.5 * q * (1 + 1e-9))
    assert len(np.unique(counts)) > 300  # the piston moved over many counts


def test_sensor_filters_reproduced(steps):
    """v_m, p1_m, p2_m sample by sample from the recorded state, the seeded noise and the
    first-order filters (alpha = 1 - exp(-2 pi f T_s)), from the initial readings."""
    tr = steps.trajectory
    n = len(tr["t"])
    c = bench_constants(PAR, BENCH, TS)
    a_v, a_p = c["alpha_v"], c["alpha_p"]
    assert a_v == pytest.approx(1 - math.exp(-2 * math.pi * BENCH.velocity_filter_hz * TS))
    assert a_p == pytest.approx(1 - math.exp(-2 * math.pi * BENCH.pressure_filter_hz * TS))
    noise = sensor_noise(BENCH, n)
    q_x, q_p, sigma = BENCH.position_resolution, BENCH.pressure_resolution, BENCH.pressure_noise
    x_prev = q_x * math.floor(steps.scenario.x0 / q_x + 0.5)
    v_prev, (p1_prev, p2_prev) = 0.0, zero_force_pressures(PAR)
    want = {k: np.empty(n) for k in ("v_m", "p1_m", "p2_m")}
    for k in range(n):
        xm = q_x * math.floor(tr["x"][k] / q_x + 0.5)
        v_prev = v_prev + a_v * ((xm - x_prev) / TS - v_prev)
        x_prev = xm
        r1 = q_p * math.floor((tr["p1"][k] + sigma * noise[0, k]) / q_p + 0.5)
        r2 = q_p * math.floor((tr["p2"][k] + sigma * noise[1, k]) / q_p + 0.5)
        p1_prev += a_p * (r1 - p1_prev)
        p2_prev += a_p * (r2 - p2_prev)
        want["v_m"][k], want["p1_m"][k], want["p2_m"][k] = v_prev, p1_prev, p2_prev
    np.testing.assert_allclose(tr["p1_m"], want["p1_m"], rtol=1e-12)
    np.testing.assert_allclose(tr["p2_m"], want["p2_m"], rtol=1e-12)
    np.testing.assert_allclose(tr["v_m"], want["v_m"], rtol=1e-9, atol=1e-12)
    # The noise is there: the reading differs from the true pressure by ~sigma.
    assert np.std(tr["p1_m"] - tr["p1"]) > 0.2 * sigma


def test_pressure_sensor_without_noise_and_filter():
    result = run("bench-steps", params={"pressure_noise": 0.0, "pressure_filter_hz": 1e7})
    tr, q = result.trajectory, BENCH.pressure_resolution
    for i in (1, 2):
        p, pm = tr[f"p{i}"], tr[f"p{i}_m"]
        assert np.all(np.abs(pm - _quantise(p, q)) <= 1e-12 * p)  # alpha_p = 1 exactly
        assert np.all(np.abs(pm - p) <= 0.5 * q * (1 + 1e-9))
        assert np.all(np.abs(np.round(pm / q) * q - pm) <= 1e-9 * pm)


def test_noise_seed(steps):
    again = run("bench-steps")
    for name, values in steps.trajectory.items():
        np.testing.assert_array_equal(values, again.trajectory[name], err_msg=name)
    other = run("bench-steps", params={"noise_seed": 1})
    a, b = steps.trajectory, other.trajectory
    for name in ("x", "v", "p1", "p2", "x_m", "m_supply"):
        assert a[name][0] == b[name][0], name  # same initial state and first step
    differs = a["p1_m"] != b["p1_m"]
    assert differs[0] and differs.mean() > 0.9


# ---------------------------------------------------------------------------------------------
# 7. Valve openings
# ---------------------------------------------------------------------------------------------


def _dec(x: float) -> Fraction:
    return Fraction(repr(float(x)))


def reference_openings(commands, sample_time, bench):
    """Opening at every sample start from the commands (held over each sample): the delayed
    signal switches on at t_rise + d_on and off at t_fall + d_off, the opening moves at
    +1/t_open or -1/t_close limited to [0, 1] (exact rational arithmetic)."""
    ts, d_on, d_off = _dec(sample_time), _dec(bench.dead_time_on), _dec(bench.dead_time_off)
    rates = {1: 1 / _dec(bench.stroke_time_open), 0: -1 / _dec(bench.stroke_time_close)}
    events, prev = [], 0
    for k, c in enumerate(commands):
        if c != prev:
            events.append((k * ts + (d_on if c else d_off), k, int(c)))
        prev = c
    events.sort()
    starts, levels, a0 = [Fraction(0)], [0], [Fraction(0)]

    def advance(a, level, dt):
        return min(Fraction(1), max(Fraction(0), a + rates[level] * dt))

    for t_e, _, level in events:
        a0.append(advance(a0[-1], levels[-1], t_e - starts[-1]))
        starts.append(t_e)
        levels.append(level)
    out = np.empty(len(commands))
    for k in range(len(commands)):
        t = k * ts
        i = bisect.bisect_right(starts, t) - 1
        out[k] = float(advance(a0[i], levels[i], t - starts[i]))
    return out


def _commands(tr):
    m1, m2 = tr["mode1"], tr["mode2"]
    return [(m1 > 0.5), (m1 < -0.5), (m2 > 0.5), (m2 < -0.5)]


@pytest.mark.parametrize("scenario", ["bench-steps", "bench-contact"])
def test_valve_openings_follow_commands(steps, scenario):
    result = steps if scenario == "bench-steps" else run(scenario)
    tr = result.trajectory
    assert abs(BENCH.dead_time_on - BENCH.dead_time_off) < TS  # no pulse is shorter
    for j, cmd in enumerate(_commands(tr), start=1):
        a = tr[f"a{j}"]
        assert np.all((a >= 0) & (a <= 1)), j
        want = reference_openings(cmd.astype(int), TS, BENCH)
        err = np.abs(a - want)
        assert err.max() <= 1e-12, (j, int(np.argmax(err)), a[np.argmax(err)],
                                    want[np.argmax(err)])
        assert np.any(a == 1.0) and np.any((a > 0) & (a < 1)), j  # full and partial strokes


def test_first_opening_of_v1(steps):
    """The first V1 command: a1 is 0 at the command's sample, (T_s - d_on) / t_open one
    sample later (0.3 / 1.3 for the preset), then moves by T_s / t_open per sample."""
    tr = steps.trajectory
    on = np.flatnonzero(tr["mode1"] > 0.5)
    assert on.size
    k = int(on[0])
    d_on, t_open = BENCH.dead_time_on, BENCH.stroke_time_open
    assert d_on < TS
    assert np.all(tr["a1"][:k + 1] == 0.0)
    assert tr["a1"][k + 1] == pytest.approx((TS - d_on) / t_open, abs=1e-12)
    if TS == 1e-3 and d_on == 0.7e-3 and t_open == 1.3e-3:
        assert tr["a1"][k + 1] == pytest.approx(0.3 / 1.3, abs=1e-12)
    # While the command stays on, the opening keeps rising at T_s / t_open per sample.
    n = 1
    while tr["mode1"][k + n] > 0.5 and n < 5:
        n += 1
    for i in range(2, n + 1):
        assert tr["a1"][k + i] == pytest.approx(min(1.0, (i * TS - d_on) / t_open), abs=1e-12)


# ---------------------------------------------------------------------------------------------
# 8. Air
# ---------------------------------------------------------------------------------------------


def test_supply_air(steps):
    tr, m = steps.trajectory, steps.metrics
    ms = tr["m_supply"]  # after each sample
    assert ms[-1] == pytest.approx(m["supply_mass_kg"], rel=1e-12)
    assert m["air_normal_litres"] == pytest.approx(1000 * m["supply_mass_kg"] / 1.185,
                                                   rel=1e-12)
    assert m["supply_mass_kg"] > 0
    dm = np.diff(ms, prepend=0.0)
    p_next = {i: np.append(tr[f"p{i}"][1:], np.nan) for i in (1, 2)}
    a_next = {j: np.append(tr[f"a{j}"][1:], tr[f"a{j}"][-1]) for j in (1, 3)}
    # Back-flow into the supply only through an open supply valve from a chamber at the
    # supply pressure or above (compressed by the piston).
    for k in np.flatnonzero(dm < 0):
        ok = any((tr[f"a{j}"][k] > 0 or a_next[j][k] > 0)
                 and max(tr[f"p{i}"][k], p_next[i][k]) > 0.99 * P_S
                 for i, j in ((1, 1), (2, 3)))
        assert ok, f"supply mass decreased at sample {k} without back-flow"
    # Only V1 and V3 draw from the supply: with both shut over a sample, nothing is drawn.
    c = bench_constants(PAR, BENCH, TS)
    assert c["n_on"] == c["n_off"]  # no pulse opens and closes a valve within one sample
    shut = ((tr["a1"] == 0) & (a_next[1] == 0) & (tr["a3"] == 0) & (a_next[3] == 0))
    assert shut.sum() > 10
    assert np.all(dm[shut] == 0.0)
    # The delivered-flow effort integrates |flow| >= 0: non-decreasing, exactly.
    assert np.all(np.diff(tr["m_effort"]) >= 0)


# ---------------------------------------------------------------------------------------------
# 9-11. Backends, the thesis model, reproducibility
# ---------------------------------------------------------------------------------------------


def test_compiled_and_vm_agree(steps):
    vm = run("bench-steps", compiled=False)
    assert vm.backend == "vm" and steps.backend == "compiled"
    assert vm.model_hash == steps.model_hash
    # Same operations in the same order: they agree to round-off over the whole run (no
    # relay flipped; if one did on round-off, only the samples before it would agree).
    for name in ("x", "p1", "p2", "a1", "p1_m", "m_supply"):
        a, b = steps.trajectory[name], vm.trajectory[name]
        scale = np.max(np.abs(a))
        assert np.max(np.abs(a - b)) <= 1e-9 * scale, name
    for key, value in steps.metrics.items():
        if key != "wall_time_s":
            assert vm.metrics[key] == pytest.approx(value, rel=1e-9), key


def test_thesis_model_untouched():
    from pneumodel.codegen.functions import ModelOptions, model_fingerprint

    assert model_fingerprint(ModelOptions("adrc", substeps=2)).startswith("2107d615")


def test_reproducible_metrics(steps):
    again = run("bench-steps")
    a = {k: v for k, v in steps.metrics.items() if k != "wall_time_s"}
    b = {k: v for k, v in again.metrics.items() if k != "wall_time_s"}
    assert a == b
    assert again.model_hash == steps.model_hash
