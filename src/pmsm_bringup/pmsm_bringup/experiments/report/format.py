"""The report's formatting of numbers, links and comparisons (text only)."""

from __future__ import annotations

import math
from pathlib import Path
from urllib.parse import quote

from ..variants import BASE, LABELS

__all__ = ['fmt', 'ms', 'link', 'versus', 'faster']


def fmt(v, digits: int = 4) -> str:
    """A value for a table: ``digits`` significant digits, 'n/a' for None or not finite,
    yes/no for a bool."""
    if v is None:
        return 'n/a'
    if isinstance(v, bool):
        return 'yes' if v else 'no'
    if isinstance(v, (int, float)):
        if not math.isfinite(v):
            return 'n/a'
        if abs(v) < 1e-9:
            return '0'
        return f'{v:.{digits}g}'
    return str(v)


def ms(v) -> str:
    """Seconds as milliseconds with one decimal ('not settled' for None)."""
    return 'not settled' if v is None else f'{v * 1e3:.1f}'


def link(path: Path, text: str | None = None) -> str:
    """A Markdown link to ``path`` (relative to the report), named ``text`` or its name."""
    return f'[{text or path.name}]({quote(path.as_posix())})'


def versus(a, b, scale: float, unit: str, label: str, other: str = LABELS[BASE]) -> str:
    """``a / b unit: winner by d (x %)`` (None = not settled)."""
    fa = 'not settled' if a is None else f'{a * scale:.4g}'
    fb = 'not settled' if b is None else f'{b * scale:.4g}'
    head = f'{fa} / {fb} {unit}'
    if a is None or b is None:
        if a is None and b is None:
            return head + ': neither'
        return head + f': {other if a is None else label.split(" (")[0]}'
    if a == b:
        return head + ': tie'
    win = label.split(' (')[0] if a < b else other
    d = abs(a - b)
    return head + f': {win} by {d * scale:.3g} {unit} ({100.0 * d / max(a, b):.0f} %)'


def faster(a, b):
    """True if ``a`` is smaller than ``b`` (None = never settled, worst); None if both are."""
    if a is None and b is None:
        return None
    if a is None:
        return False
    if b is None:
        return True
    return bool(a < b)
