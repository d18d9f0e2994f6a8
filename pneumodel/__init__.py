"""pneumodel: pneumatic servo and impedance control from one symbolic model.

Pipeline: :mod:`pneumodel.symbolic` (sympy equations) -> :mod:`pneumodel.codegen` (casadi,
compiled C) -> :mod:`pneumodel.simulation` -> :mod:`pneumodel.metrics` -> :mod:`pneumodel.report`
-> :mod:`pneumodel.cli`.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("pneumodel")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.1.0"

__all__ = ["__version__"]
