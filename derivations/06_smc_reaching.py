"""Sliding-mode pressure control (64)-(87): the reaching condition for the package's law."""

import sympy as sp

from pneumodel.derive import Check, Derivation, check_equal, eq, run_as_script
from pneumodel.symbolic import symbols as S
from pneumodel.symbolic.closed_loop import controller_sample
from pneumodel.symbolic.controllers import sat, smc_law, smc_terms
from pneumodel.symbolic.layout import gain_symbols, layout_of
from pneumodel.symbolic.plant import pressure_rate

P = S.P
k, L, x_inact = P["k_gas"], P["stroke"], P["x_inact"]
_g = gain_symbols("smc")
eta, phi, p_avg, kRT = _g.eta, _g.phi, S.p_avg, S.kRT
D = S.DERIVED_DEFINITIONS

p = sp.Symbol("P", positive=True)                     # chamber pressure
p_d = sp.Symbol("P_D", real=True)                     # desired pressure, held constant
V = sp.Symbol("V", positive=True)
dV = sp.Symbol(r"\dot{V}", real=True)
s = sp.Symbol("s", real=True)
NAMES = {
    k: "k", L: "L", x_inact: "x_{inact}", eta: r"\eta", phi: r"\Phi", p_avg: "P_{avg}",
    S.x: "x", S.v: r"\dot{x}", P["p_atm"]: "P_{atm}", P["p_sum"]: "P_{sum}",
}


def tex(expr) -> str:
    return sp.latex(expr, symbol_names=NAMES)


def derive() -> Derivation:
    md: list[str] = []
    checks: list[Check] = []

    # --- the chamber as b u + f, and the model terms ---------------------------------------------
    b = kRT / V
    f = -k * p * dV / V                                   # (21): the volume term
    f_hat = -k * p_avg * dV / V                           # (73)-(74) with P -> P_avg
    F = k * p_avg * sp.Abs(dV) / V                        # (80)
    sat_85 = sp.Piecewise((s / phi, sp.Abs(s) <= phi), (sp.sign(s), True))   # (85)
    b_pkg, f_hat_pkg, F_pkg = smc_terms(V, dV)
    md += [
        "**Plant in SMC form (21), (65).** Per chamber, with its own volume $V$ and "
        "$\\dot V$ (chamber 1: $A_1(x + x_{inact})$, $A_1\\dot x$; chamber 2: "
        "$A_2(L - x + x_{inact})$, $-A_2\\dot x$), (21) is $\\dot P = b u + f$ with "
        "$u = \\dot m$ and",
        eq("b", tex(b)),
        eq("f", tex(f)),
        "The thesis writes $f = -\\frac{kPA_i}{V_i}\\dot x$ and, with $V_i = A_i x$, the estimate "
        "(74) and bound (80) as $-kP_{avg}\\dot x/x$ and $kP_{avg}|\\dot x|/x$. Written for each "
        "chamber's own volume, the estimate replaces the unknown $P$ by "
        "$P_{avg} = (P_{atm} + P_{sum})/2$:",
        eq(r"\hat f", tex(f_hat)),
        eq("F", tex(F)),
        eq(r"\text{sat}(s/\Phi)", tex(sat_85) + r" \qquad (85)"),
    ]
    checks += [
        Check("smc_terms(V, dV) = (kRT/V, -k P_avg dV/V, k P_avg |dV|/V): b of (21), f_hat of "
              "(74), F of (80) for the chamber's own volume",
              all(check_equal("", a, c).passed
                  for a, c in ((b, b_pkg), (f_hat, f_hat_pkg), (F, F_pkg)))),
        check_equal("controllers.sat(s, Phi) is the boundary-layer saturation (85)",
                    sat_85, sat(s, phi)),
    ]

    # --- closed loop of one chamber --------------------------------------------------------------
    u = smc_law(p, p_d, V, dV, eta, phi)
    s_dot = pressure_rate(u, p, V, dV)                    # P_D constant: s' = P'
    s_dot_target = f - f_hat - (F + eta) * sat_85.subs(s, p - p_d)
    md += [
        "",
        "**Sliding variable (64)-(72), (87).** With $s = P - P_D$ and $P_D$ constant, the "
        "package's law `smc_law`,",
        eq("u", r"\frac{-\hat f - (F + \eta)\,\text{sat}(s/\Phi)}{b}"),
        "substituted into $\\dot P = $ `pressure_rate(u, P, V, dV)` (the exact $b$ is used, "
        "so it cancels) gives",
        eq(r"\dot s", r"f - \hat f - (F + \eta)\,\text{sat}(s/\Phi)"),
        "The model error is",
        eq(r"f - \hat f", tex(sp.factor(f - f_hat_pkg))),
    ]
    checks += [
        check_equal("(87): smc_law(P, P_D, V, dV, eta, Phi) equals (-f_hat - (F + eta) "
                    "sat(s/Phi)) / b with b, f_hat, F, sat as above",
                    u, ((-f_hat - (F + eta) * sat_85) / b).subs(s, p - p_d)),
        check_equal("(72)/(87): s' = pressure_rate(smc_law(P, P_D, V, dV, eta, Phi), P, V, dV) "
                    "equals f - f_hat - (F + eta) sat((P - P_D)/Phi)", s_dot, s_dot_target),
        check_equal("f - f_hat = -k (P - P_avg) dV / V (f_hat from smc_terms)",
                    f - f_hat_pkg, -k * (p - p_avg) * dV / V),
    ]

    # --- the bound (77)-(80) ---------------------------------------------------------------------
    margin_expr = F_pkg - sp.Abs(f - f_hat_pkg)
    margin_form = k * sp.Abs(dV) / V * (p_avg - sp.Abs(p - p_avg))
    delta = sp.Symbol("delta", nonnegative=True)
    delta_pos = sp.Symbol("delta", positive=True)
    case_hi = margin_expr.subs(p, p_avg + delta)          # P >= P_avg
    case_lo = margin_expr.subs(p, p_avg - delta_pos)      # P < P_avg
    md += [
        "",
        "**The bound (77)-(80).** (77) needs $F \\ge |f - \\hat f|$. With $k, V > 0$,",
        eq(r"F - |f - \hat f|", tex(margin_form)),
        "By cases, with $\\delta \\ge 0$:",
        "",
        "- $P = P_{avg} + \\delta \\ge P_{avg}$: $F - |f - \\hat f| = "
        r"\frac{k|\dot V|}{V}\,(2P_{avg} - P)$, "
        "which is $\\ge 0$ for $P \\le 2P_{avg} = P_{atm} + P_{sum}$;",
        "- $P = P_{avg} - \\delta < P_{avg}$ ($\\delta > 0$): $F - |f - \\hat f| = "
        r"\frac{k|\dot V|}{V}\,P$, which is $\ge 0$ since "
        "$P \\ge 0$.",
        "",
        "So $F$ of (80) bounds the model error exactly on $0 \\le P \\le P_{atm} + P_{sum}$. The "
        "thesis's argument after (79) (\"$P - P_{avg}$ is always less than $P_{avg}$\") needs "
        "this upper limit; the chamber pressures stay in $[P_{atm}, P_s]$ with $P_s = P_{sum}$ "
        "except for compression by the piston, and the bound leaves a margin of $P_{atm}$ above "
        "$P_s$.",
    ]
    checks += [
        check_equal("F - |f - f_hat| = k |dV|/V (P_avg - |P - P_avg|) (smc_terms)",
                    margin_expr, margin_form),
        check_equal("case P = P_avg + delta, delta >= 0: F - |f - f_hat| = k |dV|/V "
                    "(2 P_avg - P) >= 0 for P <= 2 P_avg", case_hi,
                    (k * sp.Abs(dV) / V * (2 * p_avg - p)).subs(p, p_avg + delta)),
        check_equal("case P = P_avg - delta, delta > 0: F - |f - f_hat| = k |dV|/V P >= 0",
                    case_lo, (k * sp.Abs(dV) / V * p).subs(p, p_avg - delta_pos)),
    ]

    # --- reaching condition (81)-(82) outside the boundary layer ---------------------------------
    sigma, dv_abs = sp.symbols("sigma d", positive=True)
    lyap = []
    for s_sign in (1, -1):
        s_val = s_sign * (phi + sigma)                     # |s| = Phi + sigma > Phi
        for v_sign in (1, -1):
            sub = {p_d: p - s_val, dV: v_sign * dv_abs}
            V_dot = (s_val * s_dot).subs(sub)              # (68): V' = s s'
            m = p if s_sign * v_sign > 0 else 2 * p_avg - p
            bound = -eta * (phi + sigma) - (phi + sigma) * k * dv_abs / V * m
            lyap.append((s_sign, v_sign, V_dot, bound, m))
    md += [
        "",
        "**Reaching condition (81)-(82).** Outside the boundary layer, $|s| > \\Phi$, "
        "$\\text{sat}(s/\\Phi) = \\text{sgn}(s)$ and the Lyapunov function "
        "$\\mathcal{V} = s^2/2$ (67) (written $V$ in the thesis, not the volume) has",
        eq(r"\dot{\mathcal{V}} = s \dot s", r"s (f - \hat f) - (F + \eta)|s| = -\eta |s| - |s|\,"
           r"\frac{k |\dot V|}{V}\, m"),
        "where, from the four sign cases of $s$ and $\\dot V$ (computed from the package's law "
        "with $|s| = \\Phi + \\sigma$, $\\sigma > 0$):",
        "",
        "| $\\text{sgn}(s)$ | $\\text{sgn}(\\dot V)$ | $m$ |",
        "|---|---|---|",
    ]
    md += [f"| {'+' if a > 0 else '-'} | {'+' if c > 0 else '-'} | "
           f"{'$P$' if m == p else '$2P_{avg} - P$'} |"
           for a, c, _, _, m in lyap]
    md += [
        "",
        "Both values of $m$ are $\\ge 0$ on $0 \\le P \\le 2P_{avg}$, hence "
        "$\\dot{\\mathcal{V}} \\le -\\eta|s|$ (82): $|s|$ decreases at least at the rate "
        "$\\eta$ until it enters the layer $|s| \\le \\Phi$, which it then cannot leave "
        "(at $|s| = \\Phi$ the same bound holds). The thesis's $\\eta = 10^{12}$ Pa/s is this "
        "reaching rate. This assumes "
        "the ideal actuator $\\dot m = u$; the on/off valves deliver only the orifice flow (24) "
        "in the direction of $u$, so the guarantee holds while the commanded $|u|$ is within "
        "what the open valve delivers.",
    ]
    for s_sign, v_sign, V_dot, bound, m in lyap:
        checks.append(check_equal(
            f"(82) outside the layer, s {'>' if s_sign > 0 else '<'} {'' if s_sign > 0 else '-'}"
            f"Phi, dV {'>' if v_sign > 0 else '<'} 0: s s' = -eta |s| - |s| k |dV|/V "
            f"({'P' if m == p else '2 P_avg - P'}) with s' from smc_law + pressure_rate",
            V_dot, bound))

    # --- the two chambers in the closed loop -----------------------------------------------------
    sample = controller_sample(layout_of("smc"))
    assigned = dict((sym.name, expr) for sym, expr in sample.program.assignments)
    V1 = S.A1 * (S.x + x_inact)
    V2 = S.A2 * (L - S.x + x_inact)
    u1_expected = smc_law(S.p1, sample.p1_d, V1, S.A1 * S.v, eta, phi)
    u2_expected = smc_law(S.p2, sample.p2_d, V2, -S.A2 * S.v, eta, phi)
    f_hat1, F1 = smc_terms(V1, S.A1 * S.v)[1:]
    f_hat2, F2 = smc_terms(V2, -S.A2 * S.v)[1:]
    md += [
        "",
        "**Per chamber.** In the closed loop (`closed_loop.controller_sample('smc')`) chamber 1 "
        "uses $V_1 = A_1(x + x_{inact})$, $\\dot V_1 = A_1 \\dot x$ and chamber 2 its own "
        "$V_2 = A_2(L - x + x_{inact})$, $\\dot V_2 = -A_2\\dot x$, so that",
        eq(r"\hat f_1", tex(sp.simplify(f_hat1)) + r", \qquad F_1 = " + tex(sp.simplify(F1))),
        eq(r"\hat f_2", tex(sp.simplify(f_hat2)) + r", \qquad F_2 = " + tex(sp.simplify(F2))),
        "$\\hat f_1$, $F_1$ are (74), (80) with the dead length ($x \\to x + x_{inact}$); for "
        "chamber 2 the thesis's $x$-form would have the wrong volume and the wrong sign of "
        "$\\dot V$, hence the package writes the terms with each chamber's own volume.",
    ]
    checks += [
        check_equal("closed loop: u1 of controller_sample('smc') equals smc_law(P1, P1D, "
                    "A1 (x + x_inact), A1 v, eta, Phi)", assigned["u1"], u1_expected),
        check_equal("closed loop: u2 of controller_sample('smc') equals smc_law(P2, P2D, "
                    "A2 (L - x + x_inact), -A2 v, eta, Phi)", assigned["u2"], u2_expected),
        Check("chamber 1: f_hat = -k P_avg v/(x + x_inact), F = k P_avg |v|/(x + x_inact) "
              "((74), (80) with the dead length)",
              check_equal("", f_hat1, -k * p_avg * S.v / (S.x + x_inact)).passed
              and check_equal("", F1, k * p_avg * sp.Abs(S.v) / (S.x + x_inact)).passed),
        Check("chamber 2: f_hat = +k P_avg v/(L - x + x_inact), F = k P_avg |v|/(L - x + "
              "x_inact)",
              check_equal("", f_hat2, k * p_avg * S.v / (L - S.x + x_inact)).passed
              and check_equal("", F2, k * p_avg * sp.Abs(S.v) / (L - S.x + x_inact)).passed),
    ]
    return Derivation("6. Sliding-mode pressure control: reaching condition (64)-(87)",
                      "\n".join(md), checks)


if __name__ == "__main__":
    run_as_script(derive)
