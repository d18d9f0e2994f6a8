"""The command line: outputs of `simulate` and `derive`, reproducibility, bad input, failures."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import pytest

from pneumodel.cli import main

REQUIRED_METRICS = {
    "controller", "scenario", "gains", "parameters", "sample_time_s", "sse_position_m",
    "iae_position_m_s", "valve_excitations", "switches_per_second", "control_effort",
    "rms_pressure_error_pa", "wall_time_s", "model_hash", "versions",
}
REQUIRED_COLUMNS = ["t", "x", "x_d", "v", "p1", "p2", "p1_d", "p2_d", "f_l", "u1", "u2",
                    "k1", "k2", "k3", "k4"]


@pytest.fixture(scope="module")
def contact_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "adrc-contact"
    args = ["simulate", "--controller", "adrc", "--scenario", "contact", "--out", str(out)]
    assert main(args) == 0
    return out


@pytest.mark.slow
def test_simulate_writes_contract_files(contact_run, capsys):
    doc = json.loads((contact_run / "metrics.json").read_text())
    assert REQUIRED_METRICS <= set(doc)
    assert doc["controller"] == "adrc" and doc["scenario"] == "contact"
    assert len(doc["valve_excitations"]) == 4
    assert all(isinstance(v, int) for v in doc["valve_excitations"])
    assert doc["switches_per_second"] == pytest.approx(sum(doc["valve_excitations"]) / 0.6)
    assert doc["sample_time_s"] == 1e-6 and len(doc["rms_pressure_error_pa"]) == 2
    assert len(doc["model_hash"]) == 64 and doc["versions"]["casadi"]
    with open(contact_run / "trajectory.csv") as fh:
        rows = list(csv.reader(fh))
    assert rows[0][: len(REQUIRED_COLUMNS)] == REQUIRED_COLUMNS
    assert 10_000 < len(rows) - 1 <= 20_001
    assert float(rows[-1][0]) == pytest.approx(0.6, abs=1e-4)
    png = (contact_run / "figure.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 50_000


@pytest.mark.slow
def test_simulate_is_reproducible(contact_run, tmp_path):
    again = tmp_path / "again"
    args = ["simulate", "--controller", "adrc", "--scenario", "contact", "--out", str(again)]
    assert main(args) == 0
    first = json.loads((contact_run / "metrics.json").read_text())
    second = json.loads((again / "metrics.json").read_text())
    first.pop("wall_time_s"), second.pop("wall_time_s")
    assert first == second
    assert (contact_run / "trajectory.csv").read_bytes() == (again / "trajectory.csv").read_bytes()


def test_gain_and_param_overrides_reach_the_run(tmp_path):
    out = tmp_path / "o"
    code = main(["simulate", "--controller", "eso-smc", "--scenario", "free", "--out", str(out),
                 "--gain", "p_esmc=2e5", "--gain", "valve_threshold=0.01",
                 "--param", "beta=60", "--sample-time", "2e-6", "--substeps", "4"])
    assert code == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["gains"]["p_esmc"] == 2e5 and doc["gains"]["valve_threshold"] == 0.01
    assert doc["parameters"]["beta"] == 60 and doc["sample_time_s"] == 2e-6
    assert doc["settings"]["samples"] == 300_000


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--controller", "pd", "--scenario", "free"], "controller: 'pd' is unknown; allowed: "),
        (["--controller", "adrc", "--scenario", "moon"], "scenario: 'moon' is unknown"),
        (["--controller", "adrc", "--scenario", "free", "--gain", "phi=1"],
         "--gain phi: not a gain of adrc"),
        (["--controller", "smc", "--scenario", "free", "--gain", "eta=-1"],
         "smc.eta = -1: allowed range (0, inf) Pa/s"),
        (["--controller", "smc", "--scenario", "free", "--param", "p_supply=1e5"],
         "p_supply = 100000: allowed range (p_atm = 101352, inf) Pa"),
        (["--controller", "smc", "--scenario", "free", "--param", "d_rod=0.02"], "d_rod = 0.02"),
        (["--controller", "smc", "--scenario", "contact", "--param", "x_obj=0.3"],
         "x_obj = 0.3: allowed range (0, stroke = 0.15) m"),
        (["--controller", "smc", "--scenario", "free", "--param", "stroke=0.09"],
         "reference.positions[0] = 0.1: allowed range [0, stroke = 0.09] m"),
        (["--controller", "smc", "--scenario", "free", "--sample-time", "-1e-6"],
         "sample_time = -1e-06: allowed range (0, 0.01] s"),
        (["--controller", "adrc", "--scenario", "free", "--gain", "b_hat=b_max"],
         "adrc.b_hat: 'b_max' is not a number or one of b_min"),
        (["--controller", "adrc", "--scenario", "free", "--driver", "pwm9"],
         "driver: 'pwm9' is unknown"),
        (["--controller", "smc", "--scenario", "free", "--param", "mass=nan"], "mass = nan"),
        (["--controller", "smc", "--scenario", "free", "--param", "mass=abc"],
         "--param mass: 'abc' is not a number"),
        (["--controller", "smc", "--scenario", "free", "--param", "mass"], "expected NAME=VALUE"),
        (["--controller", "smc", "--scenario", "free", "--sample-time", "0"], "sample_time = 0"),
        (["--controller", "smc", "--scenario", "free", "--refine", "0"], "refine = 0"),
    ],
)
def test_bad_input_one_line_exit_2_no_files(tmp_path, capsys, args, fragment):
    out = tmp_path / "never"
    code = main(["simulate", *args, "--out", str(out)])
    assert code == 2
    err = capsys.readouterr().err
    assert fragment in err
    assert err.count("\n") == 1
    assert not out.exists()


def test_malformed_preset_exit_2(tmp_path, capsys):
    preset = tmp_path / "p.toml"
    preset.write_text("[plant]\nmass = = 1\n")
    out = tmp_path / "never"
    assert main(["simulate", "--controller", "adrc", "--scenario", "free", "--preset",
                 str(preset), "--out", str(out)]) == 2
    assert "malformed TOML" in capsys.readouterr().err and not out.exists()


def test_diverging_run_reports_time_and_state_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "never"
    # At T_s = 100 us two RK4 steps cannot follow the 80 mm orifice: the pressure goes negative.
    # An explicit step far beyond the stability bound is allowed, with a note saying so.
    assert main(["simulate", "--controller", "adrc", "--scenario", "free", "--sample-time",
                 "1e-4", "--substeps", "2", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "simulation failed at t = " in err and "p1=" in err and "x=" in err
    assert "above the stability bound 2.9e-09 s" in err
    assert not out.exists()


def test_python_m_entry_point():
    proc = subprocess.run([sys.executable, "-m", "pneumodel", "--version"],
                          capture_output=True, text=True, check=True)
    assert proc.stdout.startswith("pneumodel ") and "casadi" in proc.stdout


def test_committed_record_is_current_and_derive_leaves_it_unchanged(tmp_path, capsys):
    import shutil
    from pathlib import Path

    source = Path(__file__).resolve().parents[1] / "derivations"
    work = tmp_path / "derivations"
    shutil.copytree(source, work)
    before = (work / "RECORD.md").read_bytes()
    assert main(["derive", "--derivations-dir", str(work), "--no-build"]) == 0
    assert "record" in capsys.readouterr().out
    assert (work / "RECORD.md").read_bytes() == before  # committed record matches the scripts


def test_derive_builds_and_then_reuses_the_compiled_loops(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("PNEUMODEL_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.chdir(tmp_path)
    from pneumodel.components import controllers

    n = len(controllers())
    assert main(["derive"]) == 0
    captured = capsys.readouterr()
    first = captured.out
    assert captured.err.count("pneumodel: compiling pneumodel_") == n  # said before gcc runs
    assert main(["derive"]) == 0
    second = capsys.readouterr().out
    assert first.count(" compiled ") == n and second.count("from cache") == n


@pytest.mark.slow
def test_eso_input_and_impedance_form_options(tmp_path):
    docs = {}
    for name, extra in (("base", []), ("delivered", ["--eso-input", "delivered"]),
                        ("passive", ["--impedance-form", "passive"])):
        out = tmp_path / name
        assert main(["simulate", "--controller", "adrc", "--scenario", "contact", "--out",
                     str(out), *extra]) == 0
        docs[name] = json.loads((out / "metrics.json").read_text())
    assert docs["delivered"]["settings"]["eso_input"] == "delivered"
    assert docs["passive"]["settings"]["impedance_form"] == "passive"
    hashes = {d["model_hash"] for d in docs.values()}
    assert len(hashes) == 3
    # Feeding the ESO the delivered flow changes the switching; at this stiff wall both
    # impedance forms saturate (P1 = P_s, P2 = P_atm) and hold the piston at x_obj alike.
    assert docs["delivered"]["valve_excitations"] != docs["base"]["valve_excitations"]
    assert docs["passive"]["max_wall_force_n"] == pytest.approx(docs["base"]["max_wall_force_n"],
                                                                rel=0.05)


def test_simulate_help_lists_every_controllers_gains_and_the_parameters(capsys):
    from pneumodel.components import controllers

    with pytest.raises(SystemExit) as exit_:
        main(["simulate", "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    for name, c in controllers().items():
        assert f"  {name}: " + ", ".join(f"{p.name} [{p.unit}]" for p in c.parameters) in out
    assert "valve_threshold [kg/s]" in out and "a_valve [m^2]" in out
    assert "``" not in out  # no raw reStructuredText markup


def test_a_step_the_piston_already_sits_at_is_reported_as_such(tmp_path, capsys):
    scenario = tmp_path / "hold.toml"
    scenario.write_text('duration = 0.004\nx0 = 0.03\n[reference]\nkind = "steps"\n'
                        'times = [0.0, 0.002]\npositions = [0.03, 0.05]\n')
    assert main(["simulate", "--controller", "adrc", "--scenario", str(scenario), "--out",
                 str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    doc = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert doc["settling_time_s"][0] == 0.0  # x0 = x_d: inside the band from the start
    assert "already there" in out
