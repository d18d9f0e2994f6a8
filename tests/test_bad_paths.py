"""Bad paths a user hits: unusable output folders are found before any work, an unusable
cache falls back to the casadi VM, Ctrl-C and SIGTERM end with one line and leave nothing
half-written (compare keeps its finished rows)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import warnings

import pytest

from pneumodel.cli import main

SHORT = """duration = 0.002
x0 = 0.01
[reference]
kind = "steps"
times = [0.0]
positions = [0.02]
"""


@pytest.fixture()
def short(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text(SHORT)
    return path


@pytest.mark.parametrize("command", ["simulate", "compare", "tune"])
def test_an_output_path_that_is_a_file_is_refused_before_any_work(tmp_path, capsys, command,
                                                                  monkeypatch):
    import pneumodel.simulation.runner as runner

    afile = tmp_path / "afile"
    afile.write_text("keep me")
    monkeypatch.setattr(runner, "build_loop", lambda *a, **k: pytest.fail("work started"))
    args = {"simulate": ["simulate", "--controller", "adrc", "--scenario", "free"],
            "compare": ["compare"],
            "tune": ["tune", str(_job(tmp_path))]}[command]
    assert main([*args, "--out", str(afile)]) == 2
    err = capsys.readouterr().err
    assert err == f"pneumodel: error: --out {afile}: exists and is not a folder\n"
    assert afile.read_text() == "keep me"


def _job(tmp_path):
    job = tmp_path / "job.toml"
    job.write_text('controller = "adrc"\nseed = 1\nhorizon = 0.002\n[scenarios]\nfree = 1.0\n'
                   '[variables]\nomega_c = "declared"\n[weights]\ntracking = 1.0\n'
                   'switching = 1.0\n')
    return job


def test_an_unusable_cache_falls_back_to_the_vm_with_a_warning(tmp_path, monkeypatch, short):
    from pneumodel.simulation.runner import simulate

    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    monkeypatch.setenv("PNEUMODEL_CACHE_DIR", str(blocker))  # cache_dir() cannot be created
    with pytest.warns(RuntimeWarning, match="cannot use the compiled-code cache"):
        r = simulate("smc", short)
    assert r.backend == "vm" and r.metrics["iae_position_m_s"] > 0


def test_ctrl_c_in_simulate_is_one_line_exit_130_nothing_written(tmp_path, capsys, monkeypatch,
                                                                  short):
    import pneumodel.simulation.runner as runner

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "simulate", interrupted)
    out = tmp_path / "run"
    assert main(["simulate", "--controller", "adrc", "--scenario", str(short), "--out",
                 str(out)]) == 130
    err = capsys.readouterr().err.splitlines()
    assert [line for line in err if "note:" not in line and "compiling" not in line] == [
        "pneumodel: interrupted; no partial result files written"]
    assert not out.exists()


def test_ctrl_c_in_compare_keeps_the_finished_rows(tmp_path, capsys, monkeypatch, short):
    import pneumodel.report.comparison as comparison
    from pneumodel.report.compare import run_job

    calls = []

    def second_is_interrupted(job):
        calls.append(job)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return run_job(job)

    monkeypatch.setattr(comparison, "run_job", second_is_interrupted)
    out = tmp_path / "cmp"
    assert main(["compare", "--scenario", str(short), "--controllers", "adrc,smc", "--jobs",
                 "1", "--sweep-times", "none", "--out", str(out)]) == 130
    err = [line for line in capsys.readouterr().err.splitlines()
           if "note:" not in line and "compiling" not in line]
    assert len(err) == 1 and "finished rows are in table.csv" in err[0]
    rows = (out / "table.csv").read_text().splitlines()
    assert len(rows) == 2 and rows[1].startswith("thesis,adrc,short,")  # header + adrc
    assert not (out / "report.md").exists()
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary files


@pytest.mark.codegen
def test_sigterm_during_a_compile_removes_the_generated_source(tmp_path):
    env = {**os.environ, "PNEUMODEL_CACHE_DIR": str(tmp_path / "cache"),
           "TMPDIR": str(tmp_path / "tmp")}
    (tmp_path / "tmp").mkdir()
    proc = subprocess.Popen([sys.executable, "-m", "pneumodel", "simulate", "--controller",
                             "adrc", "--scenario", "free", "--out", str(tmp_path / "o")],
                            env=env, cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline:  # wait until the C source exists, i.e. gcc is running
        if any(p.name.startswith("pneumodel-cg-") for p in (tmp_path / "tmp").iterdir()):
            break
        if proc.poll() is not None:
            pytest.fail(f"finished before the compile was seen: {proc.communicate()}")
        time.sleep(0.02)
    else:
        proc.kill()
        pytest.fail("no build folder appeared")
    time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err
    with warnings.catch_warnings():
        leftovers = [p.name for p in (tmp_path / "tmp").iterdir()]
    assert leftovers == []
    assert not (tmp_path / "o").exists()
