"""Code generation: sympy -> casadi SX (:mod:`.sympy_to_casadi`), the closed-loop casadi
functions (:mod:`.functions`), and C generation / compilation / caching (:mod:`.compile`)."""
