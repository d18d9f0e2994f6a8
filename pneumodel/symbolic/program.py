"""Straight-line programs of sympy assignments.

Large model expressions are built as a sequence of named intermediate results (desired force,
desired pressures, ESO states, u, valve modes ...), exactly as a hand-written controller would
be. This keeps sympy from folding nested Piecewise conditions into each other (which grows
exponentially) and keeps the generated code shared.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import sympy as sp


@dataclass
class Program:
    """Ordered assignments ``symbol := expression``; later ones may use earlier symbols."""

    assignments: list[tuple[sp.Symbol, sp.Expr]] = field(default_factory=list)

    def let(self, name: str, expr: sp.Expr) -> sp.Symbol:
        """Bind ``expr`` to a new intermediate symbol ``name`` (names are unique)."""
        if any(s.name == name for s, _ in self.assignments):
            raise ValueError(f"intermediate {name!r} is bound twice")
        sym = sp.Symbol(name, real=True)
        self.assignments.append((sym, sp.sympify(expr)))
        return sym

    def symbols(self) -> set[sp.Symbol]:
        return {s for s, _ in self.assignments}

    def free_symbols(self) -> set[sp.Symbol]:
        """Symbols used by the program that it does not bind itself (inputs)."""
        used: set[sp.Symbol] = set()
        for _, e in self.assignments:
            used |= e.free_symbols
        return used - self.symbols()

    def inline(self, expr: sp.Expr) -> sp.Expr:
        """``expr`` with every intermediate replaced by its definition (for symbolic checks)."""
        for sym, definition in reversed(self.assignments):
            expr = expr.subs(sym, definition)
        return expr

    def evaluate(
        self, outputs: list[sp.Expr], values: Mapping[sp.Symbol, float],
        modules: str | list = "mpmath",
    ) -> list:
        """Evaluate ``outputs`` numerically by running the assignments in order.

        Each assignment is lambdified separately (``modules`` as in :func:`sympy.lambdify`);
        this is the reference "sympy" backend the casadi functions are checked against.
        """
        env = dict(values)
        for sym, definition in self.assignments:
            env[sym] = _call(definition, env, modules)
        return [_call(sp.sympify(o), env, modules) for o in outputs]

    def to_strings(self) -> list[str]:
        return [f"{s.name} := {sp.srepr(e)}" for s, e in self.assignments]


def _call(expr: sp.Expr, env: Mapping[sp.Symbol, float], modules) -> float:
    args = sorted(expr.free_symbols, key=lambda s: s.name)
    fn: Callable = sp.lambdify(args, expr, modules=modules)
    return fn(*(env[a] for a in args))
