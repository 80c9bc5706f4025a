"""CSV cells that a spreadsheet will not run (formula injection).

A spreadsheet treats a cell that begins with ``=``, ``+``, ``-``, ``@``, a tab or a carriage
return as a formula (OWASP, "CSV Injection"). Exported *text* cells that begin so (a
robot id such as ``-cmd``, a phase label) get a leading apostrophe, which spreadsheets
show as text and do not evaluate. Numbers are written by the number formatter, never as
text, so ``-0.5`` stays a number (the recording CSV contract is unchanged).
"""

from __future__ import annotations

from typing import Any

FORMULA_START = ("=", "+", "-", "@", "\t", "\r")


def neutralise(cell: Any) -> Any:
    """``cell`` with a leading ``'`` if it is text that a spreadsheet would evaluate."""
    if isinstance(cell, str) and cell.startswith(FORMULA_START):
        return "'" + cell
    return cell
