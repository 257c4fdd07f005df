"""Percentiles of a loop's timing window, cheap enough for a 1 kHz loop's process.

:func:`percentiles` gives what ``np.percentile(x, q)`` gives with its default (linear)
method, from one sort. For a window of 1000 periods that is 10-20 us here against
100-150 us for ``np.percentile`` (whose per-call overhead dominates at this size), and both
hold the GIL: a node's ``~/status`` or ``~/state`` row computes them beside, or inside, the
loop thread. rclpy-free.
"""

from __future__ import annotations

import numpy as np

__all__ = ['percentiles']


def percentiles(x: np.ndarray, q: tuple[float, ...]) -> list[float]:
    """``np.percentile(x, q)`` (linear method) of a non-empty 1-D array without NaN."""
    v = np.sort(np.asarray(x, dtype=float))
    n = v.size
    if n == 0:
        raise ValueError('percentiles of an empty array')
    out = []
    for qq in q:
        h = (n - 1) * float(qq) / 100.0
        lo = int(h)
        hi = min(lo + 1, n - 1)
        out.append(float(v[lo] + (h - lo) * (v[hi] - v[lo])))
    return out
