"""Aligned plain-text tables for people (the CLI's default output)."""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence


def fmt(value, digits: int = 4) -> str:
    if value is None:
        return "—"
    if isinstance(value, str):
        return value
    if isinstance(value, bool | numbers.Integral):
        return str(int(value))
    value = float(value)
    if math.isnan(value):
        return "—"
    if math.isinf(value):
        return "∞" if value > 0 else "-∞"
    if value != 0 and (abs(value) >= 1e5 or abs(value) < 10 ** -(digits - 1)):
        return f"{value:.{digits - 1}e}"
    return f"{value:.{digits}f}"


def table(header: Sequence[str], rows: Sequence[Sequence], digits: int = 4) -> str:
    """Text left-aligned, numbers right-aligned, a rule under the header."""
    cells = [list(header)] + [[fmt(v, digits) for v in row] for row in rows]
    numeric = [
        c > 0 and all(not isinstance(row[c], str) for row in rows) for c in range(len(header))
    ]
    widths = [max(len(r[c]) for r in cells) for c in range(len(header))]
    lines = []
    for index, row in enumerate(cells):
        parts = [
            row[c].rjust(widths[c]) if numeric[c] else row[c].ljust(widths[c])
            for c in range(len(row))
        ]
        lines.append("  ".join(parts).rstrip())
        if index == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)
