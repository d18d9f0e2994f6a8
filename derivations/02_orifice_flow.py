"""Valve orifice flow (24)-(25): isentropic nozzle, choking, and the package's regularisation."""

import sympy as sp

from pneumodel.derive import Check, Derivation, check_equal, eq, run_as_script
from pneumodel.parameters import load_preset
from pneumodel.symbolic import symbols as S
from pneumodel.symbolic.plant import _psi, orifice_flow, subsonic_flow_function

P = S.P
k, R, T = P["k_gas"], P["r_gas"], P["temperature"]
D = S.DERIVED_DEFINITIONS
r_lin = S.FLOW_LINEAR_RATIO

NAMES = {
    k: "k", R: "R", T: "T", P["c_f"]: "C_f", P["a_valve"]: "A_v", P["p_supply"]: "P_s",
    P["p_atm"]: "P_{atm}", S.psi_lin: r"\psi_{lin}",
}


def tex(expr) -> str:
    return sp.latex(expr, symbol_names=NAMES)


def derive() -> Derivation:
    md: list[str] = []
    checks: list[Check] = []
    r = sp.Symbol("r", positive=True)                 # pressure ratio P_down / P_up
    kappa = sp.Symbol("kappa", positive=True)         # k = 1 + kappa, i.e. k > 1
    p_up, T_t, rho_t, v_t = sp.symbols("P_up T_t rho_t v_t", positive=True)
    c_p = k * R / (k - 1)

    # --- isentropic nozzle from the reservoir (P_up, T) to the throat at P_down ------------------
    T_throat = T * r ** ((k - 1) / k)                 # isentropic: T_t / T = r^((k-1)/k)
    rho_throat = p_up / (R * T) * r ** (1 / k)        # rho_t = rho_0 r^(1/k), rho_0 = P_up/(R T)
    # stagnation enthalpy (10): v^2/2 = c_p (T - T_t), written with T factored out
    v_throat = sp.sqrt(2 * c_p * T * sp.factor_terms(1 - T_throat / T))
    flux = rho_throat * v_throat                      # mass flow per unit effective area
    printed_shape = p_up / sp.sqrt(T) * r ** (1 / k) * sp.sqrt(1 - r ** ((k - 1) / k))
    C2_derived = sp.simplify((flux / printed_shape).subs(k, 1 + kappa)).subs(kappa, k - 1)
    md += [
        "**Isentropic nozzle.** Gas expands isentropically from the reservoir (upstream pressure "
        "$P_{up}$, temperature $T$, at rest) to the valve throat at the downstream pressure; "
        "with $r = P_{down}/P_{up}$ the throat has $T_t = T r^{(k-1)/k}$ and "
        "$\\rho_t = \\frac{P_{up}}{RT} r^{1/k}$, and the stagnation enthalpy (10) gives "
        "$v_t^2/2 = c_p (T - T_t)$ with $c_p = kR/(k-1)$. The mass flow through the effective "
        "area $C_f A_v$ is $C_f A_v \\rho_t v_t$:",
        eq(r"\rho_t v_t", tex(flux)),
        eq("", tex(C2_derived) + r"\, \frac{P_{up}}{\sqrt{T}}\, r^{1/k} \sqrt{1 - r^{(k-1)/k}}"),
        "which is the subsonic branch of (24) with the constant $C_2$ of (25). (Simplified with "
        "$k = 1 + \\kappa$, $\\kappa > 0$, so that $\\sqrt{k-1}$ may be split.)",
    ]
    checks.append(check_equal(
        "C2 from the isentropic nozzle equals DERIVED_DEFINITIONS[C2] = sqrt(2k/(R(k-1)))",
        C2_derived.subs(k, 1 + kappa), D[S.C2].subs(k, 1 + kappa),
    ))

    # --- choking: the flux is largest at P_cr and stays there for lower ratios -------------------
    g = r ** (2 / k) - r ** ((k + 1) / k)             # (r^(1/k) sqrt(1 - r^((k-1)/k)))^2
    crit = sp.solve(sp.diff(g, r), r)
    assert len(crit) == 1
    P_cr_derived = crit[0]
    md += [
        "",
        "**Choking.** The subsonic flux is proportional to "
        "$\\psi(r) = r^{1/k}\\sqrt{1 - r^{(k-1)/k}}$; it vanishes at $r = 1$ and has one maximum "
        "on $(0, 1)$, where $\\frac{d}{dr}\\psi^2 = \\frac{d}{dr}\\left(r^{2/k} - "
        "r^{(k+1)/k}\\right) = 0$. `sympy.solve` gives the critical ratio",
        eq("P_{cr}", tex(P_cr_derived)),
        "At this ratio the throat is sonic; lowering the downstream pressure further cannot "
        "raise the flow (the nozzle is choked), so for $r \\le P_{cr}$ the flow is the maximum "
        "$C_2 \\psi(P_{cr})$:",
    ]
    C1_derived = C2_derived * P_cr_derived ** (1 / k) * sp.sqrt(1 - P_cr_derived ** ((k - 1) / k))
    C1_simplified = sp.simplify(C1_derived.subs(k, 1 + kappa)).subs(kappa, k - 1)
    md += [
        eq("C_1 = C_2\\, \\psi(P_{cr})", tex(C1_simplified)),
        "which is (25). Both branches of (24) therefore meet at $r = P_{cr}$: (24) is continuous.",
    ]
    checks += [
        check_equal("P_cr from d(psi^2)/dr = 0 equals DERIVED_DEFINITIONS[P_cr]",
                    P_cr_derived, D[S.P_cr]),
        check_equal("C1 = C2 psi(P_cr) equals DERIVED_DEFINITIONS[C1] for every k > 1 "
                    "(k = 1 + kappa)", C1_derived.subs(k, 1 + kappa), D[S.C1].subs(k, 1 + kappa)),
    ]

    # --- the package's flow function -------------------------------------------------------------
    psi_pkg = _psi(r)
    (choked, _), (subsonic, _), (linear, _) = psi_pkg.args
    subsonic_prim = subsonic.subs(S.km1_k, D[S.km1_k])
    md += [
        "",
        "**The package's flow function.** `plant._psi` implements $q_m = C_f A_v "
        "\\frac{P_{up}}{\\sqrt T}\\,\\Psi(r)$ with",
        eq(r"\Psi(r)", tex(psi_pkg.subs(S.km1_k, sp.Symbol(r"\frac{k-1}{k}")))),
        "The subsonic branch is written $C_2\\, r / r^{(k-1)/k} \\sqrt{1 - r^{(k-1)/k}}$, one "
        "power per evaluation; for $r > 0$ this is exactly the printed "
        "$C_2 r^{1/k}\\sqrt{1 - r^{(k-1)/k}}$ (`subsonic_flow_function`).",
    ]
    checks += [
        check_equal("subsonic branch of _psi, C2 r / r^((k-1)/k) sqrt(1 - r^((k-1)/k)), equals "
                    "the printed C2 r^(1/k) sqrt(1 - r^((k-1)/k)) (subsonic_flow_function), r > 0",
                    subsonic_flow_function(r), subsonic_prim),
        check_equal("_psi is continuous at r = P_cr: its subsonic branch there equals its choked "
                    "branch C1 (definitions substituted, k = 1 + kappa)",
                    subsonic_prim.subs(r, S.P_cr).subs(D).subs(k, 1 + kappa),
                    choked.subs(D).subs(k, 1 + kappa)),
    ]

    # --- linear regularisation near r = 1 --------------------------------------------------------
    slope = sp.diff(subsonic_flow_function(r), r)
    md += [
        "",
        "**Regularisation at $r \\to 1$.** The subsonic law has an infinite slope at $r = 1$:",
        eq(r"\frac{d}{dr}\left(C_2 r^{1/k}\sqrt{1 - r^{(k-1)/k}}\right)", tex(sp.simplify(slope))),
        "(the square root in the denominator vanishes), which makes the Jacobian of the plant "
        "undefined when a chamber reaches the supply or atmospheric pressure. Above "
        f"$r_{{lin}} = {sp.latex(r_lin)}$ (`FLOW_LINEAR_RATIO`) the package replaces it by the "
        "straight line to zero,",
        eq(r"\Psi_{lin}(r)", tex(linear)),
        eq(r"\psi_{lin}", tex(D[S.psi_lin])),
        "which equals the subsonic law at $r_{lin}$ (so $\\Psi$ stays continuous; only its slope "
        "has a kink there) and is exactly zero at equal pressures.",
    ]
    checks += [
        check_equal("linear segment psi_lin (1 - r)/(1 - r_lin) equals the subsonic law at "
                    "r = r_lin = FLOW_LINEAR_RATIO (psi_lin, C2 substituted)",
                    linear.subs(r, r_lin).subs(D), subsonic_prim.subs(r, r_lin).subs(D)),
        check_equal("linear segment is 0 at r = 1 (no flow at equal pressures)",
                    linear.subs(r, 1), 0),
    ]

    # --- orifice_flow: the signed law ------------------------------------------------------------
    p_lo, dp = sp.symbols("p_lo Delta", positive=True)
    fwd = orifice_flow(p_lo + dp, p_lo)               # upstream is port a
    rev = orifice_flow(p_lo, p_lo + dp)               # flow from b to a
    printed_fwd = P["c_f"] * P["a_valve"] * (p_lo + dp) / sp.sqrt(T) * _psi(p_lo / (p_lo + dp))
    md += [
        "",
        "**Signed flow.** `orifice_flow(p_a, p_b)` is $q_m(p_a, p_b)$ of (24) when "
        "$p_a \\ge p_b$ and $-q_m(p_b, p_a)$ otherwise, so a valve between a chamber and a port "
        "lets gas flow either way and carries no flow at equal pressures.",
    ]
    checks += [
        check_equal("orifice_flow(P_up, P_down) with P_up > P_down equals C_f A_v P_up/sqrt(T) "
                    "Psi(P_down/P_up), i.e. (24) (flow_coeff = C_f A_v/sqrt(T) substituted)",
                    fwd.subs(D), printed_fwd.subs(D)),
        check_equal("orifice_flow is antisymmetric: orifice_flow(b, a) = -orifice_flow(a, b)",
                    rev, -fwd),
    ]

    # --- Table I numbers -------------------------------------------------------------------------
    params = load_preset().parameters.as_dict()
    exact = {P[n]: sp.Rational(repr(v)) for n, v in params.items()}
    c1, c2, pcr = (D[s].subs(exact) for s in (S.C1, S.C2, S.P_cr))
    q_choked = orifice_flow(P["p_supply"], P["p_atm"]).subs(D).subs(exact)
    q_formula = (P["c_f"] * P["a_valve"] * D[S.C1] * P["p_supply"] / sp.sqrt(T)).subs(exact)
    ratio = (P["p_atm"] / P["p_supply"]).subs(exact)
    md += [
        "",
        "**Table I numbers** ($k = 7/5$, $R = 287$ J/(kg K), $T = 294$ K, $C_f = 0.25$, "
        "$A_v = 0.005$ m², $P_s = P_{sum} = 758\\,423$ Pa, $P_{atm} = 101\\,352$ Pa), exact "
        "rationals evaluated at the end:",
        "",
        "| quantity | expression | value |",
        "|---|---|---|",
        f"| $C_1$ | $(25)$ | {float(c1):.6f} |",
        f"| $C_2$ | $(25)$ | {float(c2):.6f} |",
        f"| $P_{{cr}}$ | $(5/6)^{{7/2}}$ | {float(pcr):.5f} |",
        f"| $\\psi_{{lin}}$ | at $r_{{lin}}$ | {float(D[S.psi_lin].subs(exact)):.6f} |",
        f"| $r = P_{{atm}}/P_s$ | ratio of $q_m(P_s, P_{{atm}})$ | {float(ratio):.4f} "
        "$\\le P_{cr}$: choked |",
        f"| $q_m(P_s, P_{{atm}})$ | $C_f A_v C_1 P_s / \\sqrt{{T}}$ | {float(q_choked):.3f} kg/s |",
    ]
    checks.append(check_equal(
        "orifice_flow(P_s, P_atm) at the Table I values (exact rationals) is the choked flow "
        "C_f A_v C1 P_s / sqrt(T)", q_choked, q_formula,
    ))
    return Derivation("2. Valve orifice flow (24)-(25)", "\n".join(md), checks)


if __name__ == "__main__":
    run_as_script(derive)
