"""Gain tuning: job files, the exact objective on the hybrid simulation, a derivative-free
baseline, and (separately) the smoothed surrogate for gradient-based tuning.

Modules: :mod:`~pneumodel.tuning.jobs` (TOML job files, validated),
:mod:`~pneumodel.tuning.objective` (the exact cost J of a gain set, by simulation),
:mod:`~pneumodel.tuning.baseline` (Nelder-Mead on J).
"""
