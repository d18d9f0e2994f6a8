"""Physical parameters, controller gains and simulation settings as frozen, validated data.

Presets are TOML files (``pneumodel/presets/thesis.toml``). Every value that enters a
simulation passes through :func:`load_preset` or :meth:`Preset.with_overrides`, which are the
one place that validates: a bad value raises :class:`InputError` whose message names the field
and its allowed range.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

CONTROLLERS: tuple[str, ...] = ("adrc", "smc", "eso-smc")
ESO_INPUTS: tuple[str, ...] = ("commanded", "delivered")
IMPEDANCE_FORMS: tuple[str, ...] = ("printed", "passive")


class InputError(ValueError):
    """Bad user input: the message is one line naming the field and its allowed range."""


@dataclass(frozen=True)
class Bound:
    """An interval of allowed values; ``None`` ends are unbounded."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def contains(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        if self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo):
            return False
        if self.hi is not None and (value >= self.hi if self.hi_open else value > self.hi):
            return False
        return True

    def describe(self) -> str:
        left = "(" if self.lo_open or self.lo is None else "["
        right = ")" if self.hi_open or self.hi is None else "]"
        lo = "-inf" if self.lo is None else f"{self.lo:g}"
        hi = "inf" if self.hi is None else f"{self.hi:g}"
        return f"{left}{lo}, {hi}{right}"


POSITIVE = Bound(0.0, None, lo_open=True)
NONNEGATIVE = Bound(0.0, None)


def _f(unit: str, doc: str, bound: Bound = POSITIVE) -> Any:
    return field(metadata={"unit": unit, "doc": doc, "bound": bound})


@dataclass(frozen=True)
class Parameters:
    """Plant and impedance-module parameters (SI units; ``unit`` metadata on each field)."""

    mass: float = _f("kg", "piston + load mass M")
    beta: float = _f("N s/m", "viscous friction coefficient", NONNEGATIVE)
    f_coulomb: float = _f("N", "Coulomb friction magnitude F_f", NONNEGATIVE)
    p_atm: float = _f("Pa", "atmospheric pressure (absolute)")
    p_supply: float = _f("Pa", "supply pressure P_s (absolute)")
    d_piston: float = _f("m", "piston (bore) diameter d1")
    d_rod: float = _f("m", "rod diameter dp", NONNEGATIVE)
    k_gas: float = _f("-", "ratio of specific heats k", Bound(1.0, None, lo_open=True))
    r_gas: float = _f("J/(kg K)", "specific gas constant R")
    temperature: float = _f("K", "gas temperature T")
    c_f: float = _f("-", "valve discharge coefficient", Bound(0.0, 1.0, lo_open=True))
    a_valve: float = _f("m^2", "valve orifice area A_v")
    stroke: float = _f("m", "cylinder stroke L")
    x_inact: float = _f("m", "dead length at each end of the stroke")
    k_obj: float = _f("N/m", "wall stiffness", NONNEGATIVE)
    x_obj: float = _f("m", "wall position")
    k_tilde: float = _f("N/m", "target stiffness K~")
    m_tilde: float = _f("kg", "target mass M~")
    b_tilde: float = _f("N s/m", "target damping B~", NONNEGATIVE)
    p_sum: float = _f("Pa", "sum of desired pressures P1D + P2D")

    def as_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Gains:
    """Gains of one pressure controller. ``values`` maps gain name to value (SI)."""

    controller: str
    values: tuple[tuple[str, float | str], ...]

    def __getitem__(self, name: str) -> float | str:
        return dict(self.values)[name]

    def as_dict(self) -> dict[str, float | str]:
        return dict(self.values)


# Gain names per controller, with units and allowed ranges. ``b_hat`` also accepts the string
# "b_min" (per-chamber kRT/(A_i L), thesis (42)).
GAIN_SPECS: dict[str, dict[str, tuple[str, Bound]]] = {
    "adrc": {
        "omega_c": ("rad/s", POSITIVE),
        "omega_o": ("rad/s", POSITIVE),
        "b_hat": ("Pa/kg", POSITIVE),
        "valve_threshold": ("kg/s", NONNEGATIVE),
    },
    "smc": {
        "eta": ("Pa/s", POSITIVE),
        "phi": ("Pa", POSITIVE),
        "valve_threshold": ("kg/s", NONNEGATIVE),
    },
    "eso-smc": {
        "omega_o": ("rad/s", POSITIVE),
        "p_esmc": ("1/s", NONNEGATIVE),
        "eta": ("Pa/s", POSITIVE),
        "b_hat": ("Pa/kg", POSITIVE),
        "valve_threshold": ("kg/s", NONNEGATIVE),
    },
}


@dataclass(frozen=True)
class SimulationSettings:
    """How the sampled-data closed loop is simulated."""

    sample_time: float = _f("s", "controller period T_s", Bound(0.0, 1e-2, lo_open=True))
    substeps: int = _f("-", "RK4 plant steps per controller sample", Bound(1, 256))
    eso_input: str = field(default="commanded", metadata={"choices": ESO_INPUTS})
    impedance_form: str = field(default="printed", metadata={"choices": IMPEDANCE_FORMS})


@dataclass(frozen=True)
class Preset:
    """A complete, validated configuration: parameters, gains of every controller, settings."""

    parameters: Parameters
    gains: Mapping[str, Gains]
    simulation: SimulationSettings
    source: str = "thesis"

    def with_overrides(
        self,
        controller: str,
        params: Mapping[str, float] | None = None,
        gains: Mapping[str, float | str] | None = None,
        simulation: Mapping[str, Any] | None = None,
    ) -> Preset:
        """Return a validated copy with parameter, gain and setting overrides applied."""
        check_controller(controller)
        p = self.parameters.as_dict()
        for name, value in (params or {}).items():
            if name not in p:
                raise InputError(
                    f"--param {name}: unknown parameter; allowed: {', '.join(p)}"
                )
            p[name] = value
        g = dict(self.gains)
        if gains:
            current = g[controller].as_dict()
            for name, value in gains.items():
                if name not in GAIN_SPECS[controller]:
                    owners = [c for c, spec in GAIN_SPECS.items() if name in spec]
                    hint = f" (it belongs to {', '.join(owners)})" if owners else ""
                    raise InputError(
                        f"--gain {name}: not a gain of {controller}{hint}; allowed: "
                        f"{', '.join(GAIN_SPECS[controller])}"
                    )
                current[name] = value
            g[controller] = Gains(controller, tuple(current.items()))
        s = dataclasses.asdict(self.simulation)
        for name, value in (simulation or {}).items():
            if name not in s:
                raise InputError(f"simulation.{name}: unknown setting; allowed: {', '.join(s)}")
            s[name] = value
        return build_preset({"plant_impedance": p, "gains": g, "simulation": s}, self.source)


def check_controller(controller: str) -> None:
    """Raise :class:`InputError` unless ``controller`` is one of :data:`CONTROLLERS`."""
    if controller not in CONTROLLERS:
        allowed = ", ".join(CONTROLLERS)
        raise InputError(f"controller: '{controller}' is unknown; allowed: {allowed}")


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise InputError(f"{where}: '{value}' is not a number") from None
    return float(value)


def _check(where: str, value: float, bound: Bound, unit: str) -> None:
    if not bound.contains(value):
        u = "" if unit in ("-", "") else f" {unit}"
        raise InputError(f"{where} = {value:g}: allowed range {bound.describe()}{u}")


def _validate_parameters(raw: Mapping[str, Any]) -> Parameters:
    names = {f.name: f for f in fields(Parameters)}
    missing = [n for n in names if n not in raw]
    if missing:
        raise InputError(f"parameters: missing {', '.join(missing)}")
    unknown = [n for n in raw if n not in names]
    if unknown:
        raise InputError(f"parameters: unknown {', '.join(unknown)}; allowed: {', '.join(names)}")
    values = {}
    for name, f in names.items():
        v = _number(name, raw[name])
        _check(name, v, f.metadata["bound"], f.metadata["unit"])
        values[name] = v
    p = Parameters(**values)
    # Cross-field constraints: each names the field that is out of its (dependent) range.
    if not p.p_supply > p.p_atm:
        raise InputError(f"p_supply = {p.p_supply:g}: allowed range (p_atm = {p.p_atm:g}, inf) Pa")
    if not p.p_sum > p.p_atm:
        raise InputError(f"p_sum = {p.p_sum:g}: allowed range (p_atm = {p.p_atm:g}, inf) Pa")
    if not p.d_rod < p.d_piston:
        raise InputError(
            f"d_rod = {p.d_rod:g}: allowed range [0, d_piston = {p.d_piston:g}) m"
        )
    if not 0.0 < p.x_obj < p.stroke:
        raise InputError(f"x_obj = {p.x_obj:g}: allowed range (0, stroke = {p.stroke:g}) m")
    if not p.x_inact < p.stroke:
        raise InputError(f"x_inact = {p.x_inact:g}: allowed range (0, stroke = {p.stroke:g}) m")
    return p


def _validate_gains(controller: str, raw: Mapping[str, Any]) -> Gains:
    spec = GAIN_SPECS[controller]
    missing = [n for n in spec if n not in raw]
    if missing:
        raise InputError(f"gains.{controller}: missing {', '.join(missing)}")
    out: list[tuple[str, float | str]] = []
    for name, (unit, bound) in spec.items():
        value = raw[name]
        if name == "b_hat" and value == "b_min":
            out.append((name, "b_min"))
            continue
        v = _number(f"{controller}.{name}", value)
        _check(f"{controller}.{name}", v, bound, unit)
        out.append((name, v))
    unknown = [n for n in raw if n not in spec]
    if unknown:
        raise InputError(
            f"gains.{controller}.{unknown[0]}: not a gain of {controller}; "
            f"allowed: {', '.join(spec)}"
        )
    return Gains(controller, tuple(out))


def _validate_simulation(raw: Mapping[str, Any]) -> SimulationSettings:
    known = {f.name: f for f in fields(SimulationSettings)}
    unknown = [n for n in raw if n not in known]
    if unknown:
        raise InputError(f"simulation.{unknown[0]}: unknown setting; allowed: {', '.join(known)}")
    ts = _number("sample_time", raw.get("sample_time", 1e-6))
    _check("sample_time", ts, known["sample_time"].metadata["bound"], "s")
    sub_raw = raw.get("substeps", 4)
    sub = _number("substeps", sub_raw)
    if sub != int(sub):
        raise InputError(f"substeps = {sub:g}: must be an integer in [1, 256]")
    _check("substeps", sub, known["substeps"].metadata["bound"], "-")
    settings = {"sample_time": ts, "substeps": int(sub)}
    for name in ("eso_input", "impedance_form"):
        value = raw.get(name, known[name].default)
        choices = known[name].metadata["choices"]
        if value not in choices:
            raise InputError(f"{name}: '{value}' is unknown; allowed: {', '.join(choices)}")
        settings[name] = value
    return SimulationSettings(**settings)


def build_preset(raw: Mapping[str, Any], source: str) -> Preset:
    """Validate a raw mapping (as parsed from TOML) into a :class:`Preset`.

    Everything is validated here, including gains that are already :class:`Gains` objects
    (overrides arrive that way), so no value can bypass the checks.
    """
    parameters = _validate_parameters(raw["plant_impedance"])
    gains_raw = raw.get("gains", {})
    extra = [c for c in gains_raw if c not in CONTROLLERS]
    if extra:
        raise InputError(f"gains.{extra[0]}: unknown controller; allowed: {', '.join(CONTROLLERS)}")
    gains = {}
    for controller in CONTROLLERS:
        g = gains_raw.get(controller)
        if g is None:
            raise InputError(f"gains.{controller}: missing section")
        gains[controller] = _validate_gains(controller, g.as_dict() if isinstance(g, Gains) else g)
    return Preset(
        parameters=parameters,
        gains=gains,
        simulation=_validate_simulation(raw.get("simulation", {})),
        source=source,
    )


def load_preset(path: str | Path | None = None) -> Preset:
    """Load and validate a preset TOML file; ``None`` loads the built-in thesis preset."""
    if path is None:
        text = resources.files("pneumodel.presets").joinpath("thesis.toml").read_text()
        source = "thesis"
    else:
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise InputError(f"--preset {path}: cannot read ({exc.strerror})") from None
        source = str(path)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"--preset {source}: malformed TOML ({exc})") from None
    for section in ("plant", "impedance", "gains"):
        if not isinstance(doc.get(section), dict):
            raise InputError(f"--preset {source}: missing table [{section}]")
    merged = {**doc["plant"], **doc["impedance"]}
    overlap = set(doc["plant"]) & set(doc["impedance"])
    if overlap:
        raise InputError(f"{sorted(overlap)[0]}: given in both [plant] and [impedance]")
    return build_preset(
        {"plant_impedance": merged, "gains": doc["gains"], "simulation": doc.get("simulation", {})},
        source,
    )


def parse_assignment(option: str, text: str) -> tuple[str, float | str]:
    """Parse ``NAME=VALUE`` from the command line (``VALUE`` a number, or ``b_min``)."""
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise InputError(f"{option} {text!r}: expected NAME=VALUE")
    value = value.strip()
    if value == "b_min":
        return name, value
    try:
        return name, float(value)
    except ValueError:
        raise InputError(f"{option} {name}: '{value}' is not a number") from None
