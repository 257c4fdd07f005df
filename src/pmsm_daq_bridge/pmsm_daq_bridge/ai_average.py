"""The bridge's analog-input reading: the average of a period's samples of a clocked AI task.

The USB-6008's analog input has a sample clock (hardware-timed, buffered, up to 10 kS/s); its
analog output has none (software-timed, on demand). So the bridge runs the AI task
continuously at ``N`` samples per loop period (``ai_oversample``, rate ``N * rate_hz``) and
reads, once a period, every sample that arrived since the last read; the reading is the mean
of the last ``N`` of them::

    v[k] = (1 / N) sum_{j=0}^{N-1} v_ai(t_k - j ts / N)

Against one on-demand sample this is

* less noise: white noise of standard deviation ``s`` per sample gives ``s / sqrt(N)``;
* less aliasing: the mean is a moving-average (boxcar) filter over one period, whose response
  ``|sin(pi f ts) / (N sin(pi f ts / N))|`` is zero at every multiple of the loop rate, the
  frequencies that would alias onto 0 Hz (mains hum, the inverter's ripple, the speed signal's
  own ripple above the loop's Nyquist frequency are attenuated instead of folded down);
* but a delay: the mean is centred ``(N - 1) / (2 N) ts`` before the read (almost half a
  period: 4.5 ms at 100 Hz and N = 10). For the loop it adds to the I/O delay like any other,
  so it belongs in the drive profile's delay budget (``timing.io_delay_s``).

``N <= 1`` is one on-demand sample (no clock, no delay of its own). rclpy-free.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = ['period_mean', 'average_delay', 'ai_clock_rate']


def period_mean(samples: Sequence[float] | np.ndarray, n: int) -> tuple[float, int]:
    """Mean of the last ``n`` (>= 1) of ``samples`` [V] (all of them if fewer): ``(mean,
    count)``; ``(nan, 0)`` for none."""
    if n < 1:
        raise ValueError(f'n must be >= 1, got {n}')
    a = np.asarray(samples, dtype=float).ravel()
    if a.size == 0:
        return math.nan, 0
    tail = a[-n:]
    return float(tail.mean()), int(tail.size)


def average_delay(n: int, ts: float) -> float:
    """Delay of the period mean of ``n`` equally spaced samples ending at the read:
    ``(n - 1) / (2 n) ts`` [s] (0 for one sample)."""
    n = max(int(n), 1)
    return (n - 1) / (2.0 * n) * float(ts)


def ai_clock_rate(n: int, rate_hz: float) -> float:
    """The AI task's sample clock for ``n`` samples per loop period [S/s] (0: on demand)."""
    return float(n) * float(rate_hz) if n > 1 else 0.0
