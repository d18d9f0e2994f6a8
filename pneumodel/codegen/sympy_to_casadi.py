"""Convert sympy expressions to casadi SX by a memoised walk over the expression tree.

``lambdify`` with a casadi module mapping fails on Piecewise and sign (the printer emits
Python ``if``/``else``). The walk maps each node explicitly, keeps shared subexpressions
shared (one SX node per distinct sympy node), and raises on any node it does not know, so an
unsupported construct in the model is an error at build time, never a silent wrong number.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping

import casadi as ca
import sympy as sp
from sympy.logic.boolalg import BooleanFalse, BooleanTrue

from ..symbolic.program import Program

__all__ = ["UnsupportedExpression", "to_casadi", "program_to_casadi"]


class UnsupportedExpression(TypeError):
    """A sympy node with no casadi counterpart in this converter."""


def _reciprocal_base(e: sp.Basic) -> sp.Expr | None:
    """x for 1/x; for a (nested) Piecewise of reciprocals the Piecewise of the bases; else None."""
    if isinstance(e, sp.Pow) and e.exp == -1:
        return e.base
    if isinstance(e, sp.Piecewise):
        bases = [_reciprocal_base(v) for v, _ in e.args]
        if all(b is not None for b in bases):
            return sp.Piecewise(*[(b, c) for b, (_, c) in zip(bases, e.args)])
    return None


def _pow(base: ca.SX, exponent: sp.Expr, conv: Callable) -> ca.SX:
    if exponent.is_Integer:
        n = int(exponent)
        if n == 1:
            return base
        if n == -1:
            return 1 / base
        if n == 2:
            return base * base
        if n == -2:
            return 1 / (base * base)
        return ca.constpow(base, n)
    if exponent == sp.S.Half:
        return ca.sqrt(base)
    if exponent == -sp.S.Half:
        return 1 / ca.sqrt(base)
    if exponent.is_Rational:
        return ca.constpow(base, float(exponent))
    return ca.power(base, conv(exponent))


_UNARY: dict[type, Callable[[ca.SX], ca.SX]] = {
    sp.exp: ca.exp,
    sp.log: ca.log,
    sp.sin: ca.sin,
    sp.cos: ca.cos,
    sp.tan: ca.tan,
    sp.tanh: ca.tanh,
    sp.sinh: ca.sinh,
    sp.cosh: ca.cosh,
    sp.atan: ca.atan,
    sp.Abs: ca.fabs,
    sp.sign: ca.sign,
    sp.floor: ca.floor,
    sp.ceiling: ca.ceil,
}

_RELATIONAL: dict[type, Callable[[ca.SX, ca.SX], ca.SX]] = {
    sp.StrictLessThan: lambda a, b: a < b,
    sp.LessThan: lambda a, b: a <= b,
    sp.StrictGreaterThan: lambda a, b: a > b,
    sp.GreaterThan: lambda a, b: a >= b,
    sp.Equality: lambda a, b: a == b,
    sp.Unequality: lambda a, b: a != b,
}


def to_casadi(
    exprs: Iterable[sp.Expr], mapping: Mapping[sp.Symbol, ca.SX]
) -> list[ca.SX]:
    """Convert sympy expressions to casadi SX.

    Parameters
    ----------
    exprs : iterable of sympy expressions (scalars).
    mapping : sympy symbol -> casadi SX scalar. A symbol missing here raises KeyError naming it.

    Returns
    -------
    list of casadi SX, one per expression, sharing common subexpressions.
    """
    memo: dict[sp.Basic, ca.SX] = {}

    def conv(e: sp.Basic) -> ca.SX:
        hit = memo.get(e)
        if hit is not None:
            return hit
        out = _convert(e)
        memo[e] = out
        return out

    def _convert(e: sp.Basic) -> ca.SX:
        if isinstance(e, sp.Symbol):
            try:
                return mapping[e]
            except KeyError:
                raise KeyError(f"symbol {e} has no casadi counterpart in the mapping") from None
        if isinstance(e, BooleanTrue):
            return ca.SX(1)
        if isinstance(e, BooleanFalse):
            return ca.SX(0)
        if e.is_Number or isinstance(e, sp.NumberSymbol):
            return ca.SX(float(e))
        if isinstance(e, sp.Add):
            terms = [conv(a) for a in e.args]
            out = terms[0]
            for t in terms[1:]:
                out = out + t
            return out
        if isinstance(e, sp.Mul):
            # Put a leading -1 back as a negation, and divisions as divisions.
            num, den = [], []
            for a in e.args:
                if isinstance(a, sp.Pow) and a.exp.is_Integer and a.exp < 0:
                    den.append(_pow(conv(a.base), -a.exp, conv))
                elif isinstance(a, sp.Piecewise) and (base := _reciprocal_base(a)) is not None:
                    # sympy rewrites 1/Piecewise((a, c), (b, True)) as Piecewise((1/a, c),
                    # (1/b, True)); multiplying by a reciprocal is not dividing (p * (1/p) != 1
                    # in floating point), so divide by the Piecewise of the bases instead.
                    den.append(conv(base))
                else:
                    num.append(a)
            out = None
            for a in num:
                term = conv(a)
                out = term if out is None else out * term
            if out is None:
                out = ca.SX(1)
            if den:
                # One division per product: divisions cost several multiplications each.
                divisor = den[0]
                for d in den[1:]:
                    divisor = divisor * d
                out = out / divisor
            return out
        if isinstance(e, sp.Pow):
            return _pow(conv(e.base), e.exp, conv)
        if isinstance(e, sp.Piecewise):
            result = None
            for expr, cond in reversed(e.args):
                value = conv(expr)
                if result is None:
                    if cond is not sp.true:
                        raise UnsupportedExpression(
                            f"Piecewise without a final True branch: {e}"
                        )
                    result = value
                else:
                    result = ca.if_else(conv(cond), value, result)
            return result
        if isinstance(e, sp.Min):
            args = [conv(a) for a in e.args]
            out = args[0]
            for a in args[1:]:
                out = ca.fmin(out, a)
            return out
        if isinstance(e, sp.Max):
            args = [conv(a) for a in e.args]
            out = args[0]
            for a in args[1:]:
                out = ca.fmax(out, a)
            return out
        if isinstance(e, sp.Heaviside):
            arg = conv(e.args[0])
            half = float(e.args[1]) if len(e.args) > 1 else 0.5
            return ca.if_else(arg > 0, 1, ca.if_else(arg < 0, 0, half))
        rel = _RELATIONAL.get(type(e))
        if rel is not None:
            return rel(conv(e.lhs), conv(e.rhs))
        if isinstance(e, sp.And):
            out = conv(e.args[0])
            for a in e.args[1:]:
                out = ca.logic_and(out, conv(a))
            return out
        if isinstance(e, sp.Or):
            out = conv(e.args[0])
            for a in e.args[1:]:
                out = ca.logic_or(out, conv(a))
            return out
        if isinstance(e, sp.ITE):
            return ca.if_else(conv(e.args[0]), conv(e.args[1]), conv(e.args[2]))
        if isinstance(e, sp.Not):
            return ca.logic_not(conv(e.args[0]))
        fn = _UNARY.get(type(e))
        if fn is not None:
            return fn(conv(e.args[0]))
        raise UnsupportedExpression(f"no casadi counterpart for {type(e).__name__}: {e}")

    return [conv(sp.sympify(e)) for e in exprs]


def program_to_casadi(
    program: Program, outputs: Iterable[sp.Expr], mapping: Mapping[sp.Symbol, ca.SX]
) -> list[ca.SX]:
    """Convert a straight-line :class:`~pneumodel.symbolic.program.Program` and its outputs."""
    env = dict(mapping)
    for sym, definition in program.assignments:
        env[sym] = to_casadi([definition], env)[0]
    return to_casadi(outputs, env)
