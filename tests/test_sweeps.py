"""`pneumodel sweep`: sweep files, runs on every executor with identical results, failed runs
as rows, Ctrl-C keeps the finished rows; tuning's exact evaluations on a LocalCluster."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pneumodel.cli import main
from pneumodel.validation import InputError

pd = pytest.importorskip("pandas")
pytest.importorskip("distributed")

SCENARIO = """duration = 0.004
x0 = 0.01
[reference]
kind = "steps"
times = [0.0]
positions = [0.03]
"""
SWEEP = """name = "t"
controllers = ["adrc", "smc"]
scenarios = ["short.toml"]
seed = 11
trajectories = true
[design]
kind = "monte-carlo"
samples = 5
[variables.mass]
distribution = "uniform"
low = 0.08
high = 0.15
[variables.omega_c]
distribution = "lognormal"
median = 5e4
sigma = 0.3
"""


@pytest.fixture()
def sweep_file(tmp_path):
    (tmp_path / "short.toml").write_text(SCENARIO)
    path = tmp_path / "mc.toml"
    path.write_text(SWEEP)
    return path


def _run(path, out, *extra):
    assert main(["sweep", str(path), "--out", str(out), *extra]) == 0
    return out


def test_sweep_table_columns_and_rows(sweep_file, tmp_path):
    out = _run(sweep_file, tmp_path / "serial", "--workers", "1")
    t = pd.read_parquet(out / "results.parquet")
    assert len(t) == 2 * 5 and list(t.columns[:7]) == ["run", "gain_set", "controller",
                                                        "scenario", "point", "mass", "omega_c"]
    assert t["failure"].isna().all() and (t["iae_position_m_s"] > 0).all()
    assert t["mass"].between(0.08, 0.15).all()
    # omega_c is a gain of ADRC only: it changes ADRC's runs, SMC's depend on the mass alone
    adrc, smc = t[t.controller == "adrc"], t[t.controller == "smc"]
    assert adrc["iae_position_m_s"].nunique() == 5 and smc["iae_position_m_s"].nunique() == 5
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["complete"] and doc["runs"] == 10 and doc["failed"] == 0
    assert len(doc["model_hashes"]) == 2
    import xarray as xr

    ds = xr.open_dataset(out / "trajectories.nc", engine="h5netcdf")
    assert ds.sizes["run"] == 10 and ds["x"].attrs["units"] == "m"
    for key in ("fig_sweep_distributions", "fig_sweep_failures", "fig_sweep_sensitivity"):
        assert (out / "figures" / f"{key}.png").stat().st_size > 10_000


@pytest.mark.slow
def test_results_do_not_depend_on_the_executor(sweep_file, tmp_path):
    serial = _run(sweep_file, tmp_path / "serial", "--workers", "1")
    pool = _run(sweep_file, tmp_path / "pool", "--workers", "2")
    dask = _run(sweep_file, tmp_path / "dask", "--scheduler", "local", "--workers", "2")
    first = (serial / "results.parquet").read_bytes()
    assert (pool / "results.parquet").read_bytes() == first
    assert (dask / "results.parquet").read_bytes() == first
    assert json.loads((dask / "sweep.json").read_text())["executor"] == "local"


def test_a_failed_run_is_a_row(tmp_path):
    (tmp_path / "short.toml").write_text(SCENARIO)
    path = tmp_path / "ts.toml"
    path.write_text('controllers = ["adrc"]\nscenarios = ["short.toml"]\nseed = 1\n'
                    '[settings]\nsubsteps = 2\n[design]\nkind = "grid"\n'
                    '[variables.sample_time]\ndistribution = "grid"\nvalues = [1e-6, 1e-4]\n')
    out = _run(path, tmp_path / "o", "--workers", "1")
    t = pd.read_parquet(out / "results.parquet")
    # 2 RK4 steps per 100 us sample cannot follow the 80 mm orifice: P1 goes negative
    assert t["sample_time"].tolist() == [1e-6, 1e-4]
    assert t["failure"].isna().tolist() == [True, False]
    assert t["failure"].iloc[1] == "non-positive chamber pressure"
    assert t["failure_time_s"].iloc[1] == pytest.approx(1e-4)
    assert np.isnan(t["iae_position_m_s"].iloc[1]) and t["iae_position_m_s"].iloc[0] > 0
    assert json.loads((out / "sweep.json").read_text())["failure_rate"] == 0.5


def _interrupt_call(monkeypatch, name: str, nth: int) -> list[int]:
    """Make the nth call of pneumodel.sweeps.run.<name> a Ctrl-C; returns the sizes seen."""
    import pneumodel.sweeps.run as run

    calls: list[int] = []
    original = getattr(run, name)

    def interrupted(task):
        calls.append(len(task) if isinstance(task, tuple) else 1)
        if len(calls) == nth:
            raise KeyboardInterrupt
        return original(task)

    monkeypatch.setattr(run, name, interrupted)
    return calls


def test_ctrl_c_keeps_the_finished_rows(sweep_file, tmp_path, monkeypatch, capsys):
    _interrupt_call(monkeypatch, "run_point", 3)
    out = tmp_path / "o"
    assert main(["sweep", str(sweep_file), "--out", str(out), "--workers", "1",
                 "--batch", "1"]) == 130
    assert "finished rows are in results.parquet" in capsys.readouterr().err
    assert len(pd.read_parquet(out / "results.parquet")) == 2
    assert json.loads((out / "sweep.json").read_text())["complete"] is False


def test_ctrl_c_during_batches_keeps_the_finished_batches(sweep_file, tmp_path, monkeypatch,
                                                          capsys):
    calls = _interrupt_call(monkeypatch, "run_batch", 2)
    out = tmp_path / "o"
    assert main(["sweep", str(sweep_file), "--out", str(out), "--workers", "1",
                 "--batch", "3"]) == 130
    assert calls == [3, 2]  # adrc's 5 points as 3 + 2, then smc's
    t = pd.read_parquet(out / "results.parquet")
    assert t["run"].tolist() == [0, 1, 2] and (t["controller"] == "adrc").all()


def test_batched_sweep_equals_run_by_run(sweep_file, tmp_path):
    """Runs batched 4 per compiled call give the same table, byte for byte, as one by one
    (the batch size is not an input of the results)."""
    one = _run(sweep_file, tmp_path / "one", "--workers", "1", "--batch", "1")
    four = _run(sweep_file, tmp_path / "four", "--workers", "1", "--batch", "4")
    assert (four / "results.parquet").read_bytes() == (one / "results.parquet").read_bytes()
    assert json.loads((four / "sweep.json").read_text())["runs_per_call"] == 4
    assert json.loads((one / "sweep.json").read_text())["runs_per_call"] == 1
    assert main(["sweep", str(sweep_file), "--out", str(tmp_path / "bad"), "--batch",
                 "0"]) == 2
    assert not (tmp_path / "bad").exists()


@pytest.mark.parametrize(
    ("edit", "fragment"),
    [
        (("seed = 11", "seed = 11\ncolour = 1"), "sweep: unknown key colour"),
        (("[variables.mass]", "[variables.mas]"),
         "sweep.variables.mas: not a plant parameter, a gain of adrc, smc or a setting"),
        (('controllers = ["adrc", "smc"]', 'controllers = ["pd"]'),
         "sweep.controller: 'pd' is unknown"),
        (("low = 0.08", "low = -0.08"), "sweep point 0 (mass = "),
    ],
)
def test_bad_sweeps_name_the_field_before_any_run(sweep_file, tmp_path, capsys, edit, fragment):
    sweep_file.write_text(SWEEP.replace(*edit))
    out = tmp_path / "never"
    assert main(["sweep", str(sweep_file), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert fragment in err and err.count("\n") == 1
    assert not out.exists()


@pytest.mark.slow
def test_tuning_evaluations_on_a_local_cluster_equal_the_local_pool():
    from pneumodel.tuning.jobs import job_from_mapping
    from pneumodel.tuning.objective import ExactObjective

    job = job_from_mapping({"controller": "adrc", "seed": 1, "horizon": 0.01,
                            "scenarios": {"free": 1.0, "leak": 1.0},
                            "variables": {"omega_c": "declared"},
                            "weights": {"tracking": 1.0, "switching": 1.0}})
    points = [{"omega_c": w} for w in (2e4, 8e4, 1.5e5)]
    with ExactObjective(job, jobs=1) as serial:
        expected = [e.cost for e in serial.evaluate_many(points)]
    import os

    before = dict(os.environ)
    with ExactObjective(job, jobs=2, scheduler="local") as dask:
        got = [e.cost for e in dask.evaluate_many(points)]
    assert got == expected and np.all(np.isfinite(expected))
    assert dict(os.environ) == before  # the cluster's worker environment is not left behind


def test_an_unreachable_scheduler_is_one_line():
    from pneumodel.executors import open_executor

    with pytest.raises(InputError, match="--scheduler tcp://127.0.0.1:9: cannot connect"):
        with open_executor("tcp://127.0.0.1:9", 1):
            pass


def test_point_statistics_count_a_point_failed_if_any_scenario_fails():
    from pneumodel.sweeps.run import point_statistics

    def row(point, scenario, iae, failure=None):
        return {"gain_set": "g", "controller": "c", "point": point, "scenario": scenario,
                "iae_position_m_s": iae, "failure": failure,
                "switches_per_second": None if iae is None else 10.0 * iae}

    rows = [row(0, "a", 1.0), row(0, "b", 2.0), row(1, "a", 3.0), row(1, "b", None, "x"),
            row(2, "a", 5.0), row(2, "b", 6.0)]
    (stats,) = point_statistics(rows)
    assert stats["points"] == 3 and stats["failed"] == 1
    assert stats["failure_rate"] == pytest.approx(1 / 3)
    assert stats["iae_position_m_s_sum_over_scenarios"]["median"] == pytest.approx(7.0)
