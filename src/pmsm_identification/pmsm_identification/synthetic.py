"""Synthetic measurement records for tests and benchmarks: the ZOH-sampled plant with the DAQ's
12-bit converters and additive sensor noise.

The command goes through the analog output quantizer (``bits`` over ``ao_range`` [V]), the
plant ``num/den`` (command [V] -> speed [rad/s]) is simulated from rest at ``u[0]``, then noise
of ``noise_v`` [speed volts, std] is added and the analog input quantizer (``bits`` over
``ai_range`` speed volts) is applied, where speed volts = speed / ``speed_per_volt``::

    uq = q(u; ao)     y = spv q(G(uq) / spv + n; ai)     n ~ N(0, noise_v^2)
"""

from __future__ import annotations

import math

import numpy as np

from .nls import simulate_tf

__all__ = ['TABLE1_NUM_V', 'TABLE1_DEN', 'table1_tf', 'quantize', 'measure']

# Paper Table 1 / eq. (3), command volts -> speed volts.
TABLE1_NUM_V = (2.144e4,)
TABLE1_DEN = (1.0, 92.0, 2.2044e4)


def table1_tf(speed_per_volt: float = 10.0 * math.pi) -> tuple[np.ndarray, np.ndarray]:
    """Table 1 model in topic units (rad/s per V)."""
    return np.asarray(TABLE1_NUM_V) * speed_per_volt, np.asarray(TABLE1_DEN)


def quantize(x: np.ndarray, lo: float, hi: float, bits: int = 12) -> np.ndarray:
    """Uniform ``bits``-bit quantizer over ``[lo, hi]`` (clipped)."""
    q = (hi - lo) / (2 ** bits - 1)
    return lo + np.round((np.clip(x, lo, hi) - lo) / q) * q


def measure(num, den, u, ts: float, noise_v: float = 0.01, bits: int | None = 12,
            speed_per_volt: float = 10.0 * math.pi, ao_range=(0.0, 5.0),
            ai_range=(-10.0, 10.0), delay: int = 0,
            rng: np.random.Generator | None = None) -> np.ndarray:
    """Measured speed [rad/s] of ``num/den`` driven by ``u`` [V] (see module docstring)."""
    rng = np.random.default_rng(0) if rng is None else rng
    u = np.asarray(u, float)
    uq = quantize(u, *ao_range, bits) if bits else u
    yv = simulate_tf(num, den, ts, uq, delay) / speed_per_volt
    yv = yv + noise_v * rng.standard_normal(yv.size)
    if bits:
        yv = quantize(yv, *ai_range, bits)
    return yv * speed_per_volt
