"""Components — controllers and valve drivers — declared once and read everywhere.

A user's own component is one file with a ``COMPONENTS`` sequence (see ``examples/``), loaded
with ``--plugin FILE.py`` or installed under the entry-point group ``pneumodel.components``.
"""

from .declare import (
    NAMED_CHAMBER_VALUES,
    NONNEGATIVE,
    POSITIVE,
    Bound,
    ChamberView,
    Constant,
    Controller,
    Driver,
    DriverView,
    Parameter,
    State,
)
from .registry import (
    ENTRY_POINT_GROUP,
    PluginError,
    controllers,
    drivers,
    get_controller,
    get_driver,
    load_plugin,
    load_plugins,
    plugin_paths,
)

__all__ = [
    "NAMED_CHAMBER_VALUES", "NONNEGATIVE", "POSITIVE", "Bound", "ChamberView", "Constant",
    "Controller", "Driver", "DriverView", "Parameter", "State", "ENTRY_POINT_GROUP",
    "PluginError", "controllers", "drivers", "get_controller", "get_driver", "load_plugin",
    "load_plugins", "plugin_paths",
]
