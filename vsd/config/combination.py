"""Control signals as an engineer writes them: ``gap1 - gap6``, ``0.5*a + 0.5 b``."""

from __future__ import annotations

import math
import re

_TERM = re.compile(r"\s*([+-]?)\s*(?:(\d+(?:\.\d*)?|\.\d+)\s*\*?\s*)?([A-Za-z_][A-Za-z0-9_]*)")


def parse_combination(text: str, signals: list[str]) -> dict[str, float]:
    """``gap1 - gap6`` or ``0.5*a + 0.5 b`` → {signal: coefficient}."""
    out: dict[str, float] = {}
    position, text = 0, str(text).strip()
    while position < len(text):
        match = _TERM.match(text, position)
        if not match or (out and not match.group(1)):
            raise ValueError(f"cannot read {text[position:]!r}: expected '+ a', '- 0.5*b'")
        sign, number, name = match.groups()
        if name not in signals:
            raise ValueError(f"{name!r} is not a sensor signal")
        coefficient = float(number) if number else 1.0
        if not math.isfinite(coefficient):
            raise ValueError(f"{number[:20]}… is not a finite coefficient")
        out[name] = out.get(name, 0.0) + (-coefficient if sign == "-" else coefficient)
        position = match.end()
        while position < len(text) and text[position] == " ":
            position += 1
    if not out:
        raise ValueError("empty combination")
    return out
