"""The thesis preset loads, validates, and gives the derived numbers listed in SPEC section 2."""

from __future__ import annotations

import math

import pytest

from pneumodel.parameters import InputError, load_preset
from pneumodel.simulation.inputs import derived_constants, parameter_vector, zero_force_pressures
from pneumodel.simulation.scenarios import SCENARIOS
from pneumodel.symbolic import symbols as S

PRESET = load_preset()


def test_derived_numbers_match_spec():
    d = derived_constants(PRESET.parameters)
    assert d["A1"] == pytest.approx(3.1416e-4, rel=1e-4)
    assert d["A2"] == pytest.approx(2.6389e-4, rel=1e-4)
    assert d["kRT"] == pytest.approx(118_129.2, rel=1e-6)
    assert d["b_min1"] == pytest.approx(2.507e9, rel=1e-3)
    assert d["b_min2"] == pytest.approx(2.984e9, rel=1e-3)
    assert d["C1"] == pytest.approx(0.040418, rel=1e-4)
    assert d["C2"] == pytest.approx(0.156174, rel=1e-5)
    assert d["P_cr"] == pytest.approx(0.52828, rel=1e-5)
    p = PRESET.parameters
    choked = p.c_f * p.a_valve * d["C1"] * p.p_supply / math.sqrt(p.temperature)
    assert choked == pytest.approx(2.235, rel=1e-3)
    f_max = p.p_supply * d["A1"] - p.p_atm * (d["A2"] + d["Ap"])
    f_min = p.p_atm * d["A1"] - p.p_supply * d["A2"] - p.p_atm * d["Ap"]
    assert f_max == pytest.approx(206.4, abs=0.1) and f_min == pytest.approx(-173.4, abs=0.1)


def test_zero_force_desired_pressures():
    p1d, p2d = zero_force_pressures(PRESET.parameters)
    assert p1d == pytest.approx(355_050, abs=1) and p2d == pytest.approx(403_373, abs=1)


def test_thesis_gains():
    assert PRESET.gains["adrc"]["omega_o"] == 5 * PRESET.gains["adrc"]["omega_c"] == 2.5e5
    assert PRESET.gains["adrc"]["b_hat"] == "b_min"
    assert PRESET.gains["smc"].as_dict() == {"eta": 1e12, "phi": 7e6, "valve_threshold": 0.0}
    assert PRESET.gains["eso-smc"]["omega_o"] == 1.5e3
    assert PRESET.simulation.sample_time == 1e-6


def test_parameter_vector_layout_and_b_min_per_chamber():
    vec = parameter_vector(PRESET.parameters, PRESET.gains["adrc"], PRESET.simulation,
                           SCENARIOS["contact"])
    assert vec.shape == (len(S.PARAMETER_VECTOR),)
    idx = {s.name: i for i, s in enumerate(S.PARAMETER_VECTOR)}
    d = derived_constants(PRESET.parameters)
    assert vec[idx["b_hat1"]] == d["b_min1"] and vec[idx["b_hat2"]] == d["b_min2"]
    assert vec[idx["wall_on"]] == 1.0
    assert math.isnan(vec[idx["eta"]])  # not an ADRC gain: NaN so any use would show


@pytest.mark.parametrize(
    ("params", "gains", "fragment"),
    [
        ({"mass": -1.0}, {}, "mass = -1: allowed range (0, inf) kg"),
        ({"mass": float("inf")}, {}, "mass = inf"),
        ({"p_supply": 9e4}, {}, "p_supply = 90000: allowed range (p_atm = 101352, inf) Pa"),
        ({"d_rod": 0.02}, {}, "d_rod = 0.02: allowed range [0, d_piston = 0.02) m"),
        ({"x_obj": 0.15}, {}, "x_obj = 0.15: allowed range (0, stroke = 0.15) m"),
        ({"c_f": 1.5}, {}, "c_f = 1.5: allowed range (0, 1]"),
        ({"k_gas": 1.0}, {}, "k_gas = 1: allowed range (1, inf)"),
        ({"nope": 1.0}, {}, "--param nope: unknown parameter"),
        ({}, {"eta": 1.0}, "--gain eta: not a gain of adrc (it belongs to smc, eso-smc)"),
        ({}, {"omega_c": 0.0}, "adrc.omega_c = 0: allowed range (0, inf) rad/s"),
        ({}, {"valve_threshold": -1.0}, "adrc.valve_threshold = -1: allowed range [0, inf) kg/s"),
    ],
)
def test_bad_values_name_field_and_range(params, gains, fragment):
    with pytest.raises(InputError) as err:
        PRESET.with_overrides("adrc", params, gains)
    assert fragment in str(err.value)
    assert "\n" not in str(err.value)


def test_bad_settings_and_controller():
    with pytest.raises(InputError, match=r"sample_time = 0: allowed range \(0, 0.01\] s"):
        PRESET.with_overrides("smc", simulation={"sample_time": 0.0})
    with pytest.raises(InputError, match="substeps = 2.5: must be an integer"):
        PRESET.with_overrides("smc", simulation={"substeps": 2.5})
    with pytest.raises(InputError, match="controller: 'pid' is unknown"):
        PRESET.with_overrides("pid")


def test_malformed_and_incomplete_presets(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant\nmass = 1\n")
    with pytest.raises(InputError, match="malformed TOML"):
        load_preset(bad)
    partial = tmp_path / "partial.toml"
    partial.write_text("[plant]\nmass = 0.1\n[impedance]\n[gains]\n")
    with pytest.raises(InputError, match="parameters: missing"):
        load_preset(partial)
    with pytest.raises(InputError, match="cannot read"):
        load_preset(tmp_path / "missing.toml")
