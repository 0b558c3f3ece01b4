"""Table cells of the study scripts' Markdown tables, one formatter for all of them."""

from __future__ import annotations

__all__ = ["cell"]


def cell(value) -> str:
    """``value`` as a table cell: '' for None, yes/no, floats to 4 significant digits (nan and inf
    as such), lists element by element."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list):
        return "[" + ", ".join(cell(x) for x in value) + "]"
    return str(value)
