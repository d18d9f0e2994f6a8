"""C generation, compilation, the on-disk cache, the VM fallback, and VM == compiled runs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pneumodel.codegen import compile as cg
from pneumodel.codegen import functions as fx
from pneumodel.codegen.functions import ModelOptions, chunk_function, model_fingerprint
from pneumodel.components import controllers
from pneumodel.simulation.runner import simulate
from pneumodel.simulation.scenarios import SCENARIOS, Leak, Reference

pytestmark = pytest.mark.codegen
OPTIONS = ModelOptions("smc", substeps=1)


def test_second_build_comes_from_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PNEUMODEL_CACHE_DIR", str(tmp_path))
    fn = chunk_function(OPTIONS, 100)
    first = cg.build(fn, model_fingerprint(OPTIONS))
    second = cg.build(fn, model_fingerprint(OPTIONS))
    assert (first.origin, second.origin) == ("compiled", "cache")
    assert first.path == second.path and first.path.parent == tmp_path / "compiled"
    leftovers = [p.name for p in (tmp_path / "compiled").iterdir() if p.name.startswith(".")]
    assert leftovers == []  # written under a temporary name and moved into place


def test_cache_key_depends_on_model_and_flags(monkeypatch):
    key = cg.cache_key("f", "abc")
    assert cg.cache_key("f", "abd") != key
    monkeypatch.setattr(cg, "CFLAGS", ("-O2", "-fPIC", "-shared"))
    assert cg.cache_key("f", "abc") != key


def test_fingerprint_changes_with_structure():
    fps = {model_fingerprint(dataclasses.replace(OPTIONS, **kw)) for kw in
           ({}, {"substeps": 2}, {"controller": "adrc"}, {"eso_input": "delivered"},
            {"impedance_form": "passive"}, {"substeps": fx.UNROLL_MAX + 1})}
    assert len(fps) == 6
    fps = {model_fingerprint(ModelOptions(c)) for c in controllers()}
    assert len(fps) == len(controllers())


def test_fingerprint_is_deterministic_and_includes_the_scheme_version(monkeypatch):
    uncached = model_fingerprint.__wrapped__
    fp = model_fingerprint(OPTIONS)
    assert uncached(OPTIONS) == fp == uncached(ModelOptions("smc", substeps=1))
    assert fx.SCHEME_VERSION == "rk4-zoh-2"
    monkeypatch.setattr(fx, "SCHEME_VERSION", "rk4-zoh-test")
    assert uncached(OPTIONS) != fp


def test_without_compiler_falls_back_to_vm_with_warning(tmp_path, monkeypatch):
    monkeypatch.setenv("PNEUMODEL_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(cg, "compiler", lambda: None)
    with pytest.warns(RuntimeWarning, match="casadi VM"):
        result = cg.build(chunk_function(OPTIONS, 50), model_fingerprint(OPTIONS) + "x")
    assert result.origin == "vm" and result.path is None


def test_vm_and_compiled_runs_agree_to_round_off():
    leak = SCENARIOS["leak"]
    assert [(lk.flow, lk.chamber) for lk in leak.leaks] == [(-2.0, 1)]
    short = dataclasses.replace(leak, duration=0.03,
                                leaks=(dataclasses.replace(leak.leaks[0], start=0.02),),
                                reference=Reference("steps", (0.0, 0.015), (0.05, 0.06)))
    assert short.leaks == (Leak(start=0.02, flow=-2.0, chamber=1),)
    assert short.reference_steps == ((0.0, 0.05), (0.015, 0.06))
    for controller in controllers():
        a = simulate(controller, short, compiled=True)
        b = simulate(controller, short, compiled=False)
        assert a.backend == "compiled" and b.backend == "vm"
        assert a.model_hash == b.model_hash == model_fingerprint(
            ModelOptions(controller, substeps=a.info["substeps"]))
        assert a.metrics["valve_excitations"] == b.metrics["valve_excitations"]
        for key in ("x", "p1", "p2", "u1", "u2", *a.info["component_states"]):
            np.testing.assert_allclose(a.trajectory[key], b.trajectory[key], rtol=1e-12,
                                       atol=1e-12 * np.max(np.abs(b.trajectory[key])))
