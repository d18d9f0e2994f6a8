"""Every registered component (built-ins + the example plugin): declarations and laws.

Declarations: unique names, defaults/thesis values and tuning ranges inside the bounds. Laws,
instantiated as the code generator does (:class:`Layout` + :func:`controller_sample`), each
controller with the "relay" driver and each driver with a fixed controller: only declared
symbols (plus the surrogate widths in the smooth flavour), exactly the declared states, and
exact = smoothed as the widths -> 0 at seeded random states. Bad declarations are rejected
with a message naming the component.
"""

from __future__ import annotations

import math
import random
from pathlib import Path

import mpmath
import pytest
import sympy as sp

from pneumodel.components import PluginError, controllers, drivers, load_plugin, registry
from pneumodel.components.declare import POSITIVE, Controller, Parameter, State
from pneumodel.parameters import load_preset
from pneumodel.simulation.inputs import parameter_vector
from pneumodel.simulation.scenarios import get_scenario
from pneumodel.symbolic import symbols as S
from pneumodel.symbolic.closed_loop import controller_sample
from pneumodel.symbolic.layout import Layout

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "pi_antiwindup.py"
FIXED_CONTROLLER = "adrc"  # the controller every driver is paired with
WIDTH = 1e-9  # every surrogate width of the "widths -> 0" comparison
TOL = 1e-6  # relative tolerance of exact vs smoothed u, modes and next states
N_STATES = 4  # seeded random states per loop
# Typical magnitudes of component states by unit, for the random states.
STATE_SCALE = {"Pa": 3e5, "Pa/s": 1e7, "kg/s": 0.5, "Pa s": 50.0}

CONTROLLER_NAMES = [*controllers(), "pi-example"]
DRIVER_NAMES = list(drivers())


@pytest.fixture(scope="module")
def registered():
    """The registry with the example plugin loaded; restored afterwards (other modules load
    copies of the same file, whose name would otherwise be taken)."""
    with registry.isolated():
        load_plugin(EXAMPLE)
        yield controllers(), drivers()


def _components(registered):
    ctrls, drvs = registered
    return [*ctrls.values(), *drvs.values()]


def test_names_unique_and_example_registered(registered):
    ctrls, drvs = registered
    assert "pi-example" in ctrls and ctrls["pi-example"].origin == str(EXAMPLE)
    for table in (ctrls, drvs):
        assert all(c.name == name for name, c in table.items())
    labels = [c.label for c in ctrls.values()]
    assert len(labels) == len(set(labels)), f"controller labels repeat: {labels}"
    for comp in _components(registered):
        names = [*comp.parameter_names, *(s.name for s in comp.states),
                 *(c.name for c in comp.constants)]
        assert len(names) == len(set(names)), f"{comp.name}: repeated names {names}"


def test_defaults_thesis_and_tuning_inside_bounds(registered):
    for comp in _components(registered):
        for p in comp.parameters:
            where = f"{comp.name}.{p.name}"
            for value in (p.default, p.thesis):
                if isinstance(value, str):
                    assert value in p.named, where
                elif value is not None:
                    assert p.bound.contains(float(value)), f"{where} = {value}"
            if p.tuning is not None:
                lo, hi = p.tuning
                assert 0 < lo < hi and p.bound.contains(lo) and p.bound.contains(hi), where


# Every controller with "relay", every driver with FIXED_CONTROLLER (adrc/relay once).
PAIRS = list(dict.fromkeys([*((c, "relay") for c in CONTROLLER_NAMES),
                            *((FIXED_CONTROLLER, d) for d in DRIVER_NAMES)]))


def _layout(registered, ctrl: str, drv: str) -> Layout:
    return Layout(registered[0][ctrl], registered[1][drv])


@pytest.mark.parametrize("flavour", ["exact", "smooth"])
@pytest.mark.parametrize("eso_input", ["commanded", "delivered"])
@pytest.mark.parametrize(("ctrl", "drv"), PAIRS)
def test_law_uses_declared_symbols_and_states(registered, ctrl, drv, eso_input, flavour):
    layout = _layout(registered, ctrl, drv)
    sample = controller_sample(layout, eso_input, "printed", flavour)
    prog = sample.program
    used = prog.free_symbols()
    for out in sample.outputs():
        used |= sp.sympify(out).free_symbols - prog.symbols()
    allowed = layout.declared_symbols() | (set(S.SURROGATE_WIDTHS) if flavour == "smooth"
                                           else set())
    assert used <= allowed, f"{ctrl}/{drv}: undeclared symbols {sorted(map(str, used - allowed))}"
    assert len(sample.component_state) == len(layout.component_state)


class _Evaluator:
    """:meth:`Program.evaluate` (mpmath) with each assignment lambdified once."""

    def __init__(self, sample) -> None:
        def fn(e):
            args = sorted(sp.sympify(e).free_symbols, key=lambda s: s.name)
            return args, sp.lambdify(args, e, modules="mpmath")

        self.steps = [(sym, *fn(e)) for sym, e in sample.program.assignments]
        self.outs = [fn(o) for o in (sample.u1, sample.u2, sample.mode1, sample.mode2,
                                     *sample.component_state)]

    def __call__(self, env: dict) -> list[float]:
        env = dict(env)
        for sym, args, f in self.steps:
            env[sym] = f(*(env[a] for a in args))
        return [float(f(*(env[a] for a in args))) for args, f in self.outs]


def _random_env(layout: Layout, rng: random.Random) -> dict:
    """Numbers for every input symbol: thesis plant, declared gains, a random loop state."""
    preset = load_preset()
    ctrl, drv = layout.controller, layout.driver
    gains = {**ctrl.thesis_values(), **drv.thesis_values()}
    p = parameter_vector(layout, preset.parameters, gains, preset.simulation,
                         get_scenario("free"))
    env = dict(zip(layout.parameter_vector, map(float, p)))
    env.update({S.x: rng.uniform(0.02, 0.13), S.v: rng.uniform(-1.0, 1.0),
                S.p1: rng.uniform(1.5e5, 7.0e5), S.p2: rng.uniform(1.5e5, 7.0e5),
                S.x_d: rng.uniform(0.02, 0.13), S.v_d: 0.0, S.a_d: 0.0,
                S.leak1: 0.0, S.leak2: 0.0, S.f_ext: 0.0})
    for st, _, sym in layout.controller_states + layout.driver_states:
        scale = STATE_SCALE.get(st.unit, 1.0)
        env[sym] = rng.uniform(0.3, 1.0) * scale if st.initial == "pressure" \
            else rng.uniform(-1.0, 1.0) * scale
    env.update(dict.fromkeys(S.SURROGATE_WIDTHS, WIDTH))
    return {k: mpmath.mpf(v) for k, v in env.items()}


@pytest.mark.parametrize(("ctrl", "drv"), PAIRS)
def test_smoothed_law_tends_to_exact(registered, ctrl, drv):
    """At widths 1e-9 (relative for the laws' sign/abs/step, kg/s for the valves) u, the
    modes and the next states agree with the exact law to TOL at random states; a random
    state is a switching point with probability ~ 1e-9."""
    layout = _layout(registered, ctrl, drv)
    exact = _Evaluator(controller_sample(layout, flavour="exact"))
    smooth = _Evaluator(controller_sample(layout, flavour="smooth"))
    rng = random.Random(f"{ctrl}/{drv}")
    names = ["u1", "u2", "mode1", "mode2", *(s.name for s in layout.component_state)]
    for _ in range(N_STATES):
        env = _random_env(layout, rng)
        a, b = exact(env), smooth(env)
        for name, x, y in zip(names, a, b):
            assert math.isfinite(x) and math.isfinite(y), f"{ctrl}/{drv} {name}: {x}, {y}"
            assert math.isclose(x, y, rel_tol=TOL, abs_tol=1e-12), \
                f"{ctrl}/{drv} {name}: exact {x!r} vs smoothed {y!r}"


# --- rejected declarations ---------------------------------------------------------------

PLUGIN = """
from pneumodel.components import POSITIVE, Controller, Parameter
COMPONENTS = (Controller(name={name!r}, label="x", description="x",
                         law=lambda ch, p, s, o: (0, {{}}), parameters=({params})),)
"""


@pytest.mark.parametrize(("name", "params", "message"), [
    ("bad-default", 'Parameter("k", "-", "k", POSITIVE, default=-1.0),',
     "bad-default.k: default = -1 outside"),
    ("bad-thesis", 'Parameter("k", "-", "k", POSITIVE, default=1.0, thesis=0.0),',
     "bad-thesis.k: thesis = 0 outside"),
    ("bad-tuning", 'Parameter("k", "-", "k", POSITIVE, tuning=(0.0, 1.0)),',
     "bad-tuning.k: tuning range"),
    ("twice", 'Parameter("k", "-", "k"), Parameter("k", "-", "k"),', "twice.k: declared twice"),
    ("adrc", 'Parameter("k", "-", "k"),', "controller name 'adrc' is taken"),
])
def test_bad_declarations_are_rejected(registered, tmp_path, name, params, message):
    path = tmp_path / f"{name.replace('-', '_')}.py"
    path.write_text(PLUGIN.format(name=name, params=params))
    before = controllers()
    with pytest.raises(PluginError, match=message) as info:
        load_plugin(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)
    assert controllers() == before  # nothing registered


def test_a_rejected_file_registers_nothing(registered, tmp_path):
    good = PLUGIN.format(name="good-one", params='Parameter("k", "-", "k"),')
    bad = PLUGIN.format(name="bad-one", params='Parameter("k", "-", "k", POSITIVE, default=-1.),')
    path = tmp_path / "partial.py"
    path.write_text(good + bad.replace("COMPONENTS = (", "COMPONENTS = COMPONENTS + ("))
    with pytest.raises(PluginError, match="bad-one.k: default"):
        load_plugin(path)
    assert "good-one" not in controllers()


def _loose(law, states=()) -> Controller:
    return Controller(name="loose", label="loose", description="not registered",
                      parameters=(Parameter("k", "-", "k", POSITIVE),), law=law, states=states,
                      origin="test")


@pytest.mark.parametrize("returned", [{}, {"w": 0, "extra": 0}, {"other": 0}])
def test_wrong_state_set_is_rejected(registered, returned):
    comp = _loose(lambda ch, p, s, ops: (p.k * ch.p, returned), (State("w", "-", "w"),))
    with pytest.raises(ValueError, match=r"controller loose \(test\).*declared \['w'\]"):
        controller_sample(Layout(comp, registered[1]["relay"]))


def test_u_applied_outside_the_next_states_is_rejected(registered):
    comp = _loose(lambda ch, p, s, ops: (p.k * ch.u_applied, {}))
    with pytest.raises(ValueError, match=r"controller loose \(test\): u_applied"):
        controller_sample(Layout(comp, registered[1]["relay"]))
