"""What reports and figures show for a component: its label and line style, read from the
declarations (:mod:`pneumodel.components`), so a plugin controller appears like a built-in."""

from __future__ import annotations

from typing import Any

from ..components.registry import controllers

#: Line styles for controllers that declare none, in registry order after the declared ones.
_FALLBACK = ({"color": "C3", "lw": 1.2}, {"color": "C4", "lw": 1.2, "ls": "-."},
             {"color": "C5", "lw": 1.2, "ls": ":"}, {"color": "C6", "lw": 1.2},
             {"color": "C7", "lw": 1.2, "ls": "--"}, {"color": "C8", "lw": 1.2})


def label(controller: str) -> str:
    """The controller's declared label (e.g. "ADRC")."""
    return controllers()[controller].label


def line_style(controller: str) -> dict[str, Any]:
    """matplotlib line properties of ``controller`` (color, lw, ls, alpha)."""
    table = controllers()
    style = dict(table[controller].style)
    if "color" not in style:
        undeclared = [n for n, c in table.items() if "color" not in c.style]
        style = {**_FALLBACK[undeclared.index(controller) % len(_FALLBACK)], **style}
    return style


def color(controller: str) -> str:
    """The controller's line colour."""
    return line_style(controller)["color"]


def thesis_controllers() -> tuple[str, ...]:
    """The controllers whose declarations carry the thesis's published results (chapter IV
    compares them), in registry order."""
    return tuple(n for n, c in controllers().items() if c.reference_results)


def reference_result(controller: str, key: str, default: Any = None) -> Any:
    """A number the thesis publishes for ``controller`` (see the declarations)."""
    return controllers()[controller].reference_results.get(key, default)
