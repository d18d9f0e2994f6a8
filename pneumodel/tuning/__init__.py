"""Gain tuning against tracking error and valve switching, judged on the exact hybrid model.

Modules: :mod:`~pneumodel.tuning.jobs` (TOML job files, validated),
:mod:`~pneumodel.tuning.objective` (the exact cost J of a gain set, by simulation),
:mod:`~pneumodel.tuning.surrogate` (the smoothed surrogate with exact forward-sensitivity
gradients, from the same symbolic source), :mod:`~pneumodel.tuning.gradient` (IPOPT with
L-BFGS on the surrogate, continuation in the smoothing width, best stage by exact J),
:mod:`~pneumodel.tuning.baseline` (Nelder-Mead on J), :mod:`~pneumodel.tuning.run`
(`pneumodel tune`: both methods and result.json).
"""
