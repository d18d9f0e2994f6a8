"""The committed tuning results: in sync with their job files and the current model, and
meeting the targets of the tuning issue (judged on the exact model's metrics they record)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pneumodel.codegen.functions import ModelOptions, model_fingerprint
from pneumodel.parameters import load_preset
from pneumodel.tuning.jobs import load_job

ROOT = Path(__file__).resolve().parents[1] / "tuning"
RESULTS = sorted((ROOT / "results").glob("*.json"))


def test_every_thesis_job_has_a_result():
    names = {p.stem for p in RESULTS}
    assert {"adrc-thesis", "smc-thesis", "eso-smc-thesis"} <= names


@pytest.mark.parametrize("path", RESULTS, ids=lambda p: p.stem)
def test_result_matches_job_and_model(path):
    doc = json.loads(path.read_text())
    job = load_job(ROOT / "jobs" / f"{path.stem}.toml")
    assert doc["job"] == json.loads(json.dumps(job.as_dict()))  # re-run the job if this fails
    sim = load_preset().simulation
    options = ModelOptions(job.controller, sim.eso_input, sim.impedance_form, sim.substeps)
    assert doc["model_hash"] == model_fingerprint(options)  # the model changed: re-run
    assert doc["complete"] is True
    assert doc["wall_time_s"] < 600 and doc["peak_memory_mb"] < 4096


def _ratios(name):
    doc = json.loads((ROOT / "results" / f"{name}.json").read_text())
    th, tu = doc["thesis"]["metrics"], doc["tuned"]["metrics"]
    iae = sum(m["iae_position_m_s"] for m in tu.values()) / sum(
        m["iae_position_m_s"] for m in th.values())
    sps = sum(m["switches_per_second"] for m in tu.values()) / sum(
        m["switches_per_second"] for m in th.values())
    return doc, iae, sps


#: Summed switches/s tuned / thesis, as measured (the target is 1/10, the aim 1/100). ADRC:
#: 0.012 with the three-stage continuation, 0.0148 with the cheaper one of issue #11.
MEASURED_SWITCHING = {"adrc-thesis": 0.015, "smc-thesis": 0.015, "eso-smc-thesis": 0.025}


@pytest.mark.parametrize("name", sorted(MEASURED_SWITCHING))
def test_targets_on_the_exact_model(name):
    """Switching at most 1/10 of the thesis gains' at IAE <= 1.05x, and the gradient-tuned J
    within 5 % of the derivative-free baseline's."""
    doc, iae, sps = _ratios(name)
    assert sps <= MEASURED_SWITCHING[name] <= 0.1 and iae <= 1.05
    assert doc["tuned"]["exact_cost"] <= 1.05 * doc["baseline"]["exact_cost"]


def test_eso_smc_gradient_stage_improves_on_its_screened_start():
    """ESO-SMC starts from a seeded screening on exact J; the answer must come from a
    continuation stage and beat every screened point, or the gradient stage did nothing."""
    doc = json.loads((ROOT / "results" / "eso-smc-thesis.json").read_text())
    assert doc["gradient"]["source"].startswith("start 0, stage")
    assert doc["tuned"]["exact_cost"] < doc["screening"]["best_exact_cost"]


@pytest.mark.slow
@pytest.mark.parametrize("path", RESULTS, ids=lambda p: p.stem)
def test_recorded_metrics_equal_simulate(path):
    from pneumodel.simulation.runner import simulate

    doc = json.loads(path.read_text())
    m = simulate(doc["controller"], "free", gains=doc["tuned"]["gains"]).metrics
    rec = doc["tuned"]["metrics"]["free"]
    for key in ("iae_position_m_s", "switches_per_second", "control_effort", "sse_position_m"):
        assert rec[key] == m[key]


#: Answers on a bound of their box that are justified (README, "Committed results"): ESO-SMC's
#: eta at 1e3 Pa/s, where eta / b_hat = 4e-7 kg/s, i.e. the switching term switched off.
JUSTIFIED_BOUNDS = {("eso-smc-thesis", "eta", "lower")}


@pytest.mark.parametrize("path", RESULTS, ids=lambda p: p.stem)
def test_answers_on_bounds_are_flagged_and_the_recommended_one_is_justified(path):
    doc = json.loads(path.read_text())
    for part in ("tuned", "baseline", "recommended"):
        assert isinstance(doc[part]["at_bounds"], list)
    rec = doc["recommended"]
    assert rec["exact_cost"] == min(doc["tuned"]["exact_cost"], doc["baseline"]["exact_cost"])
    if path.stem in MEASURED_SWITCHING:  # the thesis jobs: interior, or a stated reason
        flagged = {(path.stem, b["variable"], b["bound"]) for b in rec["at_bounds"]}
        assert flagged <= JUSTIFIED_BOUNDS
