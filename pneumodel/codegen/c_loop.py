"""The chunked closed loop of the thesis plant as branch-aware C (see :mod:`.branching`).

The casadi functions of :mod:`.functions` stay the definition: this module prints *their*
SX instructions (the controller sample, the plant step) into one C function with the loops
written out, so the compiled library computes exactly what casadi's own C computes, bit for
bit, but evaluates only the taken side of each branch (the open port's flow law, the taken
regime of the orifice law) and computes parameter-only expressions once per call and
valve-mode-only expressions once per sample.

The library exports casadi's C API for external functions (``NAME``, ``NAME_work``,
``NAME_sparsity_in`` ...), so :func:`casadi.external` and
:class:`~pneumodel.codegen.compile.NativeCaller` load it like casadi's own output. Its
signature is that of :func:`~pneumodel.codegen.functions.chunk_function` mapped over
``runs`` independent runs (:func:`batch_chunk_function`): inputs ``X0[NX x K]``,
``W[NI x N K]``, ``p[NP x K]``; outputs ``X_end[NX x K]`` and the records. casadi's function
gives them as ``R[NR x N K]`` (a sample per column); this library writes them *row-major per
run*, declared ``R[N x NR K]``: transposed, run r's records are rows r NR .. r NR + NR - 1,
each a contiguous row of N samples, which is what the runner's checks and metrics read (no
copy). :func:`pneumodel.simulation.runner.run_records` reads either layout.
"""

from __future__ import annotations

import hashlib
import inspect
import os
import sys
from collections.abc import Callable
from functools import cache

import casadi as ca

from ..symbolic import symbols as S
from ..validation import InputError
from . import branching
from .compile import GeneratedSource
from .functions import (
    HELD_INPUTS,
    MODES,
    ModelOptions,
    chunk_function,
    controller_part_function,
    delivered_flow_function,
    end_stop_function,
    plant_rhs_function,
    step_function,
    substep_function,
    valve_flow_function,
)

__all__ = ["CODEGENS", "codegen_choice", "generated", "supports", "batch_chunk_function",
           "chunk_source", "flow_source", "accumulate_source", "generator_fingerprint"]


#: Code generators of the compiled loops: "branching" (this module, where it covers the
#: model; casadi's elsewhere) or "casadi" (casadi's own C generator).
CODEGENS = ("branching", "casadi")


def codegen_choice(codegen: str | None = None) -> str:
    """``codegen``, else ``$PNEUMODEL_CODEGEN``, else "branching"; validated."""
    choice = codegen or os.environ.get("PNEUMODEL_CODEGEN") or "branching"
    if choice not in CODEGENS:
        raise InputError(f"PNEUMODEL_CODEGEN = {choice!r}: allowed values {', '.join(CODEGENS)}")
    return choice


def generated(text: Callable[[], str], codegen: str | None = None) -> GeneratedSource | None:
    """The branch-aware source for :func:`~pneumodel.codegen.compile.build` (``text`` prints
    it on a cache miss), or None where casadi's generator is chosen."""
    if codegen_choice(codegen) != "branching":
        return None
    return GeneratedSource("branching", generator_fingerprint(), text)


def supports(options: ModelOptions) -> bool:
    """Whether the branch-aware generator covers ``options`` (the thesis plant, RK4 or
    ETDRK4); the bench keeps casadi's generator."""
    return options.plant == "thesis"


@cache
def batch_chunk_function(options: ModelOptions, n: int, runs: int) -> ca.Function:
    """``runs`` independent chunks of ``n`` samples in one call (casadi's ``map``): the
    definition (and the casadi VM fallback) of the batched library."""
    one = chunk_function(options, n)
    return one if runs == 1 else one.map(f"{one.name()}_x{runs}", "serial", runs, [], [])


@cache
def generator_fingerprint() -> str:
    """Hash of this generator's code (part of the compiled libraries' cache key)."""
    text = inspect.getsource(branching) + inspect.getsource(sys.modules[__name__])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _indent(lines: list[str], depth: int) -> str:
    pad = "  " * depth
    return "\n".join(pad + line for line in lines)


def _loop_body(options: ModelOptions) -> tuple[list[str], list[str], list[str], list[str]]:
    """C of one sample: (static functions, per-run statements, per-sample statements, a
    comment line).

    Reads ``x`` (the state), ``wk`` (the sample's input column) and ``p`` (the run's
    parameters); writes ``xn`` (the next state) and ``rk`` (the record column). The
    controller sample is printed inline; the plant steps as a loop over ``substeps``: with
    RK4 the right-hand side is one function called four times per step (one copy of the
    flow laws in the code, as a person would write it: small code stays in the instruction
    cache) and the stages are combined here exactly as ``functions.rk4_substep`` does; other
    integrators print their whole substep function."""
    layout = options.layout
    nc = len(layout.component_state)
    ctrl = branching.emit_body(controller_part_function(options), ["x", "wk", "p"],
                               ["cn", "rc"], {2: 0}, "c")
    n_rec_ctrl = controller_part_function(options).size_out(1)[0]
    t_s = layout.parameter_vector.index(S.T_s)
    n = options.substeps
    per_call = [f"const double h = p[{t_s}] / {branching.c_literal(float(n))};",
                *ctrl.hoisted[0]]
    functions: list[str] = []
    modes, inp = f"(rc + {MODES.start})", f"(wk + {HELD_INPUTS.start})"
    if options.integrator == "rk4":
        rhs = branching.emit_body(plant_rhs_function(), ["s", "modes", "inp", "p"], ["ds"],
                                  {3: 0}, "r")
        names = rhs.hoisted_names[0]
        functions += [
            "/* The plant's right-hand side; pre[] holds its parameter-only values. */",
            "static void pn_rhs(const double* s, const double* modes, const double* inp, "
            "const double* p, const double* pre, double* ds) {",
            *(f"  const double {v} = pre[{i}];" for i, v in enumerate(names)),
            "  (void)p;", *("  " + line for line in rhs.body), "}"]
        stop = branching.emit_body(end_stop_function(), ["y", "p"], ["sv"], {1: 0}, "e")
        per_call += [*rhs.hoisted[0], f"double pre[{max(len(names), 1)}];",
                     *(f"pre[{i}] = {v};" for i, v in enumerate(names)),
                     *stop.hoisted[0],
                     f"const double h2 = h / {branching.c_literal(2.0)};",
                     f"const double h6 = h / {branching.c_literal(6.0)};"]
        # functions.rk4_substep: s + h/2 k1, s + h/2 k2, s + h k3, s + h/6 (k1 + 2 k2 + 2 k3
        # + k4), then the end stops: the same operations in the same order.
        step = [
            "double k1[4], k2[4], k3[4], k4[4], y[4];",
            f"pn_rhs(sv, {modes}, {inp}, p, pre, k1);",
            "for (int i = 0; i < 4; ++i) y[i] = sv[i] + h2 * k1[i];",
            f"pn_rhs(y, {modes}, {inp}, p, pre, k2);",
            "for (int i = 0; i < 4; ++i) y[i] = sv[i] + h2 * k2[i];",
            f"pn_rhs(y, {modes}, {inp}, p, pre, k3);",
            "for (int i = 0; i < 4; ++i) y[i] = sv[i] + h * k3[i];",
            f"pn_rhs(y, {modes}, {inp}, p, pre, k4);",
            "for (int i = 0; i < 4; ++i)",
            f"  y[i] = sv[i] + h6 * (((k1[i] + {branching.c_literal(2.0)} * k2[i]) + "
            f"{branching.c_literal(2.0)} * k3[i]) + k4[i]);",
            "{", *("  " + line for line in stop.body), "}",
        ]
        per_sample_loop, guards = step, f"{rhs.n_guards} per right-hand side"
        before_loop: list[str] = []
    else:
        # The substep reads only the plant part of p (its first N_PLANT entries).
        sub = branching.emit_body(substep_function(options.integrator),
                                  ["sv", modes, inp, "p", "(&h)"], ["sn"],
                                  {3: 0, 4: 0, 1: 1, 2: 1}, "q")
        per_call += sub.hoisted[0]
        per_sample_loop = [*sub.body, "memcpy(sv, sn, sizeof sv);"]
        # The held modes' and inputs' values, once per sample.
        before_loop = ["double sn[4];", *sub.hoisted[1]]
        guards = f"{sub.n_guards} per substep"
    per_sample = [
        f"double cn[{max(nc, 1)}], rc[{n_rec_ctrl}], sv[4];",
        "{", *("  " + s for s in ctrl.body), "}",
        "memcpy(sv, x, sizeof sv);",
        "{", *("  " + s for s in before_loop),
        f"  for (int j = 0; j < {n}; ++j) {{", *("    " + s for s in per_sample_loop), "  }",
        "}",
        "memcpy(xn, sv, sizeof sv);",
        *(f"xn[{4 + i}] = cn[{i}];" for i in range(nc)),
        # rec = (s, w[0], rec_ctrl, c_next), as functions.step_function records it
        *(f"rk[{i}] = x[{i}];" for i in range(4)), "rk[4] = wk[0];",
        *(f"rk[{5 + i}] = rc[{i}];" for i in range(n_rec_ctrl)),
        *(f"rk[{5 + n_rec_ctrl + i}] = cn[{i}];" for i in range(nc)),
    ]
    note = f"/* guarded blocks: {ctrl.n_guards} in the controller, {guards} */"
    return functions, per_call, per_sample, [note]


def _api(name: str, n_in: int, n_out: int, sizes: list[tuple[int, int]],
         names_in: tuple[str, ...], names_out: tuple[str, ...]) -> list[str]:
    """casadi's external-function API around the function ``name`` (dense in/outputs)."""
    sp = lambda rc: f"{{{rc[0]}, {rc[1]}, 1}}"  # noqa: E731 - casadi's dense pattern
    def pick(prefix: str, k: int) -> str:
        return " : ".join(f"i == {i} ? {prefix}{i}" for i in range(k)) + " : 0"

    def text(names: tuple[str, ...]) -> str:
        return " : ".join(f'i == {i} ? "{v}"' for i, v in enumerate(names)) + " : 0"

    return [
        *(f"static const casadi_int pn_sp_in{i}[3] = {sp(s)};"
          for i, s in enumerate(sizes[:n_in])),
        *(f"static const casadi_int pn_sp_out{i}[3] = {sp(s)};"
          for i, s in enumerate(sizes[n_in:])),
        f"casadi_int {name}_n_in(void) {{ return {n_in}; }}",
        f"casadi_int {name}_n_out(void) {{ return {n_out}; }}",
        f"const casadi_int* {name}_sparsity_in(casadi_int i) {{ return "
        f"{pick('pn_sp_in', n_in)}; }}",
        f"const casadi_int* {name}_sparsity_out(casadi_int i) {{ return "
        f"{pick('pn_sp_out', n_out)}; }}",
        f"const char* {name}_name_in(casadi_int i) {{ return {text(names_in)}; }}",
        f"const char* {name}_name_out(casadi_int i) {{ return {text(names_out)}; }}",
        f"int {name}_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, "
        "casadi_int* sz_w) {",
        f"  if (sz_arg) *sz_arg = {n_in}; if (sz_res) *sz_res = {n_out};",
        "  if (sz_iw) *sz_iw = 0; if (sz_w) *sz_w = 0; return 0; }",
        f"int {name}_checkout(void) {{ return 0; }}",
        f"void {name}_release(int mem) {{ (void)mem; }}",
        f"void {name}_incref(void) {{}}",
        f"void {name}_decref(void) {{}}",
        "",
    ]


def flow_source(n: int) -> str:
    """C source of :func:`~pneumodel.codegen.functions.delivered_flow_function` ``(n)``:
    the valve flow law at 2n (mode, pressure) pairs, branch-aware (a closed valve pair and
    the untaken regimes of the orifice law cost nothing)."""
    fn = delivered_flow_function(n)
    name = fn.name()
    e = branching.emit_body(valve_flow_function(), ["(M + i)", "(P + i)", "pp"], ["(Q + i)"],
                            {2: 0}, "f")
    return "\n".join([
        f"/* pneumodel branch-aware valve flow at {2 * n} points; do not edit. */",
        "#include <math.h>", "typedef long long int casadi_int;", branching.C_PRELUDE,
        f"int {name}(const double** arg, double** res, casadi_int* iw, double* w, int mem) {{",
        "  const double *M = arg[0], *P = arg[1], *pp = arg[2];",
        "  double* Q = res[0];",
        "  if (!Q) return 0;",
        _indent(e.hoisted[0], 1),
        f"  for (casadi_int i = 0; i < {2 * n}; ++i) {{",
        _indent(e.body, 2),
        "  }",
        "  (void)iw; (void)w; (void)mem;",
        "  return 0;",
        "}",
        *_api(name, 3, 1, [(1, 2 * n), (1, 2 * n), (fn.size1_in(2), 1), (1, 2 * n)],
              ("modes", "p", "p_plant"), ("q",)),
    ])


def chunk_source(options: ModelOptions, n: int, runs: int = 1) -> str:
    """C source of :func:`batch_chunk_function` ``(options, n, runs)`` (``runs = 1``: the
    single-run chunk, same name and signature as :func:`chunk_function`)."""
    if not supports(options):
        raise branching.UnsupportedOperation(f"no branch-aware generator for {options}")
    fn = batch_chunk_function(options, n, runs)
    name = fn.name()
    layout = options.layout
    nx, ni, npar = layout.n_state, options.n_input, layout.n_param
    nr = step_function(options).size_out(1)[0]
    functions, per_call, per_sample, note = _loop_body(options)
    sizes = [(nx, runs), (ni, n * runs), (npar, runs)]
    # Records row-major per run (see the module docstring): R[N x NR K], Fortran order.
    out_sizes = [(nx, runs), (n, nr * runs)]
    lines = [
        f"/* pneumodel branch-aware closed loop: {options.tag()}, {n} samples x {runs} runs.",
        "   Generated from the casadi SX functions of pneumodel.codegen.functions; do not edit."
        " */",
        "#include <math.h>", "#include <string.h>",
        "typedef long long int casadi_int;", branching.C_PRELUDE, *functions,
        f"int {name}(const double** arg, double** res, casadi_int* iw, double* w, int mem) {{",
        f"  for (casadi_int run = 0; run < {runs}; ++run) {{",
        f"    const double* p = arg[2] + run * {npar};",
        f"    const double* W = arg[1] + run * {n * ni};",
        f"    double* R = res[1] ? res[1] + run * {n * nr} : 0;  /* row j: R[j {n} + k] */",
        f"    double x[{nx}], xn[{nx}];",
        f"    memcpy(x, arg[0] + run * {nx}, sizeof x);",
        _indent(per_call, 2),
        *("    " + s for s in note),
        f"    for (casadi_int k = 0; k < {n}; ++k) {{",
        f"      const double* wk = W + k * {ni};",
        f"      double rk[{nr}];",
        "      {",
        _indent(per_sample, 4),
        "      }",
        f"      if (R) for (int j = 0; j < {nr}; ++j) R[j * {n} + k] = rk[j];",
        "      memcpy(x, xn, sizeof x);",
        "    }",
        f"    if (res[0]) memcpy(res[0] + run * {nx}, x, sizeof x);",
        "  }",
        "  (void)iw; (void)w; (void)mem;",
        "  return 0;",
        "}",
        *_api(name, 3, 2, [*sizes, *out_sizes], ("X0", "W", "p"), ("X_end", "R")),
    ]
    return "\n".join(lines)


def accumulate_source(step: ca.Function, n: int, name: str) -> str:
    """C of ``n`` chained calls of the SX function ``step(Y, w, *constants) -> Y_next`` as
    casadi's ``mapaccum`` wraps it: ``name(Y0, W[nw x n], *constants) -> Y_end``. The
    constant inputs' expressions are computed once per call; branches as in
    :func:`chunk_source` (the surrogate's sensitivity loop, for one)."""
    ny, nw = step.size1_in(0), step.size1_in(1)
    n_const = step.n_in() - 2
    e = branching.emit_body(step, ["y", "wk", *(f"arg[{2 + i}]" for i in range(n_const))],
                            ["yn"], {2 + i: 0 for i in range(n_const)}, "a")
    sizes = [(ny, 1), (nw, n), *((step.size1_in(2 + i), 1) for i in range(n_const)), (ny, 1)]
    return "\n".join([
        f"/* pneumodel branch-aware accumulation of {step.name()}, {n} steps; do not edit. */",
        "#include <math.h>", "#include <string.h>", "typedef long long int casadi_int;",
        branching.C_PRELUDE,
        f"int {name}(const double** arg, double** res, casadi_int* iw, double* w, int mem) {{",
        f"  double y[{ny}], yn[{ny}];",
        "  memcpy(y, arg[0], sizeof y);",
        _indent(e.hoisted[0], 1),
        f"  for (casadi_int k = 0; k < {n}; ++k) {{",
        f"    const double* wk = arg[1] + k * {nw};",
        "    {", _indent(e.body, 3), "    }",
        "    memcpy(y, yn, sizeof y);",
        "  }",
        "  if (res[0]) memcpy(res[0], y, sizeof y);",
        "  (void)iw; (void)w; (void)mem;",
        "  return 0;",
        "}",
        *_api(name, 2 + n_const, 1, sizes, ("Y0", "W", *(f"c{i}" for i in range(n_const))),
              ("Y_end",)),
    ])
