"""What every bench group shares: figure records, timing of a callable, the machine's load."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from typing import Any

__all__ = ['fig', 'best_time', 'median_time', 'load_note']


def fig(value, unit: str, note: str) -> dict:
    """One figure of ``bench/results.json``: ``{'value', 'unit', 'note'}``."""
    return {'value': float(value), 'unit': unit, 'note': note}


def best_time(fn: Callable[[], Any], repeat: int = 5) -> float:
    """The fastest of ``repeat`` calls of ``fn`` [s] (the least disturbed by other load)."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def median_time(fn: Callable[[], Any], repeat: int) -> tuple[float, Any]:
    """The median of ``repeat`` calls of ``fn`` [s], and the last call's result."""
    import numpy as np

    ts, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), out


def load_note() -> str:
    """The load average (1, 5, 15 min) and the core count, for a figure's note."""
    a, b, c = os.getloadavg()
    return f'load avg {a:.1f}/{b:.1f}/{c:.1f} on {os.cpu_count()} cores'
