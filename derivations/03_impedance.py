"""Impedance module (26)-(30): desired force, desired pressures, and the closed-loop target."""

import sympy as sp

from pneumodel.derive import Check, Derivation, check_equal, eq, run_as_script
from pneumodel.parameters import load_preset
from pneumodel.symbolic import symbols as S
from pneumodel.symbolic.impedance import desired_force, desired_pressures_unclamped
from pneumodel.symbolic.plant import friction_force, piston_acceleration, wall_force

P = S.P
M, beta, M_t, B_t, K_t = P["mass"], P["beta"], P["m_tilde"], P["b_tilde"], P["k_tilde"]
P_atm, P_sum = P["p_atm"], P["p_sum"]
D = S.DERIVED_DEFINITIONS

F_L, F_D, F_f = sp.symbols("F_L F_D F_f", real=True)
acc = sp.Symbol("a", real=True)                       # piston acceleration x''
P1D, P2D = sp.symbols("P_1D P_2D", real=True)

NAMES = {
    M: "M", beta: r"\beta", M_t: r"\tilde{M}", B_t: r"\tilde{B}", K_t: r"\tilde{K}",
    P_atm: "P_{atm}", P_sum: "P_{sum}", S.x: "x", S.v: r"\dot{x}", acc: r"\ddot{x}",
    S.x_d: "x_d", S.v_d: r"\dot{x}_d", S.a_d: r"\ddot{x}_d", P1D: "P_{1D}", P2D: "P_{2D}",
    S.Ap: "A_p", P["f_coulomb"]: "F_c", S.p1: "P_1", S.p2: "P_2",
}


def tex(expr) -> str:
    return sp.latex(expr, symbol_names=NAMES)


def desired_force_from_target(sign: int) -> tuple[sp.Eq, sp.Expr, sp.Expr]:
    """Solve the target (27) with ``sign * F_L`` on the right for x'' and put it in (26)."""
    target = sp.Eq(M_t * (acc - S.a_d) + B_t * (S.v - S.v_d) + K_t * (S.x - S.x_d), sign * F_L)
    (acc_target,) = sp.solve(target, acc)
    dynamics = sp.Eq(M * acc + beta * S.v + F_f + F_L, F_D)          # (26)
    (f_d,) = sp.solve(dynamics.subs(acc, acc_target), F_D)
    return target, acc_target, f_d


def thesis_shape(f_d: sp.Expr) -> str:
    """F_D written as in (28): M/M~ (...) + beta x' + F_f + F_L (asserted equal to ``f_d``)."""
    inner = sp.expand((f_d - beta * S.v - F_f - F_L) * M_t / M)
    inner = sp.collect(inner, [B_t, K_t], evaluate=True)
    assert sp.simplify(M / M_t * inner + beta * S.v + F_f + F_L - f_d) == 0
    return (r"\frac{M}{\tilde{M}}\left(" + tex(inner) + r"\right) + \beta \dot{x} + F_f + F_L")


def derive() -> Derivation:
    md: list[str] = []
    checks: list[Check] = []

    # --- (26): the piston-load equation (1) with the pressure force lumped into F_D --------------
    force_pressures = S.p1 * S.A1 - S.p2 * S.A2 - P_atm * S.Ap
    md += [
        "**Piston-load dynamics (1), (26).** Newton's law for piston and load, with the pressure "
        "force lumped into $F_D$:",
        eq(r"M \ddot{x} + \beta \dot{x} + F_f + F_L", r"F_D = " + tex(force_pressures)),
        "The thesis prints $+P_a A_p$ in (1) but $-P_{atm} A_p$ in (29). Atmosphere acts on the "
        "rod end of the piston, against extension, so the minus sign is the physical one; the "
        "package uses it in both places (SPEC section 2).",
    ]
    checks.append(check_equal(
        "(1) with -P_atm A_p: M x'' + beta v + F_f + F_L = P1 A1 - P2 A2 - P_atm A_p, with x'' = "
        "plant.piston_acceleration, F_f = friction_force(v), F_L = wall_force(x)",
        M * piston_acceleration(S.x, S.v, S.p1, S.p2) + beta * S.v + friction_force(S.v)
        + wall_force(S.x), force_pressures,
    ))

    # --- (27) -> (28), printed form --------------------------------------------------------------
    target, acc_target, f_d_printed = desired_force_from_target(+1)
    md += [
        "",
        "**Desired force (27)-(28).** The target impedance as printed (27),",
        eq(tex(target.lhs), tex(target.rhs)),
        "solved for the acceleration,",
        eq(r"\ddot{x}", tex(acc_target)),
        "and substituted into (26) gives the desired force (28):",
        eq("F_D", thesis_shape(f_d_printed)),
        "(The printed (28) has an unbalanced parenthesis; $\\tilde M \\ddot x_d$ belongs inside "
        "the bracket multiplied by $M/\\tilde M$, as derived here.)",
    ]
    to_pkg = {F_f: friction_force(S.v)}
    checks.append(check_equal(
        "(28): F_D from (27) as printed (+F_L) substituted into (26) equals "
        "impedance.desired_force(..., form='printed') (F_f = friction_force(v))",
        f_d_printed.subs(to_pkg),
        desired_force(S.x, S.v, F_L, S.x_d, S.v_d, S.a_d, form="printed"),
    ))

    # --- passive form ----------------------------------------------------------------------------
    target_p, _, f_d_passive = desired_force_from_target(-1)
    f_d_passive_pkg = desired_force(S.x, S.v, F_L, S.x_d, S.v_d, S.a_d, form="passive")
    coeff_printed = sp.simplify(sp.diff(f_d_printed, F_L))
    coeff_passive = sp.simplify(sp.diff(f_d_passive, F_L))
    md += [
        "",
        "**Passive form.** (26) treats $F_L$ as a load that opposes the piston, but (27) as "
        "printed puts $+F_L$ on the right, so the closed loop pushes harder into an obstacle "
        "(see the last step below). With $-F_L$ on the right of (27), the same steps give",
        eq("F_D", thesis_shape(f_d_passive)),
        f"The coefficient of $F_L$ in $F_D$ is ${tex(coeff_printed)}$ for the printed form and "
        f"${tex(coeff_passive)}$ for the passive form; with $M = \\tilde M$ the latter is zero: "
        "the measured load drops out of the desired force, as for a passive mass-spring-damper.",
    ]
    checks += [
        check_equal("passive (28): F_D from (27) with -F_L equals "
                    "desired_force(..., form='passive')",
                    f_d_passive.subs(to_pkg), f_d_passive_pkg),
        check_equal("passive form with M = M~: dF_D/dF_L of desired_force(..., 'passive') is 0",
                    sp.diff(f_d_passive_pkg, F_L).subs(M, M_t), 0),
        check_equal("printed form with M = M~: dF_D/dF_L of desired_force(..., 'printed') is 2",
                    sp.diff(desired_force(S.x, S.v, F_L, S.x_d, S.v_d, S.a_d, "printed"), F_L)
                    .subs(M, M_t), 2),
    ]

    # --- (29)-(30): desired pressures ------------------------------------------------------------
    eq29 = sp.Eq(F_D, P1D * S.A1 - P2D * S.A2 - P_atm * S.Ap)
    eq30 = sp.Eq(P_sum, P1D + P2D)
    sol = sp.solve([eq29, eq30], [P1D, P2D], dict=True)
    assert len(sol) == 1
    p1d, p2d = sol[0][P1D], sol[0][P2D]
    p1d_pkg, p2d_pkg = desired_pressures_unclamped(F_D)
    md += [
        "",
        "**Desired pressures (29)-(30).** The force balance (29) and the chosen pressure sum (30),",
        eq(tex(eq29.lhs), tex(eq29.rhs)),
        eq(tex(eq30.lhs), tex(eq30.rhs)),
        "are linear in the two unknowns; `sympy.solve` gives",
        eq("P_{1D}", tex(p1d)),
        eq("P_{2D}", tex(p2d)),
        "The package then keeps each of them in the reachable range $[P_{atm}, P_s]$ "
        "(`desired_pressures`); this derivation concerns the unclamped values.",
    ]
    checks += [
        check_equal("P1D solved from (29)-(30) equals desired_pressures_unclamped(F_D)[0]",
                    p1d, p1d_pkg),
        check_equal("P2D solved from (29)-(30) equals desired_pressures_unclamped(F_D)[1]",
                    p2d, p2d_pkg),
    ]

    # --- closed loop with perfect pressure tracking ----------------------------------------------
    closed = {}
    for form, sign in (("printed", 1), ("passive", -1)):
        f_l = wall_force(S.x)
        f_d = desired_force(S.x, S.v, f_l, S.x_d, S.v_d, S.a_d, form=form)
        p1, p2 = desired_pressures_unclamped(f_d)           # P_i = P_iD exactly
        a_cl = piston_acceleration(S.x, S.v, p1, p2)
        lhs = M_t * (a_cl - S.a_d) + B_t * (S.v - S.v_d) + K_t * (S.x - S.x_d)
        closed[form] = (lhs, sign * f_l)
    md += [
        "",
        "**Closed loop with perfect pressure tracking.** If the pressure controllers hold "
        "$P_1 = P_{1D}$ and $P_2 = P_{2D}$, the pressure force equals $F_D$ by (29), and (26) "
        "with (28) gives back the target: with $e = x - x_d$,",
        eq(r"\tilde{M} \ddot{e} + \tilde{B} \dot{e} + \tilde{K} e", r"\pm F_L"),
        "with $+F_L$ for the printed form (the load *drives* the error, so the piston presses "
        "harder into an obstacle it should yield to) and $-F_L$ for the passive form. This holds "
        "for any $M$, $\\beta$ and friction: the impedance module cancels the plant's own "
        "dynamics exactly, and the tracking speed of the pressure loops is the only source of "
        "deviation from the target.",
    ]
    checks += [
        check_equal(
            "perfect tracking, printed form: M~ (x'' - x_d'') + B~ e' + K~ e = +F_L with x'' = "
            "piston_acceleration at P_i = desired_pressures_unclamped(desired_force(...)) and "
            "F_L = wall_force(x)", *closed["printed"]),
        check_equal(
            "perfect tracking, passive form: M~ (x'' - x_d'') + B~ e' + K~ e = -F_L",
            *closed["passive"]),
    ]

    # --- Table I numbers -------------------------------------------------------------------------
    params = load_preset().parameters.as_dict()
    exact = {P[n]: sp.Rational(repr(v)) for n, v in params.items()}
    p1d0, p2d0 = (sp.N(expr.subs(D).subs(exact), 15) for expr in desired_pressures_unclamped(0))
    f_max = sp.N(force_pressures.subs({S.p1: P["p_supply"], S.p2: P_atm}).subs(D).subs(exact), 15)
    f_min = sp.N(force_pressures.subs({S.p1: P_atm, S.p2: P["p_supply"]}).subs(D).subs(exact), 15)

    def pa(value) -> str:
        return f"{round(float(value)):,}".replace(",", "\\,")

    md += [
        "",
        "**Table I numbers.** At zero desired force ($F_D = 0$, e.g. at rest at the reference "
        "without load), (29)-(30) give",
        eq("P_{1D}", f"{pa(p1d0)}\\ \\text{{Pa}}"),
        eq("P_{2D}", f"{pa(p2d0)}\\ \\text{{Pa}}"),
        "and with each pressure in $[P_{atm}, P_s]$ the piston force ranges from "
        f"${float(f_min):.1f}$ N ($P_1 = P_{{atm}}$, $P_2 = P_s$) to ${float(f_max):.1f}$ N "
        "($P_1 = P_s$, $P_2 = P_{atm}$).",
    ]
    return Derivation("3. Impedance module (26)-(30)", "\n".join(md), checks)


if __name__ == "__main__":
    run_as_script(derive)
