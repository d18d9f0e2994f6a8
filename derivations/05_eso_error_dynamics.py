"""ADRC stability (43)-(63): scaled ESO error dynamics and the feedback-loop error dynamics."""

import sympy as sp

from pneumodel.derive import Check, Derivation, check_equal, check_matrix_equal, eq, run_as_script
from pneumodel.symbolic.controllers import adrc_law, eso_gains_continuous
from pneumodel.symbolic.layout import gain_symbols

_g = gain_symbols("adrc")
w_o, w_c = _g.omega_o, _g.omega_c
lam = sp.Symbol("lambda")
NAMES = {w_o: r"\omega_o", w_c: r"\omega_c"}


def tex(expr) -> str:
    return sp.latex(expr, symbol_names=NAMES)


def derive() -> Derivation:
    md: list[str] = []
    checks: list[Check] = []
    A = sp.Matrix([[0, 1], [0, 0]])
    C = sp.Matrix([[1, 0]])
    E = sp.Matrix([0, 1])
    b, h, u = sp.symbols("b h u", real=True)
    B = sp.Matrix([b, 0])
    L = sp.Matrix(eso_gains_continuous(w_o))             # the package's gains (35)

    # --- (47): error dynamics of the continuous ESO ----------------------------------------------
    X = sp.Matrix(sp.symbols("x_1 x_2", real=True))     # (P, f)
    Z = sp.Matrix(sp.symbols("z_1 z_2", real=True))
    X_dot = A * X + B * u + E * h                        # (33), h = df/dt
    Z_dot = A * Z + B * u + L * (C * X - C * Z)          # (34), y = C X
    e_dot = X_dot - Z_dot
    md += [
        "**ESO error (43)-(47).** With $X = (P, f)$ obeying (33), $\\dot X = AX + Bu + Eh$ "
        "($h = \\dot f$, $E = (0, 1)^T$), and the observer (34) with the package's gains "
        f"$L = {tex(L)}$, the error $\\tilde e = X - Z$ obeys",
        eq(r"\dot{\tilde e}", r"(A - LC)\tilde e + E h, \qquad A - LC = " + tex(A - L * C)),
        "independently of $u$ (the same $B$ enters plant and observer).",
    ]
    checks.append(check_matrix_equal(
        "(47): d/dt (X - Z) from (33) and (34) with L = eso_gains_continuous equals "
        "(A - L C)(X - Z) + E h", e_dot, (A - L * C) * (X - Z) + E * h))

    # --- (48)-(53): scaling ---------------------------------------------------------------------
    Lam = sp.diag(1 / w_o, 1)
    A_scaled = sp.simplify(Lam.inv() * (A - L * C) * Lam)
    A_z = sp.Matrix([[-2, 1], [-1, 0]])
    A_z_pkg = A_scaled / w_o                                # A_z from the package's gains
    assert sp.simplify(Lam.inv() * E - E) == sp.zeros(2, 1)  # Lambda^-1 E = E
    charpoly = A_z_pkg.charpoly(lam).as_expr()
    eigen = A_z_pkg.eigenvals()
    md += [
        "",
        "**Scaling (48)-(52).** With $\\tilde e = \\Lambda \\xi$, "
        f"$\\Lambda = {tex(Lam)}$ (49), (50) becomes "
        "$\\dot\\xi = \\Lambda^{-1}(A - LC)\\Lambda\\,\\xi + \\Lambda^{-1} E h$ where",
        eq(r"\Lambda^{-1}(A - LC)\Lambda", tex(A_scaled) + r" = \omega_o A_z, \qquad A_z = "
           + tex(A_z)),
        "and $\\Lambda^{-1}E = E$. Multiplying by $\\epsilon = 1/\\omega_o$ gives (51), "
        "$\\epsilon\\dot\\xi = A_z \\xi + \\epsilon E h$.",
        "",
        "**Eigenvalues (53).** ",
        eq(r"\det(\lambda I - A_z)", tex(charpoly) + " = " + tex(sp.factor(charpoly))),
        "so both eigenvalues are $-1$ "
        f"(`eigenvals`: {', '.join(f'{k}: multiplicity {v}' for k, v in sorted(eigen.items()))})"
        ": $A_z$ is Hurwitz and invertible, and the unforced error decays like "
        "$e^{-\\omega_o t}$ (times a polynomial in $t$). With $h$ bounded the error is bounded "
        "and shrinks as $\\omega_o$ grows.",
    ]
    checks += [
        check_matrix_equal("(52): Lambda^-1 (A - L C) Lambda with L = eso_gains_continuous equals "
                       "w_o A_z, A_z = [[-2, 1], [-1, 0]]", A_scaled, w_o * A_z),
        check_equal("(53): the characteristic polynomial of A_z = Lambda^-1 (A - L C) Lambda / w_o "
                    "(package gains) is (lambda + 1)^2: both eigenvalues -1",
                    charpoly, (lam + 1) ** 2),
    ]

    # --- (54)-(63): feedback loop -----------------------------------------------------------------
    p, p_d, f = sp.symbols("P P_D f", real=True)
    e1t, e2t = sp.symbols(r"\tilde{e}_1 \tilde{e}_2", real=True)
    u_adrc = adrc_law(p - e1t, f - e2t, p_d, w_c, b)    # z1 = P - e1~ (44), z2 = f - e2~ (45)
    e_dot_fb = b * u_adrc + f                            # (55): e' = P' (P_D constant), b_hat = b
    e = p - p_d
    K_f = sp.Matrix([[w_c, 1]])
    md += [
        "",
        "**Feedback loop (54)-(63).** The tracking error $e = P - P_D$ (54) with $P_D$ held "
        "constant obeys $\\dot e = b u + f$ (55)-(56). With the package's ADRC law "
        "`adrc_law(z1, z2, P_D, w_c, b_hat)`,",
        eq("u", tex(adrc_law(sp.Symbol("z_1"), sp.Symbol("z_2"), p_d, w_c, sp.Symbol(r"\hat{b}")))),
        "$\\hat b = b$ and the ESO estimates $z_1 = P - \\tilde e_1$, $z_2 = f - \\tilde e_2$ "
        "(44)-(45):",
        eq(r"\dot e", tex(sp.collect(sp.expand(e_dot_fb), w_c))),
        "i.e. $\\dot e = A_f e + K_f \\tilde e$ (61)-(62) with $A_f = -\\omega_c$ (63) and "
        f"$K_f = {tex(K_f)}$ (60). With perfect estimation ($\\tilde e = 0$) the loop is "
        "$\\dot e = -\\omega_c e$: the pressure error decays with the controller bandwidth, and "
        "with the ESO error decaying as shown above the cascade is stable. (The thesis's "
        "$k_p$ is $\\omega_c$.)",
    ]
    checks += [
        check_equal("(61)-(63): with b_hat = b and z = (P - e1~, f - e2~), e' = b adrc_law(...) "
                    "+ f equals -w_c e + K_f e~, K_f = [w_c, 1]",
                    e_dot_fb, -w_c * e + (K_f * sp.Matrix([e1t, e2t]))[0]),
        check_equal("perfect estimation (z1 = P, z2 = f, b_hat = b): e' = b adrc_law(P, f, P_D, "
                    "w_c, b) + f equals -w_c (P - P_D)",
                    b * adrc_law(p, f, p_d, w_c, b) + f, -w_c * e),
    ]
    return Derivation("5. ESO and ADRC error dynamics (43)-(63)", "\n".join(md), checks)


if __name__ == "__main__":
    run_as_script(derive)
