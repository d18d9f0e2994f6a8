"""`pneumodel tune`: a short job end to end, result.json contract, errors."""

from __future__ import annotations

import dataclasses
import json

import pytest

from pneumodel.cli import main
from pneumodel.report.compare import load_gain_set
from pneumodel.simulation.runner import simulate
from pneumodel.simulation.scenarios import SCENARIOS

pytestmark = pytest.mark.slow

JOB = """
controller = "adrc"
seed = 1
horizon = 0.05
[scenarios]
free = 1.0
[variables]
omega_c = [1e3, 2e5]
valve_threshold = [1e-3, 10.0]
[weights]
tracking = 1.0
switching = 1.0
[solver]
relative_widths = [3.0, 1.0, 0.3]
max_iter = 30
[baseline]
max_evaluations = 40
"""


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    d = tmp_path_factory.mktemp("tune")
    job = d / "short.toml"
    job.write_text(JOB)
    assert main(["tune", str(job), "--out", str(d / "out")]) == 0
    return d / "out" / "result.json"


def test_result_contract(result):
    doc = json.loads(result.read_text())
    for key in ("controller", "job", "scenarios", "thesis", "tuned", "baseline",
                "surrogate_trace", "solver", "wall_time_s", "peak_memory_mb", "model_hash",
                "versions"):
        assert key in doc
    assert doc["complete"] is True and doc["controller"] == "adrc"
    assert doc["job"]["variables"]["omega_c"] == [1e3, 2e5]
    for part in ("thesis", "tuned"):
        m = doc[part]["metrics"]["free"]
        assert {"iae_position_m_s", "switches_per_second", "valve_excitations",
                "sse_position_m", "control_effort"} <= set(m)
    assert {"gains", "exact_cost", "evaluations", "wall_time_s"} <= set(doc["baseline"])
    assert len(doc["surrogate_trace"]) == 3
    assert all({"valve_width_kg_s", "surrogate_cost", "exact_cost"} <= set(s)
               for s in doc["surrogate_trace"])


def test_tuning_improves_the_exact_cost_and_matches_the_baseline(result):
    doc = json.loads(result.read_text())
    thesis, tuned = doc["thesis"]["exact_cost"], doc["tuned"]["exact_cost"]
    assert thesis == pytest.approx(2.0, abs=1e-12)  # J(thesis) = W_track + W_switch
    assert tuned < 0.6 * thesis  # measured 0.517
    assert tuned <= 1.05 * doc["baseline"]["exact_cost"]  # measured 1.028
    m, m0 = doc["tuned"]["metrics"]["free"], doc["thesis"]["metrics"]["free"]
    assert m["switches_per_second"] < 0.1 * m0["switches_per_second"]
    assert m["iae_position_m_s"] < 1.1 * m0["iae_position_m_s"]


def test_recorded_metrics_equal_simulate(result):
    doc = json.loads(result.read_text())
    sc = dataclasses.replace(SCENARIOS["free"], duration=0.05)
    gains = {k: v for k, v in doc["tuned"]["gains"].items()}
    m = simulate("adrc", sc, gains=gains).metrics
    rec = doc["tuned"]["metrics"]["free"]
    for key in ("iae_position_m_s", "switches_per_second", "control_effort", "sse_position_m"):
        assert rec[key] == m[key]
    assert rec["valve_excitations"] == m["valve_excitations"]


def test_result_is_a_gain_set_for_compare(result):
    doc = json.loads(result.read_text())
    gs = load_gain_set(result)
    assert gs.name == "result" and set(gs.gains) == {"adrc"}
    assert gs.gains["adrc"] == doc["recommended"]["gains"]


def test_recommended_is_the_best_of_the_job_with_its_source(result):
    doc = json.loads(result.read_text())
    rec = doc["recommended"]
    costs = {"gradient": doc["tuned"]["exact_cost"], "baseline": doc["baseline"]["exact_cost"]}
    assert rec["exact_cost"] == min(costs.values())
    assert costs[rec["source"]] == rec["exact_cost"]
    assert rec["gains"] == doc["tuned" if rec["source"] == "gradient" else "baseline"]["gains"]
    assert isinstance(rec["at_bounds"], list)


@pytest.mark.parametrize(
    ("edit", "fragment"),
    [
        (("max_iter = 30", "max_iter = 0"), "job.solver.max_iter = 0: allowed range [1, inf)"),
        (("max_iter = 30", "maxiter = 3"), "job.solver.maxiter: unknown option"),
        (('controller = "adrc"', 'controller = "pd"'), "pd"),
        (("omega_c = [1e3, 2e5]", "omega_c = [2e5, 1e3]"), "job.variables.omega_c"),
    ],
)
def test_bad_jobs_exit_2_with_one_line(tmp_path, capsys, edit, fragment):
    job = tmp_path / "bad.toml"
    job.write_text(JOB.replace(*edit))
    assert main(["tune", str(job), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert fragment in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_ctrl_c_writes_the_best_point_so_far_marked_incomplete(tmp_path, monkeypatch):
    from pneumodel.tuning import run
    from pneumodel.tuning.jobs import load_job

    def interrupted(exact, *args, **kwargs):
        exact.evaluate({**exact.base_gains, "valve_threshold": 2.0, "omega_c": 5e4})
        raise KeyboardInterrupt

    monkeypatch.setattr(run, "tune_gradient", interrupted)
    job = tmp_path / "short.toml"
    job.write_text(JOB.replace("horizon = 0.05", "horizon = 0.02"))
    path = run.tune(load_job(job), tmp_path / "out")
    doc = json.loads(path.read_text())
    assert doc["complete"] is False and "Ctrl-C" in doc["interrupted"]
    assert doc["tuned"]["gains"]["valve_threshold"] == 2.0  # better than the thesis gains
    assert doc["tuned"]["exact_cost"] < doc["thesis"]["exact_cost"]


def test_screening_and_multi_start(tmp_path):
    """[solver] screening/starts: the Sobol points are scored on exact J, the continuations
    start from the best ones, and the answer is the best exact J of all points visited."""
    job = tmp_path / "screen.toml"
    job.write_text(JOB.replace("horizon = 0.05", "horizon = 0.02")
                   .replace("relative_widths = [3.0, 1.0, 0.3]\nmax_iter = 30",
                            "relative_widths = [3.0]\nmax_iter = 4\nscreening = 4\nstarts = 2")
                   .replace("max_evaluations = 40", "max_evaluations = 5"))
    from pneumodel.tuning.jobs import load_job
    from pneumodel.tuning.run import tune

    calls = []
    path = tune(load_job(job), tmp_path / "out", progress=lambda *a: calls.append(a))
    doc = json.loads(path.read_text())
    # the progress display sees every surrogate rollout and every baseline evaluation
    rollouts = [c for c in calls if c[0].startswith("start")]
    assert {c[0].split(" (")[0] for c in rollouts} == {"start 1 stage 1/1", "start 2 stage 1/1"}
    assert all(c[2] == 12 and 1 <= c[1] <= 12 and c[3].startswith("surrogate J ")
               for c in rollouts)  # budget: 3 x max_iter
    baseline = [c for c in calls if c[0].startswith("baseline")]
    assert baseline[-1][1] == doc["baseline"]["evaluations"] and baseline[-1][2] == 5
    assert baseline[-1][3] == f"best exact J {doc['baseline']['exact_cost']:.4f}"
    screened = doc["screening"]["evaluations"]
    assert doc["screening"]["points"] == 4 and len(screened) == 4
    assert len({p["gains"]["omega_c"] for p in screened}) == 4
    # candidates: the job's start and the screening points; the two continuations start
    # from the two best by exact J
    costs = [doc["gradient"]["start"]["exact_cost"], *[p["exact_cost"] for p in screened]]
    assert doc["gradient"]["start_points"] == sorted(range(5), key=lambda i: costs[i])[:2]
    assert [s["start"] for s in doc["surrogate_trace"]] == [0, 1]
    visited = costs + [s["exact_cost"] for s in doc["surrogate_trace"]]
    assert doc["tuned"]["exact_cost"] == min(visited) < 0.8 * doc["thesis"]["exact_cost"]
    best = min(screened, key=lambda p: p["exact_cost"])
    sc = dataclasses.replace(SCENARIOS["free"], duration=0.02)
    m = simulate("adrc", sc, gains=best["gains"]).metrics
    n = doc["thesis"]["metrics"]["free"]
    assert best["exact_cost"] == pytest.approx(
        m["iae_position_m_s"] / n["iae_position_m_s"]
        + m["switches_per_second"] / n["switches_per_second"], rel=1e-12)


def test_per_stage_horizons_warm_start_and_the_comparison(tmp_path):
    """[solver] horizons/max_iter lists/warm_start/stop_without_gain (issue #11): the trace
    records each stage's horizon and rollouts, the counts add up, a stage that does not
    improve exact J ends the continuation, and the comparison at equal exact J is read off
    the baseline's history."""
    job = tmp_path / "short.toml"
    job.write_text(JOB.replace("horizon = 0.05", "horizon = 0.02")
                   .replace("relative_widths = [3.0, 1.0, 0.3]\nmax_iter = 30",
                            "relative_widths = [3.0, 3.0, 1.0]\nhorizons = [0.01, 0.02, 0.02]"
                            "\nmax_iter = [6, 3, 3]\nwarm_start = true\n"
                            "stop_without_gain = true")
                   .replace("max_evaluations = 40", "max_evaluations = 15"))
    from pneumodel.tuning.jobs import load_job
    from pneumodel.tuning.run import tune

    doc = json.loads(tune(load_job(job), tmp_path / "out").read_text())
    trace, grad, base = doc["surrogate_trace"], doc["gradient"], doc["baseline"]
    assert [s["horizon_s"] for s in trace] == [0.01, 0.02, 0.02][:len(trace)]
    assert all(1 <= s["rollouts"] <= 3 * it + 1 for s, it in zip(trace, (6, 3, 3)))
    assert sum(s["rollouts"] for s in trace) == grad["surrogate_rollouts"]
    # the start point plus one exact evaluation per stage at most (repeats are cache hits)
    assert 1 <= grad["exact_evaluations"] <= 1 + len(trace)
    best = grad["start"]["exact_cost"]
    for k, s in enumerate(trace):
        if k + 1 < len(trace):  # a later stage ran only after a gain
            assert s["exact_cost"] < best
        best = min(best, s["exact_cost"])
    assert grad["exact_cost"] == best
    hist = grad["history"]
    assert hist[-1]["best_exact_cost"] == grad["exact_cost"]
    assert [h["best_exact_cost"] for h in hist] == sorted(
        (h["best_exact_cost"] for h in hist), reverse=True)
    # baseline history: monotone, ending at its answer and its evaluation count
    bh = base["history"]
    assert bh[-1]["best_exact_cost"] == base["exact_cost"]
    assert bh[-1]["evaluations"] == base["evaluations"]
    assert all(a["wall_time_s"] <= b["wall_time_s"] for a, b in zip(bh, bh[1:]))
    cmp = doc["comparison"]
    reached = [h for h in bh if h["best_exact_cost"] <= grad["exact_cost"]]
    if reached:
        assert cmp["baseline_to_gradient_best"] == {"evaluations": reached[0]["evaluations"],
                                                    "wall_time_s": reached[0]["wall_time_s"]}
        assert cmp["gradient_is_faster_at_equal_cost"] == (
            grad["wall_time_s"] < reached[0]["wall_time_s"])
    else:
        assert cmp["baseline_to_gradient_best"] is None
    assert cmp["gradient"]["wall_time_s"] == grad["wall_time_s"]
    assert cmp["baseline"]["evaluations"] == base["evaluations"]
