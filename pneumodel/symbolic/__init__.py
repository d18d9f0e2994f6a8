"""The one symbolic source of the model (sympy): plant, impedance module, controllers.

Everything numeric (casadi functions, compiled C, the derivation record) is generated from the
expressions built here. Modules: :mod:`.symbols` (every symbol, declared once), :mod:`.plant`
(chapter II), :mod:`.impedance` (III-A), :mod:`.controllers` (III-B..D), :mod:`.closed_loop`
(one controller sample: measurement -> valve modes).
"""
