"""`pneumodel compare`: table content equals `simulate`, --jobs invariance, gain sets, notebook."""

from __future__ import annotations

import csv
import json
import os
import runpy
from pathlib import Path

import pytest

from pneumodel.cli import main
from pneumodel.components import controllers
from pneumodel.parameters import InputError
from pneumodel.report.compare import load_gain_set, thesis_gain_set
from pneumodel.report.comparison import write_comparison
from pneumodel.simulation.runner import simulate

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[1]
SWEEP = (1e-6, 2e-6)


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    """The comparison written with 1 and with 2 worker processes."""
    out = {}
    for jobs in (1, 2):
        d = tmp_path_factory.mktemp(f"jobs{jobs}")
        out[jobs] = (d, write_comparison([thesis_gain_set()], d, jobs=jobs, sweep_times=SWEEP))
    return out


def _rows(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


def test_table_has_every_run_and_equals_simulate(reports):
    _, paths = reports[2]
    rows = _rows(paths["table"])
    assert len(rows) == 4 * len(controllers())  # every registered controller, beyond the thesis
    assert {(r["controller"], r["scenario"]) for r in rows} == {
        (c, s) for c in controllers()
        for s in ("free", "contact", "impedance-variation", "leak")}
    row = next(r for r in rows if (r["controller"], r["scenario"]) == ("eso-smc", "contact"))
    m = simulate("eso-smc", "contact").metrics
    assert float(row["iae_position_m_s"]) == m["iae_position_m_s"]
    assert float(row["sse_position_m"]) == m["sse_position_m"]
    assert [int(row[f"valve_excitations_v{j}"]) for j in range(1, 5)] == m["valve_excitations"]
    assert float(row["control_effort"]) == m["control_effort"]
    assert row["settling_time_step1_s"] == ""  # held at the wall: never reaches 0.1 m
    assert float(row["settling_time_step2_s"]) == m["settling_time_s"][1]


def test_results_do_not_depend_on_jobs(reports):
    p1, p2 = reports[1][1], reports[2][1]
    assert p1["table"].read_bytes() == p2["table"].read_bytes()
    assert p1["report"].read_text() == p2["report"].read_text()
    assert set(p1) == set(p2)


def test_report_lists_claims_thesis_numbers_and_figures(reports):
    d, paths = reports[2]
    text = paths["report"].read_text()
    for needle in ("40905", "833", "4.2e-09", "0.0184", "0.0409", "Why the thesis's switch counts"):
        assert needle in text
    verdicts = {line.split("|")[3].strip(" *") for line in text.splitlines()
                if line.startswith("| IV-")}
    assert verdicts <= {"holds", "does not hold", "not comparable"} and "holds" in verdicts
    assert "ADRC uses the least control effort" in text
    for key, path in paths.items():
        if key.startswith("fig"):
            assert path.exists() and path.stat().st_size > 10_000
            assert f"]({path.relative_to(d).as_posix()})" in text  # embedded in the report


def test_claim_verdicts_at_thesis_gains(reports):
    text = reports[2][1]["report"].read_text()
    verdict = {line.split("|")[2].strip(): line.split("|")[3].strip(" *")
               for line in text.splitlines() if line.startswith("| IV-")}
    assert verdict["Every controller drives the piston to each commanded position."] == "holds"
    assert verdict["SMC gives the smoothest chamber pressure."] == "does not hold"
    assert verdict["With the leak the chamber-1 valves excite more often."] == "does not hold"


def test_gain_set_from_simulate_metrics(tmp_path):
    out = tmp_path / "run"
    assert main(["simulate", "--controller", "smc", "--scenario", "free", "--gain", "phi=5e6",
                 "--out", str(out)]) == 0
    gs = load_gain_set(out / "metrics.json")
    assert gs.name == "metrics" and gs.gains == {"smc": {"eta": 1e12, "phi": 5e6,
                                                         "valve_threshold": 0.0}}
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"controller": "smc", "tuned": {"gains": {"omega_c": 1.0}}}))
    with pytest.raises(InputError, match="--gain omega_c: not a gain of smc"):
        load_gain_set(bad)
    bad.write_text("{")
    with pytest.raises(InputError, match="not JSON"):
        load_gain_set(bad)


def test_compare_bad_input(tmp_path, capsys):
    assert main(["compare", "--jobs", "0", "--out", str(tmp_path / "x")]) == 2
    assert main(["compare", "--sweep-times", "1e-6,abc", "--out", str(tmp_path / "x")]) == 2
    assert main(["compare", str(tmp_path / "missing.json"), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("pneumodel: error: ") for line in err)
    assert not (tmp_path / "x").exists()


def test_notebook_runs_fast_and_matches_its_ipynb(tmp_path, monkeypatch):
    jupytext = pytest.importorskip("jupytext")
    script = ROOT / "notebooks" / "01_reproduce_thesis.py"
    py = jupytext.read(script)
    nb = jupytext.read(script.with_suffix(".ipynb"))
    assert [c.source for c in py.cells] == [c.source for c in nb.cells]
    monkeypatch.setenv("PNEUMODEL_FAST", "1")
    monkeypatch.setenv("PNEUMODEL_NOTEBOOK_OUT", str(tmp_path / "nb"))
    monkeypatch.chdir(script.parent)
    runpy.run_path(str(script), run_name="__main__")
    assert (tmp_path / "nb" / "report.md").exists() and (tmp_path / "nb" / "table.csv").exists()
    assert os.listdir(tmp_path / "nb" / "figures")


def test_a_failing_tuned_gain_set_is_a_row_not_an_abort(tmp_path):
    import pickle

    from pneumodel.report.compare import Job, run_job
    from pneumodel.report.table import write_table
    from pneumodel.simulation.runner import SimulationFailure

    # Tuned on free motion only (an earlier adrc-pareto-sw10 answer), this deadband cannot
    # hold chamber 1 against the leak: P1 goes negative at t = 0.500014 s.
    gains = {"omega_c": 5000.000000000004, "omega_o": 25000.0, "b_hat": "b_min",
             "valve_threshold": 0.5757886830407936}
    run = run_job(Job("sw10", "adrc", "leak", gains))
    assert run.failure is not None and "non-positive chamber pressure" in run.failure
    write_table([run], tmp_path / "t.csv")
    assert "non-positive chamber pressure" in (tmp_path / "t.csv").read_text()
    with pytest.raises(SimulationFailure):
        run_job(Job("thesis", "adrc", "leak", gains))  # the reproduction itself must not fail
    exc = SimulationFailure(0.5, {"p1": -1.0}, "non-positive chamber pressure")
    again = pickle.loads(pickle.dumps(exc))  # crosses process pools intact
    assert (again.t, again.state, str(again)) == (exc.t, exc.state, str(exc))


@pytest.mark.slow
def test_compare_on_a_preset_and_gain_sets_recorded_on_another(tmp_path, capsys):
    """compare --preset runs every gain set on that plant; a result file made on another
    preset is an error, not a silent re-run on the wrong plant."""
    preset = tmp_path / "heavy.toml"
    preset.write_text("[plant]\nmass = 0.3\n")
    short = tmp_path / "short.toml"
    short.write_text('duration = 0.02\nx0 = 0.01\n[reference]\nkind = "steps"\n'
                     'times = [0.0]\npositions = [0.03]\n')
    run = tmp_path / "run"
    assert main(["simulate", "--controller", "smc", "--scenario", str(short), "--out", str(run),
                 "--preset", str(preset)]) == 0
    out = tmp_path / "cmp"
    assert main(["compare", str(run / "metrics.json"), "--preset", str(preset), "--scenario",
                 str(short), "--controllers", "smc", "--sweep-times", "none", "--jobs", "1",
                 "--out", str(out)]) == 0
    rows = _rows(out / "table.csv")
    assert [(r["gain_set"], r["controller"]) for r in rows] == [("preset", "smc"),
                                                                ("metrics", "smc")]
    assert rows[0]["iae_position_m_s"] == rows[1]["iae_position_m_s"]  # same gains, same plant
    capsys.readouterr()
    assert main(["compare", str(run / "metrics.json"), "--scenario", str(short), "--controllers",
                 "smc", "--sweep-times", "none", "--out", str(tmp_path / "never")]) == 2
    err = capsys.readouterr().err
    assert f"made on preset '{preset}', not on 'thesis'" in err and err.count("\n") == 1
    assert not (tmp_path / "never").exists()
