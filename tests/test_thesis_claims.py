"""The qualitative claims of thesis chapter IV, on full 0.6 s runs at T_s = 1 us (SPEC 5).

Tolerances are physical: 0.1 mm for "settles on the step" (the valve quantum at 1 us makes
pressures chatter by tens of kPa), 0.2 mm for "held at the wall" (the wall spring deflects by
F/k_obj = 206 N / 2.5e6 N/m = 0.08 mm at full force).
"""

from __future__ import annotations

import numpy as np
import pytest

from pneumodel.metrics import target_settling_time
from pneumodel.parameters import load_preset
from pneumodel.report.labels import thesis_controllers
from pneumodel.report.thesis import leak_position_shift
from pneumodel.simulation.runner import simulate

pytestmark = pytest.mark.slow

P = load_preset().parameters


def _mean(result, key, t0, t1):
    tr = result.trajectory
    sel = (tr["t"] >= t0) & (tr["t"] < t1)
    return float(np.mean(tr[key][sel]))


@pytest.mark.parametrize("scenario", ["free", "impedance-variation", "leak"])
@pytest.mark.parametrize("controller", thesis_controllers())
def test_position_settles_on_each_step(thesis_runs, controller, scenario):
    """Over the last 10 ms of each step the piston is at rest (peak-to-peak < 10 um) within
    2 % of the step size of its target (SMC keeps a bias of up to 0.15 mm: the valve quantum
    makes its relay limit cycle asymmetric, and it has no integrating observer)."""
    r = thesis_runs[(controller, scenario)]
    tr = r.trajectory
    previous = r.scenario.x0
    for t_end, target in ((0.2, 0.10), (0.4, 0.01), (0.6, 0.03)):
        sel = (tr["t"] >= t_end - 0.01) & (tr["t"] < t_end)
        assert abs(np.mean(tr["x"][sel]) - target) < 0.02 * abs(target - previous)
        assert np.ptp(tr["x"][sel]) < 1e-5
        previous = target


def test_smc_has_the_largest_steady_state_error(thesis_runs):
    """Thesis: mean error on [0.45, 0.6) s is 4.2e-9 (ADRC), 2.5e-8 (ESO-SMC), -1.7e-7 m (SMC)."""
    sse = {c: abs(thesis_runs[(c, "free")].metrics["sse_position_m"]) for c in thesis_controllers()}
    assert sse["smc"] > 3 * max(sse["adrc"], sse["eso-smc"])


@pytest.mark.parametrize("controller", thesis_controllers())
def test_wall_holds_piston_with_full_pressures(thesis_runs, controller):
    r = thesis_runs[(controller, "contact")]
    assert abs(_mean(r, "x", 0.05, 0.2) - P.x_obj) < 2e-4
    # In contact the desired pressures saturate: chamber 1 at supply, chamber 2 at atmosphere.
    # (SMC sits 2 kPa above P_atm: its model term f_hat reacts to the piston ringing on the
    # wall, balanced by eta sat(s/phi) at |s| ~ phi |f_hat| / eta.)
    assert _mean(r, "p1", 0.1, 0.2) > 0.995 * P.p_supply
    assert _mean(r, "p2", 0.1, 0.2) < 1.03 * P.p_atm
    # The wall force equals the full actuator force P_s A1 - P_atm (A2 + A_p) = 206 N.
    assert _mean(r, "f_l", 0.1, 0.2) == pytest.approx(206.4, rel=0.01)
    assert abs(_mean(r, "x", 0.39, 0.4) - 0.01) < 0.02 * 0.07  # released, back at 0.01 m
    assert r.metrics["settling_time_s"][0] is None  # never reaches 0.1 m


def test_leak_smc_keeps_steady_error_observers_do_not(thesis_runs):
    """Mean position on [0.55, 0.6) s with the leak minus without (the leak's effect alone)."""
    shift = {c: leak_position_shift(thesis_runs[(c, "leak")], thesis_runs[(c, "free")])
             for c in thesis_controllers()}
    assert abs(shift["smc"]) > 1e-5  # thesis: about 0.01 mm
    assert abs(shift["adrc"]) < 1e-6 and abs(shift["eso-smc"]) < 1e-6


@pytest.mark.parametrize("scenario", ["free", "contact", "leak"])
def test_observer_controllers_excite_fewer_valves_than_smc(thesis_runs, scenario):
    smc = thesis_runs[("smc", scenario)].metrics["chamber1_excitations"]
    for c in ("adrc", "eso-smc"):
        assert thesis_runs[(c, scenario)].metrics["chamber1_excitations"] < smc


@pytest.mark.parametrize("controller", thesis_controllers())
def test_varied_impedance_settles_slower(thesis_runs, controller):
    free = thesis_runs[(controller, "free")].metrics["settling_time_s"]
    varied = thesis_runs[(controller, "impedance-variation")].metrics["settling_time_s"]
    for a, b in zip(free, varied):
        assert b > 1.3 * a


def test_target_impedance_settling_times_match_thesis():
    assert target_settling_time(0.1, 500.0, 6.25e4) == pytest.approx(0.0182, abs=1e-4)
    assert target_settling_time(0.02, 1120.0, 6.3125e4) == pytest.approx(0.0408, abs=1e-4)


@pytest.mark.parametrize("controller", thesis_controllers())
def test_switch_counts_converge_under_plant_refinement(thesis_runs, controller):
    base = thesis_runs[(controller, "free")].metrics
    fine = simulate(controller, "free", refine=4).metrics
    for a, b in zip(base["valve_excitations"], fine["valve_excitations"]):
        assert abs(b - a) <= 0.05 * a
    assert fine["iae_position_m_s"] == pytest.approx(base["iae_position_m_s"], rel=0.01)
    assert fine["control_effort"] == pytest.approx(base["control_effort"], rel=0.05)


@pytest.mark.slow
def test_pressure_split_sum_keeps_30_and_slows_the_retraction(thesis_runs):
    """The other reading of the saturated desired pressures: P1D + P2D = P_sum always holds,
    and the 0.1 -> 0.01 m retraction of free motion (ADRC) is about 12 % slower, the IAE about
    12 % higher (measured 1.125)."""
    from pneumodel.simulation.runner import simulate

    base = thesis_runs[("adrc", "free")]
    kept = simulate("adrc", "free", settings={"pressure_split": "sum"})
    tr = kept.trajectory
    assert np.max(np.abs(tr["p1_d"] + tr["p2_d"] - kept.preset.parameters.p_sum)) < 1e-6
    b = base.trajectory
    assert np.max(np.abs(b["p1_d"] + b["p2_d"] - base.preset.parameters.p_sum)) > 9e4  # dropped
    ratio = kept.metrics["iae_position_m_s"] / base.metrics["iae_position_m_s"]
    assert 1.08 < ratio < 1.18
    slower = kept.metrics["settling_time_s"][1] / base.metrics["settling_time_s"][1]
    assert 1.08 < slower < 1.16  # measured 0.03219 / 0.02876 = 1.119
    assert kept.model_hash != base.model_hash


@pytest.mark.slow
def test_eso_smc_at_table_ii_is_adrc_bit_for_bit(thesis_runs):
    """eta_ESMC / b_hat = 4e-15 kg/s: ESO-SMC at Table II is ADRC with omega_c = P_ESMC,
    the same omega_o and b_hat; the report states it, this checks it."""
    from pneumodel.simulation.runner import simulate

    eso = thesis_runs[("eso-smc", "free")]
    g = eso.preset.gains["eso-smc"]
    adrc = simulate("adrc", "free", gains={"omega_c": g["p_esmc"], "omega_o": g["omega_o"],
                                           "b_hat": g["b_hat"]})
    for key in ("valve_excitations", "iae_position_m_s", "sse_position_m"):
        assert adrc.metrics[key] == eso.metrics[key], key
    assert np.array_equal(adrc.trajectory["p1"], eso.trajectory["p1"])
    # u itself differs by the switching term, 4e-15 kg/s: the effort only in the 13th digit
    assert adrc.metrics["control_effort"] == pytest.approx(eso.metrics["control_effort"],
                                                           rel=1e-12)


def test_smc_stays_in_its_boundary_layer(thesis_runs):
    phi = thesis_runs[("smc", "free")].preset.gains["smc"]["phi"]
    for s in ("free", "contact", "impedance-variation", "leak"):
        assert max(thesis_runs[("smc", s)].metrics["max_pressure_error_pa"]) < 0.2 * phi
