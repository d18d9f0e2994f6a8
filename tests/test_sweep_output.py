"""Sweep output files (Parquet table, netCDF trajectories) and the sweep figures."""

from __future__ import annotations

import sys

import numpy as np
import pytest

pytest.importorskip("pandas")
pytest.importorskip("xarray")

import pandas as pd  # noqa: E402
from scipy.stats import spearmanr  # noqa: E402

from pneumodel.sweeps import output  # noqa: E402
from pneumodel.sweeps.figures import rank_correlations, sweep_figures  # noqa: E402
from pneumodel.sweeps.output import (  # noqa: E402
    read_metadata,
    read_table,
    read_trajectories,
    require_scale,
    resample,
    write_table,
    write_trajectories,
)
from pneumodel.validation import InputError  # noqa: E402

COLUMNS = ["run", "gain_set", "controller", "scenario", "point", "model_hash", "failure",
           "failure_time_s", "mass", "omega_c", "sse_position_m", "valve_excitations_v1",
           "switches_per_second", "settling_time_step1_s"]


def _rows() -> list[dict]:
    ok = {"run": 0, "gain_set": "thesis", "controller": "adrc", "scenario": "free", "point": 0,
          "model_hash": "ab12", "failure": None, "failure_time_s": None, "mass": 1.5,
          "omega_c": 40.0, "sse_position_m": 1.25e-4, "valve_excitations_v1": 17,
          "switches_per_second": 123.4, "settling_time_step1_s": None}
    failed = {**ok, "run": 1, "point": 1, "failure": "pressure out of range",
              "failure_time_s": 0.125, "mass": 3, "sse_position_m": None,
              "valve_excitations_v1": None, "switches_per_second": None}
    # The third row lacks keys: they must come back as nulls, in the fixed column order.
    partial = {"run": 2, "gain_set": "fast", "controller": "smc", "scenario": "wall",
               "point": 2, "model_hash": "ab12", "failure": None, "mass": 2.0,
               "valve_excitations_v1": 0, "settling_time_step1_s": 0.031}
    return [ok, failed, partial]


def test_parquet_round_trip(tmp_path):
    path = tmp_path / "runs.parquet"
    meta = {"model_hash": "ab12", "pneumodel": "0.1.0", "sweep": '{"design": "lhs"}'}
    write_table(_rows(), path, columns=COLUMNS, metadata=meta)
    df = read_table(path)
    assert list(df.columns) == COLUMNS
    assert len(df) == 3
    assert df["run"].tolist() == [0, 1, 2]
    # Nullable ints: None stays missing, the others stay exact ints.
    assert str(df["valve_excitations_v1"].dtype) == "Int64"
    assert df["valve_excitations_v1"][0] == 17 and df["valve_excitations_v1"][2] == 0
    assert df["valve_excitations_v1"].isna().tolist() == [False, True, False]
    assert str(df["point"].dtype) == "Int64"
    # An int (3) in a float column becomes the float 3.0, not a separate type.
    assert df["mass"].tolist() == [1.5, 3.0, 2.0] and df["mass"].dtype == np.float64
    assert df["sse_position_m"][0] == 1.25e-4
    assert df["sse_position_m"].isna().tolist() == [False, True, True]
    assert df["failure"].isna().tolist() == [True, False, True]
    assert df["failure"][1] == "pressure out of range"
    assert df["failure_time_s"].isna().tolist() == [True, False, True]
    assert df["failure_time_s"][1] == 0.125
    assert df["settling_time_step1_s"].isna().tolist() == [True, True, False]
    assert df["controller"].tolist() == ["adrc", "adrc", "smc"]
    assert read_metadata(path) == meta


def test_parquet_default_columns_and_all_none(tmp_path):
    rows = [{"run": 0, "failure": None, "valve_excitations_v2": None, "x": None},
            {"run": 1, "failure": None, "valve_excitations_v2": None, "x": None}]
    path = tmp_path / "t.parquet"
    write_table(rows, path)
    df = read_table(path)
    assert list(df.columns) == ["run", "failure", "valve_excitations_v2", "x"]
    # Columns with no value in any run still get the type they have in other sweeps.
    assert str(df["valve_excitations_v2"].dtype) == "Int64"
    assert df["x"].dtype == np.float64
    assert read_metadata(path) == {}


def test_parquet_rejects_bad_input(tmp_path):
    with pytest.raises(InputError, match="not in columns"):
        write_table([{"run": 0, "extra": 1.0}], tmp_path / "t.parquet", columns=["run"])
    with pytest.raises(InputError, match=r"values of types \['float', 'str'\]"):
        write_table([{"a": 1.0}, {"a": "x"}], tmp_path / "t.parquet")
    with pytest.raises(InputError, match=r"values of types \['list'\]"):
        write_table([{"a": [1.0]}], tmp_path / "t.parquet")
    with pytest.raises(InputError, match="reserved"):
        write_table([{"a": 1.0}], tmp_path / "t.parquet", metadata={"pandas": "x"})
    assert list(tmp_path.iterdir()) == []


def test_parquet_is_deterministic(tmp_path):
    a, b = tmp_path / "a.parquet", tmp_path / "b.parquet"
    write_table(_rows(), a, columns=COLUMNS, metadata={"k": "v"})
    write_table(_rows(), b, columns=COLUMNS, metadata={"k": "v"})
    assert a.read_bytes() == b.read_bytes()


def test_atomic_writes_leave_no_temporary_file(tmp_path, monkeypatch):
    write_table(_rows(), tmp_path / "runs.parquet", columns=COLUMNS)
    write_trajectories([(0, _trajectory(50, 0.1))], tmp_path / "tr.nc", n_samples=20)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs.parquet", "tr.nc"]

    # A crash while writing keeps the previous file and removes the partial one.
    before = (tmp_path / "runs.parquet").read_bytes()
    import pyarrow.parquet as pq

    def crash(table, where, **kwargs):
        with open(where, "wb") as f:
            f.write(b"half")
        raise OSError("disk full")

    monkeypatch.setattr(pq, "write_table", crash)
    with pytest.raises(OSError, match="disk full"):
        write_table(_rows()[:1], tmp_path / "runs.parquet", columns=COLUMNS)
    assert (tmp_path / "runs.parquet").read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs.parquet", "tr.nc"]


def _trajectory(n: int, duration: float, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, duration, n)
    tr = {"t": t, "x": 0.05 * np.sin(20 * t), "x_d": np.full(n, 0.05)}
    for name in ("p1", "p2", "p1_d", "p2_d"):
        tr[name] = 3e5 + 1e5 * rng.standard_normal(n)
    tr["u1"], tr["u2"] = rng.standard_normal(n) * 1e-3, rng.standard_normal(n) * 1e-3
    tr["mode1"] = rng.integers(-1, 2, n).astype(np.int8)
    tr["mode2"] = rng.integers(-1, 2, n).astype(np.int8)
    return tr


def test_resample_endpoints_and_hold():
    tr = {"t": np.array([0.0, 0.1, 0.25, 0.3]), "x": np.array([1.0, 2.0, 5.0, -1.0]),
          "mode1": np.array([0, 1, -1, 1], dtype=np.int8)}
    out = resample(tr, 7)
    assert out["t"][0] == 0.0 and out["t"][-1] == 0.3
    assert out["x"][0] == 1.0 and out["x"][-1] == -1.0
    np.testing.assert_array_equal(out["x"], np.interp(out["t"], tr["t"], tr["x"]))
    # t = 0, .05, .1, .15, .2, .25, .3: the mode of the last sample at or before each time;
    # linspace's 0.09999999999999999 and 0.25 (exact) count as at the samples 0.1 and 0.25.
    np.testing.assert_array_equal(out["mode1"], [0, 0, 1, 1, 1, -1, 1])
    assert out["mode1"].dtype == np.int8
    with pytest.raises(InputError, match="n = 1"):
        resample(tr, 1)
    with pytest.raises(InputError, match="shape"):
        resample({"t": np.arange(3.0), "x": np.arange(2.0)}, 5)
    with pytest.raises(InputError, match="non-decreasing"):
        resample({"t": np.array([0.0, 2.0, 1.0])}, 5)


def test_netcdf_round_trip(tmp_path):
    runs = [(0, _trajectory(601, 0.6, 1)), (4, _trajectory(137, 0.4, 2)),
            (7, _trajectory(1000, 1.0, 3))]
    path = tmp_path / "trajectories.nc"
    write_trajectories(runs, path, n_samples=300, attrs={"model_hash": "ab12"})
    ds = read_trajectories(path)
    assert ds["x"].dims == ("run", "sample")
    assert dict(ds.sizes) == {"run": 3, "sample": 300}
    assert ds["run"].values.tolist() == [0, 4, 7]
    assert ds["original_samples"].values.tolist() == [601, 137, 1000]
    assert ds.attrs["model_hash"] == "ab12"
    units = {"t": "s", "x": "m", "x_d": "m", "p1": "Pa", "p2_d": "Pa", "u1": "kg/s",
             "mode1": "1", "mode2": "1"}
    for name, unit in units.items():
        assert ds[name].attrs["units"] == unit
    for run, tr in runs:
        row = ds.sel(run=run)
        t = row["t"].values
        assert t[0] == tr["t"][0] and t[-1] == tr["t"][-1]
        np.testing.assert_allclose(np.diff(t), (t[-1] - t[0]) / 299, rtol=1e-9)
        for name in ("x", "p1", "u2"):
            np.testing.assert_array_equal(row[name].values, np.interp(t, tr["t"], tr[name]))
        # The hold as documented: "at or before" up to 1e-9 of the span (rounding).
        held = np.searchsorted(tr["t"], t + 1e-9 * t[-1], side="right") - 1
        np.testing.assert_array_equal(row["mode1"].values, tr["mode1"][held])
        assert set(np.unique(row["mode2"].values)) <= {-1, 0, 1}


def test_netcdf_without_runs(tmp_path):
    # Every run failed: still a file, with an empty run dimension.
    write_trajectories([], tmp_path / "none.nc")
    assert read_trajectories(tmp_path / "none.nc").sizes["run"] == 0


def test_netcdf_rejects_mismatched_signals(tmp_path):
    a, b = _trajectory(10, 0.1), _trajectory(10, 0.1)
    del b["u2"]
    with pytest.raises(InputError, match="run 3 has signals"):
        write_trajectories([(0, a), (3, b)], tmp_path / "t.nc")
    with pytest.raises(InputError, match="repeated run"):
        write_trajectories([(0, a), (0, a)], tmp_path / "t.nc")


def _synthetic_table(n: int = 80, seed: int = 0) -> pd.DataFrame:
    """2 controllers x 2 scenarios; inputs mass, omega_c (monotone effects) and a constant
    supply pressure; some failures."""
    rng = np.random.default_rng(seed)
    rows = []
    for controller, gain_set in (("adrc", "thesis"), ("smc", "fast")):
        for k in range(n):
            mass = rng.uniform(0.5, 3.0)
            omega = rng.uniform(10.0, 80.0)
            failed = rng.random() < (0.1 if controller == "adrc" else 0.3) * mass / 2
            iae = 1e-3 * mass / omega * (1 + 0.1 * rng.random())
            rows.append({
                "run": len(rows), "controller": controller, "gain_set": gain_set,
                "scenario": ("free", "wall")[k % 2], "point": k,
                "failure": "pressure out of range" if failed else None,
                "mass": mass, "omega_c": omega, "p_supply": 6e5,
                "iae_position_m_s": None if failed else iae,
                "switches_per_second": None if failed else 10 ** rng.uniform(1, 3.5) * omega / 40,
                "sse_position_m": None if failed else 1e-4 * rng.standard_normal(),
                "delivered_effort_kg": None if failed else 2e-3 * mass * (1 + rng.random()),
            })
    return pd.DataFrame(rows)


def test_rank_correlations_match_scipy():
    table = _synthetic_table()
    inputs, metrics = ["mass", "omega_c", "p_supply"], ["iae_position_m_s",
                                                        "delivered_effort_kg"]
    rho = rank_correlations(table, inputs, metrics)
    assert list(rho.index) == inputs and list(rho.columns) == metrics
    ok = table[table["failure"].isna()]
    for i in ("mass", "omega_c"):
        for m in metrics:
            expected = spearmanr(ok[i], ok[m]).statistic
            assert rho.loc[i, m] == pytest.approx(expected, abs=1e-12)
    assert rho.loc["mass", "delivered_effort_kg"] > 0.5
    assert rho.loc["omega_c", "iae_position_m_s"] < -0.5
    # A constant input carries no information: NaN, not a warning.
    assert rho.loc["p_supply"].isna().all()
    # A strictly monotone relation with ties is exactly 1.
    mono = pd.DataFrame({"a": [1.0, 2, 2, 3, 4], "b": [0.1, 0.5, 0.5, 7, 9.0]})
    assert rank_correlations(mono, ["a"], ["b"]).loc["a", "b"] == pytest.approx(1.0)


def test_sweep_figures(tmp_path):
    table = _synthetic_table()
    paths = sweep_figures(table, ["mass", "omega_c", "p_supply"], tmp_path / "figs")
    assert set(paths) == {"fig_sweep_distributions", "fig_sweep_failures",
                          "fig_sweep_sensitivity"}
    for path in paths.values():
        assert path.suffix == ".png" and path.stat().st_size > 10_000
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in (tmp_path / "figs").iterdir()) == sorted(
        p.name for p in paths.values())
    with pytest.raises(InputError, match="not columns"):
        sweep_figures(table, ["nope"], tmp_path / "figs")


def test_sweep_figures_from_parquet_with_all_failed_group(tmp_path):
    table = _synthetic_table(n=12)
    table.loc[table["controller"] == "smc", "failure"] = "diverged"
    rows = [{k: (None if pd.isna(v) else v) for k, v in r.items()}
            for r in table.to_dict("records")]
    write_table(rows, tmp_path / "runs.parquet")
    paths = sweep_figures(read_table(tmp_path / "runs.parquet"), ["mass", "omega_c"],
                          tmp_path, metrics=["iae_position_m_s", "switches_per_second",
                                             "sse_position_m"])
    assert all(p.exists() for p in paths.values())


@pytest.mark.parametrize("missing", ["pandas", "h5netcdf"])
def test_require_scale_names_the_missing_module(monkeypatch, missing):
    monkeypatch.setitem(sys.modules, missing, None)  # makes `import missing` fail
    with pytest.raises(InputError) as err:
        require_scale()
    assert str(err.value) == ("pneumodel sweep: the [scale] extra is missing (pip install "
                              f"'pneumodel[scale]'): no module named {missing}")
    with pytest.raises(InputError, match="extra is missing"):
        output.read_table("x.parquet")
