"""casadi functions of the sampled-data closed loop, generated from the symbolic model.

Sampled-data semantics (SPEC section 6): at each sample t_k = k T_s the controller reads
x, v, p1, p2 and the load cell F_L, updates its ESO, computes u and the valve modes; the modes
are held (zero-order hold) over [t_k, t_k + T_s) while the plant is integrated with ``substeps``
classical Runge-Kutta (RK4) steps, each followed by the end-stop projection.

Function signatures (column vectors, layouts in the module constants):

* ``plant_rhs(s[4], modes[2], leak[2], p[NP]) -> ds[4]``
* ``controller(s[4], c[6], w[5], p[NP]) -> (c_next[6], rec_ctrl[12])``
* ``step(X[10], w[5], p[NP]) -> (X_next[10], rec[16])`` with X = (s, c)
* ``chunk_N(X0[10], W[5 x N], p[NP]) -> (X[10 x N], R[16 x N])`` by ``mapaccum``
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cache

import casadi as ca
import sympy as sp

from ..symbolic import symbols as S
from ..symbolic.closed_loop import controller_sample
from ..symbolic.plant import end_stop_projection, plant_rhs
from ..symbolic.program import Program
from .sympy_to_casadi import program_to_casadi, to_casadi

#: Version of the numeric scheme (integrator, record layout); part of every cache key.
SCHEME_VERSION = "rk4-zoh-1"

STATE_NAMES: tuple[str, ...] = tuple(s.name for s in S.PLANT_STATE + S.CONTROLLER_STATE)
SAMPLE_INPUT_NAMES: tuple[str, ...] = tuple(s.name for s in S.SAMPLE_INPUT)
RECORD_NAMES: tuple[str, ...] = (
    "x", "v", "p1", "p2", "x_d", "p1_d", "p2_d", "f_l", "u1", "u2", "mode1", "mode2",
    "z1_1", "z2_1", "z1_2", "z2_2",
)
N_PARAM = len(S.PARAMETER_VECTOR)


@dataclass(frozen=True)
class ModelOptions:
    """Structural choices that change the generated code (values enter as parameters)."""

    controller: str
    eso_input: str = "commanded"
    impedance_form: str = "printed"
    substeps: int = 4

    def tag(self) -> str:
        return f"{self.controller}-{self.eso_input}-{self.impedance_form}-n{self.substeps}"

    @classmethod
    def from_settings(cls, controller: str, settings, substeps: int | None = None) -> ModelOptions:
        """Options of ``controller`` under simulation ``settings`` (a SimulationSettings);
        ``substeps`` overrides theirs."""
        n = settings.substeps if substeps is None else substeps
        return cls(controller, settings.eso_input, settings.impedance_form, n)


class CasadiSymbols:
    """casadi SX counterparts of the sympy symbols, grouped as the function inputs."""

    def __init__(self) -> None:
        self.s = ca.SX.sym("s", 4)
        self.c = ca.SX.sym("c", 6)
        self.w = ca.SX.sym("w", 5)
        self.p = ca.SX.sym("p", N_PARAM)
        self.modes = ca.SX.sym("modes", 2)
        self.mapping: dict[sp.Symbol, ca.SX] = {}
        for group, vec in (
            (S.PLANT_STATE, self.s), (S.CONTROLLER_STATE, self.c), (S.SAMPLE_INPUT, self.w),
            (S.PARAMETER_VECTOR, self.p), ((S.mode1, S.mode2), self.modes),
        ):
            for i, sym in enumerate(group):
                self.mapping[sym] = vec[i]


@cache
def plant_rhs_function() -> ca.Function:
    """Plant derivative with the valve modes and leak flows held."""
    z = CasadiSymbols()
    leak = ca.SX.sym("leak", 2)
    z.mapping[S.leak1], z.mapping[S.leak2] = leak[0], leak[1]
    prog = Program()
    exprs = plant_rhs(*S.PLANT_STATE, S.mode1, S.mode2, S.leak1, S.leak2, prog)
    out = ca.vertcat(*program_to_casadi(prog, exprs, z.mapping))
    return ca.Function(
        "plant_rhs", [z.s, z.modes, leak, z.p], [out], ["s", "modes", "leak", "p"], ["ds"]
    )


@cache
def end_stop_function() -> ca.Function:
    z = CasadiSymbols()
    xs, vs = to_casadi(end_stop_projection(S.x, S.v), z.mapping)
    return ca.Function("end_stop", [z.s, z.p], [ca.vertcat(xs, vs, z.s[2], z.s[3])])


@cache
def controller_function(controller: str, eso_input: str, impedance_form: str) -> ca.Function:
    """One controller sample: next controller state and the recorded quantities."""
    z = CasadiSymbols()
    e = controller_sample(controller, eso_input, impedance_form)
    out = program_to_casadi(e.program, e.outputs(), z.mapping)
    c_next = ca.vertcat(*out[:6])
    rec = ca.vertcat(*out[6:])
    return ca.Function(
        f"controller_{controller.replace('-', '_')}", [z.s, z.c, z.w, z.p], [c_next, rec],
        ["s", "c", "w", "p"], ["c_next", "rec"],
    )


def rk4_substep(s: ca.SX, modes: ca.SX, leak: ca.SX, p: ca.SX, h: ca.SX) -> ca.SX:
    """One classical RK4 step of the plant followed by the end-stop projection."""
    f = plant_rhs_function()
    k1 = f(s, modes, leak, p)
    k2 = f(s + h / 2 * k1, modes, leak, p)
    k3 = f(s + h / 2 * k2, modes, leak, p)
    k4 = f(s + h * k3, modes, leak, p)
    return end_stop_function()(s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), p)


@cache
def step_function(options: ModelOptions) -> ca.Function:
    """One controller sample followed by ``substeps`` RK4 plant steps over T_s."""
    X = ca.SX.sym("X", 10)
    w = ca.SX.sym("w", 5)
    p = ca.SX.sym("p", N_PARAM)
    s, c = X[0:4], X[4:10]
    ctrl = controller_function(options.controller, options.eso_input, options.impedance_form)
    c_next, rec_ctrl = ctrl(s, c, w, p)
    modes = rec_ctrl[5:7]
    t_s = p[S.PARAMETER_VECTOR.index(S.T_s)]
    h = t_s / options.substeps
    s_next = s
    for _ in range(options.substeps):
        s_next = rk4_substep(s_next, modes, w[3:5], p, h)
    rec = ca.vertcat(s, w[0], rec_ctrl[0:7], rec_ctrl[7:11])
    assert rec.shape[0] == len(RECORD_NAMES)
    # Inlining the controller and 4 x substeps plant evaluations repeats subexpressions of the
    # parameters (and the ports of held valves); cse() shares them: same operations, same result.
    X_next, rec = ca.cse([ca.vertcat(s_next, c_next), rec])
    return ca.Function("step", [X, w, p], [X_next, rec], ["X", "w", "p"], ["X_next", "rec"])


@cache
def chunk_function(options: ModelOptions, n: int) -> ca.Function:
    """``n`` chained samples; the parameter vector is broadcast to every sample."""
    step = step_function(options)
    acc = step.mapaccum(f"chunk_{options.tag().replace('-', '_')}_{n}", n, [0], [0])
    X0 = ca.MX.sym("X0", 10)
    W = ca.MX.sym("W", 5, n)
    p = ca.MX.sym("p", N_PARAM)
    Xs, R = acc(X0, W, ca.repmat(p, 1, n))
    name = f"pneumodel_{options.tag().replace('-', '_')}_{n}"
    return ca.Function(name, [X0, W, p], [Xs[:, -1], R], ["X0", "W", "p"], ["X_end", "R"])


@cache
def model_fingerprint(options: ModelOptions) -> str:
    """SHA-256 of the symbolic model and the numeric scheme for ``options``.

    Built from ``srepr`` of every exported sympy expression, the derived-constant definitions
    and :data:`SCHEME_VERSION`, so any change to an equation changes the hash.
    """
    e = controller_sample(options.controller, options.eso_input, options.impedance_form)
    plant = Program()
    rhs = plant_rhs(*S.PLANT_STATE, S.mode1, S.mode2, S.leak1, S.leak2, plant)
    parts = [SCHEME_VERSION, options.tag(), *plant.to_strings(), *e.program.to_strings()]
    parts += [sp.srepr(x) for x in (*rhs, *end_stop_projection(S.x, S.v), *e.outputs())]
    parts += [f"{k}={sp.srepr(v)}" for k, v in S.DERIVED_DEFINITIONS.items()]
    parts += [s.name for s in S.PARAMETER_VECTOR]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()
