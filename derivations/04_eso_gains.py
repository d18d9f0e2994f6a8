"""ESO gains (35) by pole placement, and the sampled (exact-ZOH current) observer of the package."""

import sympy as sp

from pneumodel.derive import Check, Derivation, check_equal, check_matrix_equal, eq, run_as_script
from pneumodel.symbolic import symbols as S
from pneumodel.symbolic.controllers import eso_gains_continuous, eso_gains_discrete, eso_update
from pneumodel.symbolic.layout import gain_symbols

w, Ts = gain_symbols("adrc").omega_o, S.T_s
s_, z_ = sp.symbols("s z")
l1, l2 = sp.symbols("l_1 l_2", real=True)
b = sp.Symbol("b", positive=True)
NAMES = {w: r"\omega_o", Ts: "T"}


def tex(expr) -> str:
    return sp.latex(expr, symbol_names=NAMES)


def derive() -> Derivation:
    md: list[str] = []
    checks: list[Check] = []
    A = sp.Matrix([[0, 1], [0, 0]])
    B = sp.Matrix([b, 0])
    C = sp.Matrix([[1, 0]])
    Lv = sp.Matrix([l1, l2])
    I2 = sp.eye(2)

    # --- continuous observer (34)-(35) -----------------------------------------------------------
    char_c = sp.expand((s_ * I2 - (A - Lv * C)).det())
    target_c = sp.expand((s_ + w) ** 2)
    sol_c = sp.solve(sp.Poly(char_c - target_c, s_).all_coeffs(), [l1, l2], dict=True)
    assert len(sol_c) == 1
    L_c = sp.Matrix([sol_c[0][l1], sol_c[0][l2]])
    binomial = sp.Matrix([sp.factorial(2) / (sp.factorial(i) * sp.factorial(2 - i)) * w**i
                          for i in (1, 2)])
    md += [
        "**Continuous ESO (33)-(35).** For the first-order plant $\\dot P = b u + f$ the extended "
        "state is $X = (P, f)$ with $A = " + tex(A) + "$, $B = " + tex(B) + "$, $C = " + tex(C)
        + "$. The observer (34) has the error matrix $A - LC$ with",
        eq(r"\det\left(sI - (A - LC)\right)", tex(char_c)),
        "Matching the coefficients with the desired "
        "$(s + \\omega_o)^2 = " + tex(target_c) + "$ gives",
        eq("L", tex(L_c)),
        "the binomial rule (35) $l_i = \\frac{(r+1)!}{i!(r+1-i)!}\\omega_o^i$ with $r = 1$.",
    ]
    L_pkg = sp.Matrix(eso_gains_continuous(w))
    checks += [
        check_matrix_equal("(35): L from det(sI - (A - LC)) = (s + w_o)^2 equals "
                       "controllers.eso_gains_continuous", L_c, L_pkg),
        check_matrix_equal("(35): the binomial formula l_i = (r+1)!/(i!(r+1-i)!) w_o^i, r = 1, "
                       "equals eso_gains_continuous", binomial, L_pkg),
    ]

    # --- sampled observer ------------------------------------------------------------------------
    tau = sp.Symbol("tau", positive=True)
    Phi = (A * Ts).exp()
    Gamma = ((A * tau).exp() * B).applyfunc(lambda e: sp.integrate(e, (tau, 0, Ts)))
    md += [
        "",
        "**Sampled observer.** The controller runs at period $T$ with the valve command held "
        "(zero-order hold). Over one period the extended model with $f$ held constant is exactly",
        eq(r"\Phi = e^{AT}", tex(Phi)),
        eq(r"\Gamma = \int_0^T e^{A\tau} B \, d\tau", tex(Gamma)),
        "The package uses the *current* observer: predict with the model, then correct with the "
        "pressure measured at the new sample,",
        eq(r"Z^-_{k+1}", r"\Phi Z_k + \Gamma u_k, \qquad "
           r"Z_{k+1} = Z^-_{k+1} + L\,(y_{k+1} - C Z^-_{k+1})"),
    ]

    # The error e = X - Z of this recursion, for the true system X_{k+1} = Phi X_k + Gamma u_k:
    X = sp.Matrix(sp.symbols("X_1 X_2", real=True))
    Z = sp.Matrix(sp.symbols("z_1 z_2", real=True))
    u = sp.Symbol("u", real=True)
    X_next = Phi * X + Gamma * u
    Z_pred = Phi * Z + Gamma * u
    Z_next = Z_pred + Lv * (C * X_next - C * Z_pred)
    err_next = sp.expand(X_next - Z_next)
    M_err = err_next.jacobian(X)
    expected = (I2 - Lv * C) * Phi
    assert (err_next - M_err * (X - Z)).expand() == sp.zeros(2, 1)   # linear in X - Z only
    assert (M_err - expected).expand() == sp.zeros(2, 2)
    char_d = sp.expand((z_ * I2 - M_err).det())
    beta_s = sp.Symbol("beta", positive=True)
    beta = sp.exp(-w * Ts)
    sol_d = sp.solve(sp.Poly(char_d - sp.expand((z_ - beta_s) ** 2), z_).all_coeffs(),
                     [l1, l2], dict=True)
    assert len(sol_d) == 1
    L_beta = sp.Matrix([sp.expand(sol_d[0][l1]), sp.factor(sol_d[0][l2])])
    L_d = L_beta.subs(beta_s, beta)
    target_d = sp.expand((z_ - beta) ** 2)
    md += [
        "",
        "With the true extended state obeying the same model ($f$ constant over the period), "
        "the estimation error $\\tilde e = X - Z$ obeys $\\tilde e_{k+1} = (I - LC)\\Phi\\,"
        "\\tilde e_k$ (the input cancels when $\\hat b = b$):",
        eq(r"(I - LC)\Phi", tex(M_err)),
        eq(r"\det\left(zI - (I - LC)\Phi\right)", tex(sp.collect(char_d, z_))),
        "The continuous poles $s = -\\omega_o$ map to $z = \\beta = e^{-\\omega_o T}$; matching "
        "with $(z - \\beta)^2$ gives",
        eq("l_1", tex(L_beta[0])),
        eq("l_2", tex(L_beta[1])),
        "with $\\beta = e^{-\\omega_o T}$. Since $0 < \\beta < 1$ for every "
        "$\\omega_o T > 0$, this observer is stable at any sample time, unlike a forward-Euler "
        "discretisation of (34), which needs $\\omega_o T < 2$.",
    ]
    L_d_pkg = sp.Matrix(eso_gains_discrete(w, Ts))
    checks += [
        check_matrix_equal("gains from det(zI - (I - LC) Phi) = (z - exp(-w_o T))^2 equal "
                       "controllers.eso_gains_discrete", L_d, L_d_pkg),
        check_equal("with eso_gains_discrete, the characteristic polynomial of (I - LC) Phi is "
                    "(z - exp(-w_o T))^2",
                    char_d.subs({l1: L_d_pkg[0], l2: L_d_pkg[1]}), target_d),
    ]

    # --- the continuous limit --------------------------------------------------------------------
    lim = sp.Matrix([sp.limit(g / Ts, Ts, 0) for g in L_d_pkg])
    md += [
        "",
        "**Continuous limit.** A discrete gain acts once per period, so it corresponds to "
        "$T$ times a continuous gain; as $T \\to 0$,",
        eq(r"\lim_{T \to 0} \frac{1}{T}\begin{bmatrix} l_1 \\ l_2 \end{bmatrix}", tex(lim)),
        "the gains (35) of the continuous observer.",
    ]
    checks.append(check_matrix_equal(
        "lim_{T->0} eso_gains_discrete / T equals eso_gains_continuous = [2 w_o, w_o^2]",
        lim, L_pkg))

    # --- what eso_update computes ----------------------------------------------------------------
    y = sp.Symbol("y", real=True)
    b_hat = sp.Symbol("bhat", positive=True)
    Gamma_hat = Gamma.subs(b, b_hat)
    Z_pred_hat = Phi * Z + Gamma_hat * u
    Z_next_matrix = Z_pred_hat + Lv * (y - (C * Z_pred_hat)[0])
    Z_next_pkg = sp.Matrix(eso_update(Z[0], Z[1], u, y, b_hat, l1, l2, Ts))
    # and the estimation error it produces on the true system, with b_hat = b
    e_pkg = sp.expand(X_next - sp.Matrix(eso_update(Z[0], Z[1], u, (C * X_next)[0], b, l1, l2, Ts)))
    md += [
        "",
        "**The package's update.** `eso_update(z1, z2, u_prev, y, b_hat, l1, l2, T)` computes",
        eq(r"z_1^-", tex(Z_pred_hat[0].subs(b_hat, sp.Symbol(r"\hat{b}")))),
        eq(r"(z_1, z_2)_{k+1}", r"\left(z_1^- + l_1 (y - z_1^-),\ z_2 + l_2 (y - z_1^-)\right)"),
        "which is the matrix recursion above entry by entry, with $\\hat b$ in $\\Gamma$.",
    ]
    checks += [
        check_matrix_equal("controllers.eso_update equals Z+ = Phi Z + Gamma u + L (y - C(Phi Z + "
                       "Gamma u)) with Gamma = [b_hat T, 0]", Z_next_matrix, Z_next_pkg),
        check_matrix_equal("with b_hat = b, the error X_{k+1} - eso_update(...) equals "
                       "(I - L C) Phi (X_k - Z_k)", e_pkg, expected * (X - Z)),
    ]
    return Derivation("4. ESO gains (35) and the sampled observer", "\n".join(md), checks)


if __name__ == "__main__":
    run_as_script(derive)
