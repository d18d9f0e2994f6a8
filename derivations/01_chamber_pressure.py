"""Chamber pressure (21) from the energy balance (2)-(20) of chapter II-B."""

import sympy as sp

from pneumodel.derive import Derivation, check_equal, eq, run_as_script
from pneumodel.symbolic import symbols as S
from pneumodel.symbolic.plant import chamber_volumes, plant_rhs, pressure_rate
from pneumodel.symbolic.program import Program

P = S.P
k, R, T = P["k_gas"], P["r_gas"], P["temperature"]
L, x_inact = P["stroke"], P["x_inact"]
D = S.DERIVED_DEFINITIONS

NAMES = {
    k: "k", R: "R", T: "T", L: "L", x_inact: "x_{inact}", S.x: "x", S.v: r"\dot{x}",
    S.p1: "P_1", S.p2: "P_2",
}


def tex(expr) -> str:
    return sp.latex(expr, symbol_names=NAMES)


def derive() -> Derivation:
    t = sp.Symbol("t", real=True)
    c_v, c_p, rho = sp.symbols("c_v c_p rho", positive=True)
    mdot = sp.Symbol(r"\dot{m}", real=True)
    Pf, Vf, xf = sp.Function("P")(t), sp.Function("V")(t), sp.Function("x")(t)
    Pdot, Vdot = sp.Symbol(r"\dot{P}", real=True), sp.Symbol(r"\dot{V}", real=True)
    p, V = sp.Symbol("P", positive=True), sp.Symbol("V", positive=True)
    md = []

    # --- specific heats and internal energy, (4)-(6) ---------------------------------------------
    c_v_def = R / (k - 1)                                     # (5)
    c_p_def = sp.simplify(c_v_def + R)                        # R = c_p - c_v
    U_4 = c_v * rho * V * T                                   # (4)
    U = sp.simplify(U_4.subs(rho, p / (R * T)).subs(c_v, c_v_def))  # ideal gas rho = P/(R T)
    md += [
        "**Assumptions (chapter II-B).** Ideal gas, adiabatic chamber ($\\dot Q = 0$), the gas "
        "temperature is constant and equal to the supply temperature ($T_0 = T_2 = T$), the "
        "kinetic and potential energy of the gas in the chamber are negligible against its "
        "internal energy, and the gas entering from the reservoir is at rest (stagnation "
        "enthalpy (10)).",
        "",
        "**Internal energy (4)-(6).** With $U = c_v \\rho V T$, the ideal-gas density "
        "$\\rho = P/(RT)$ and $c_v = R/(k-1)$ (5):",
        eq("U", tex(U)),
        "and $c_p = c_v + R$ gives the constant-pressure specific heat used in the enthalpy terms:",
        eq("c_p", tex(c_p_def)),
    ]

    # --- energy balance of one chamber (2), (3), (9), (10) ---------------------------------------
    # Inflow carries the stagnation enthalpy c_p T; for outflow (mdot < 0) the leaving gas has
    # the chamber enthalpy c_p T (T constant), so one signed balance covers both directions.
    U_t = U.subs({p: Pf, V: Vf})
    E_dot = sp.diff(U_t, t)                                   # (3), (7)
    W_dot = Pf * sp.diff(Vf, t)                               # (9)
    balance = sp.Eq(mdot * c_p_def * T, E_dot + W_dot)        # (2) with Q = 0, (16)
    balance = balance.subs({sp.Derivative(Pf, t): Pdot, sp.Derivative(Vf, t): Vdot})
    balance = balance.subs({Pf: p, Vf: V})
    md += [
        "",
        "**Energy balance of one chamber (2), (16).** Per chamber with net mass inflow "
        "$\\dot m$, $\\dot E = \\dot U$ (3), the work rate on the piston $\\dot W = P \\dot V$ (9) "
        "and the enthalpy flow $\\dot m\\, c_p T$ (10). The thesis writes (2) for gas entering "
        "chamber 1 and leaving chamber 2; leaving gas carries the chamber enthalpy, which at "
        "constant $T$ is the same $c_p T$, so a signed $\\dot m$ covers both directions:",
        eq(tex(balance.lhs), tex(balance.rhs)),
    ]
    Pdot_sol = sp.solve(balance, Pdot)
    assert len(Pdot_sol) == 1
    Pdot_derived = sp.simplify(Pdot_sol[0])
    md += [
        "",
        "**Solving for $\\dot P$ (17)-(21).** The balance is linear in $\\dot P$; "
        "`sympy.solve` gives",
        eq(r"\dot{P}", tex(sp.expand(Pdot_derived))),
        "which is (21) in the general form $\\dot P = \\frac{kRT}{V}\\dot m - "
        "\\frac{kP}{V}\\dot V$ (the step $\\frac{R}{c_p}(1 + \\frac{c_v}{R}) = 1$ of (19)-(20) "
        "is done by the simplification).",
    ]

    checks = [
        check_equal(
            "(21): dP/dt solved from the energy balance equals plant.pressure_rate "
            "(kRT = k R T substituted)",
            Pdot_derived, pressure_rate(mdot, p, V, Vdot).subs(D),
        )
    ]

    # --- the two-chamber form (20) as printed ----------------------------------------------------
    m1_in, m2_out = sp.symbols(r"\dot{m}_1 \dot{m}_2", real=True)
    V1s, V2s = sp.symbols("V_1 V_2", positive=True)
    dV1s, dV2s = sp.symbols(r"\dot{V}_1 \dot{V}_2", real=True)
    P1dot = pressure_rate(m1_in, S.p1, V1s, dV1s)
    P2dot = pressure_rate(-m2_out, S.p2, V2s, dV2s)  # (20) has gas leaving chamber 2
    lhs20 = m1_in * R * T - m2_out * R * T
    rhs20 = (P1dot * V1s + P2dot * V2s) / k + (S.p1 * dV1s + S.p2 * dV2s)
    md += [
        "",
        "Summing the per-chamber law over both chambers, with $\\dot m_1$ entering chamber 1 "
        "and $\\dot m_2$ leaving chamber 2, reproduces the thesis's two-chamber form (20):",
        eq(r"\dot{m}_1 R T - \dot{m}_2 R T",
           r"\frac{1}{k}\left(\dot{P}_1 V_1 + \dot{P}_2 V_2\right)"
           r" + P_1 \dot{V}_1 + P_2 \dot{V}_2"),
    ]
    checks.append(check_equal(
        "(20) as printed holds when dP1/dt, dP2/dt are the package's pressure_rate with inflow "
        "m1 into chamber 1 and inflow -m2 into chamber 2",
        lhs20, rhs20.subs(D),
    ))

    # --- chamber volumes (12)-(15) with the dead length ------------------------------------------
    V1_geom = S.A1 * (xf + x_inact)           # face of chamber 1 at x + x_inact from its wall
    V2_geom = S.A2 * (L - xf + x_inact)       # annulus chamber: the remaining stroke + dead length
    to_state = {sp.Derivative(xf, t): S.v}
    dV1_geom = sp.diff(V1_geom, t).subs(to_state).subs(xf, S.x)
    dV2_geom = sp.diff(V2_geom, t).subs(to_state).subs(xf, S.x)
    V1_geom, V2_geom = V1_geom.subs(xf, S.x), V2_geom.subs(xf, S.x)
    md += [
        "",
        "**Chamber volumes (12)-(15).** The thesis prints $V_1 = A_1 x$ (12) and "
        "$V_2 = A_2 (L - x)$ (13); (12) is singular at $x = 0$ (and (13) at $x = L$), where (21) "
        "would divide by zero. The dead length $x_{inact}$ of Table I (used by the thesis only "
        "in $b_{max}$ (39)) is the gap that remains when a chamber is fully collapsed, so each "
        "chamber keeps it:",
        eq("V_1", tex(V1_geom)),
        eq("V_2", tex(V2_geom)),
        "and the chain rule ($\\dot x$ is the state `v`) gives (14)-(15) unchanged:",
        eq(r"\dot{V}_1", tex(dV1_geom)),
        eq(r"\dot{V}_2", tex(dV2_geom)),
        "Note that (21) as printed, $-\\frac{k P_i A_i}{V_i}\\dot x$, has the chamber-1 sign; "
        "for chamber 2, $\\dot V_2 = -A_2 \\dot x$ makes the volume term "
        "$+\\frac{k P_2 A_2}{V_2}\\dot x$. The package uses the general form with each "
        "chamber's own $\\dot V_i$.",
    ]
    V1_pkg, V2_pkg = chamber_volumes(S.x)
    checks += [
        check_equal("V1 = A1 (x + x_inact) equals plant.chamber_volumes(x)[0]", V1_geom, V1_pkg),
        check_equal("V2 = A2 (L - x + x_inact) equals plant.chamber_volumes(x)[1]",
                    V2_geom, V2_pkg),
    ]
    # The time derivatives of the package's volumes along x(t) are the dV the plant passes.
    dV1_pkg = sp.diff(chamber_volumes(xf)[0], t).subs(to_state)
    dV2_pkg = sp.diff(chamber_volumes(xf)[1], t).subs(to_state)
    checks += [
        check_equal("dV1/dt = A1 v equals d/dt chamber_volumes(x(t))[0]", dV1_geom, dV1_pkg),
        check_equal("dV2/dt = -A2 v equals d/dt chamber_volumes(x(t))[1]", dV2_geom, dV2_pkg),
    ]

    # --- what the plant integrates ---------------------------------------------------------------
    prog = Program()
    rhs = plant_rhs(S.x, S.v, S.p1, S.p2, S.mode1, S.mode2, S.leak1, S.leak2, prog)
    mdot1, mdot2 = (s for s, _ in prog.assignments if s.name in ("mdot1", "mdot2"))
    P1_derived = Pdot_derived.subs({mdot: mdot1, p: S.p1, V: V1_geom, Vdot: dV1_geom})
    P2_derived = Pdot_derived.subs({mdot: mdot2, p: S.p2, V: V2_geom, Vdot: dV2_geom})
    md += [
        "",
        "**What the plant integrates.** Substituting the volumes into the derived law gives, "
        "with $\\dot m_i$ the valve flow plus leak of chamber $i$ (22)-(23),",
        eq(r"\dot{P}_1", tex(P1_derived.subs(mdot1, sp.Symbol(r"\dot{m}_1")))),
        eq(r"\dot{P}_2", tex(P2_derived.subs(mdot2, sp.Symbol(r"\dot{m}_2")))),
        "which are the third and fourth components of `plant_rhs`.",
    ]
    checks += [
        check_equal("dP1/dt derived with V1, dV1 equals plant_rhs(...)[2] (kRT, A1 substituted)",
                    P1_derived.subs(D), rhs[2].subs(D)),
        check_equal("dP2/dt derived with V2, dV2 = -A2 v equals plant_rhs(...)[3] "
                    "(kRT, A2 substituted)", P2_derived.subs(D), rhs[3].subs(D)),
    ]
    return Derivation("1. Chamber pressure (21) from the energy balance (2)-(20)",
                      "\n".join(md), checks)


if __name__ == "__main__":
    run_as_script(derive)
