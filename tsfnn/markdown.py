"""Markdown tables, the one way tsfnn writes them (report.md, verdicts.md, the experiments' and benchmarks' tables).

Text a user wrote (case names, labels, descriptions) lands in these tables, so every cell is escaped: a ``|`` would
end the cell, a newline the row, and raw HTML would pass into a rendered page. A cell that is Markdown already (a
link, a code span tsfnn made) is given as :class:`Raw` and written as it is.
"""

from __future__ import annotations

import html
from typing import Any, Callable, Iterable, Sequence

__all__ = ["Raw", "code", "escape", "table"]


class Raw(str):
    """A cell that is Markdown already (a link, a code span) and is written as it is."""


def escape(text: Any) -> str:
    """``text`` as the inline Markdown of one table cell: HTML escaped, ``|`` and backslashes escaped, line breaks
    and tabs as spaces."""
    s = html.escape(str(text), quote=False).replace("\\", "\\\\").replace("|", "\\|")
    return " ".join(s.split()) if any(c in s for c in "\r\n\t") else s


def code(text: Any) -> Raw:
    """``text`` as a code span (a column name, a case id); a ``|`` in it is still escaped, as tables need."""
    s = " ".join(str(text).split()).replace("|", "\\|")
    fence = "``" if "`" in s else "`"
    return Raw(f"{fence}{s}{fence}" if fence == "`" else f"{fence} {s} {fence}")


def _cell(value: Any, fmt: Callable[[Any], str]) -> str:
    if isinstance(value, Raw):
        return str(value)
    if isinstance(value, str):
        return escape(value)
    return escape(fmt(value))


def table(
    header: Sequence[Any],
    rows: Iterable[Sequence[Any]],
    *,
    align: str | None = None,
    fmt: Callable[[Any], str] = str,
) -> list[str]:
    """The lines of a Markdown table.

    Parameters
    ----------
    header
        The column titles (escaped like any cell; give :class:`Raw` or :func:`code` for Markdown).
    rows
        One sequence of cells per row, each as long as ``header``. A ``str`` cell is escaped, a :class:`Raw` one
        written as it is, anything else formatted with ``fmt`` and then escaped.
    align
        One letter per column, ``l``, ``r`` or ``c`` (default: no alignment, ``---``).
    fmt
        How a cell that is not a string becomes text (default ``str``).

    Returns
    -------
    list of str
        The header line, the separator line and one line per row, without newlines.

    Examples
    --------
    >>> table(["case", "Wk (m/s^2)"], [["a|b", 1.5]])
    ['| case | Wk (m/s^2) |', '|---|---|', '| a\\\\|b | 1.5 |']
    """
    width = len(header)
    if align is not None and len(align) != width:
        raise ValueError(f"align has {len(align)} letters for {width} columns")
    rule = {"l": ":---", "r": "---:", "c": ":---:"}
    lines = ["| " + " | ".join(_cell(h, str) for h in header) + " |"]
    lines.append("|" + "|".join(rule[a] for a in align) + "|" if align else "|" + "|".join("---" for _ in header) + "|")
    for i, row in enumerate(rows):
        cells = list(row)
        if len(cells) != width:
            raise ValueError(f"row {i} has {len(cells)} cells for {width} columns")
        lines.append("| " + " | ".join(_cell(v, fmt) for v in cells) + " |")
    return lines
