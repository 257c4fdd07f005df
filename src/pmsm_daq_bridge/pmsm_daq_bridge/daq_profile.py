"""Converter profile of the NI USB-6008: DAC clamp and quantization, ADC quantization.

A ``b``-bit converter over ``[lo, hi]`` has ``2**b`` codes; a value ``v`` maps to::

    code = clip(round((v - lo) / lsb), 0, 2**b - 1),    v_q = lo + code * lsb

The unipolar DAC spans its range end to end, ``lsb = (hi - lo) / (2**b - 1)``, so 0 V and
``hi`` are both exact; the bipolar ADC has ``lsb = (hi - lo) / 2**b`` with code ``2**(b-1)`` at
0 V (two's-complement style, top code ``hi - lsb``), so a motor at rest reads exactly 0. The
USB-6008 analog output is 12 bit over 0..5 V (lsb = 1.221 mV), its differential analog input
12 bit over +-10 V (lsb = 4.883 mV). ``dac`` clamps to the output range first (and reports
which samples were clamped); each stage (clamp, output quantization, input quantization) can be
switched off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

__all__ = ['DaqProfile', 'USB6008', 'IDEAL', 'quantize', 'dac', 'adc']


def quantize(v, lo: float, hi: float, bits: int, end_to_end: bool = True) -> np.ndarray:
    """Round ``v`` to the nearest code of a ``bits``-bit converter over ``[lo, hi]`` [V].

    ``end_to_end``: step ``(hi - lo) / (2**bits - 1)`` (both ends exact), else
    ``(hi - lo) / 2**bits`` (the middle exact). Values outside saturate at the end codes.
    """
    if not (bits >= 1 and hi > lo):
        raise ValueError(f'need bits >= 1 and hi > lo, got bits={bits}, [{lo}, {hi}]')
    lsb = (hi - lo) / (2**bits - 1 if end_to_end else 2**bits)
    code = np.clip(np.rint((np.asarray(v, dtype=float) - lo) / lsb), 0, 2**bits - 1)
    return lo + code * lsb


@dataclass(frozen=True)
class DaqProfile:
    """Analog output (command) and analog input (speed signal) converter model.

    Parameters
    ----------
    ao_min, ao_max : float [V]
        Analog output range; commands are clamped to it when ``ao_clamp``.
    ao_bits : int
        DAC resolution; output quantized when ``ao_quantize``.
    ai_min, ai_max : float [V]
        Analog input range; readings saturate at its ends when ``ai_quantize``.
    ai_bits : int
        ADC resolution.
    """

    ao_min: float = 0.0
    ao_max: float = 5.0
    ao_bits: int = 12
    ai_min: float = -10.0
    ai_max: float = 10.0
    ai_bits: int = 12
    ao_clamp: bool = True
    ao_quantize: bool = True
    ai_quantize: bool = True

    def __post_init__(self) -> None:
        for name in ('ao_min', 'ao_max', 'ai_min', 'ai_max'):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f'{name} must be finite')
        if not self.ao_max > self.ao_min:
            raise ValueError(f'ao_max ({self.ao_max}) must exceed ao_min ({self.ao_min})')
        if not self.ai_max > self.ai_min:
            raise ValueError(f'ai_max ({self.ai_max}) must exceed ai_min ({self.ai_min})')
        if not (1 <= self.ao_bits <= 32 and 1 <= self.ai_bits <= 32):
            raise ValueError('converter resolutions must be 1..32 bits')

    @property
    def ao_lsb(self) -> float:
        """DAC step [V]."""
        return (self.ao_max - self.ao_min) / (2**self.ao_bits - 1)

    @property
    def ai_lsb(self) -> float:
        """ADC step [V]."""
        return (self.ai_max - self.ai_min) / 2**self.ai_bits

    def with_(self, **changes) -> DaqProfile:
        """A copy with some fields changed (validated)."""
        return replace(self, **changes)


USB6008 = DaqProfile()
"""NI USB-6008: AO 0..5 V 12 bit, AI +-10 V 12 bit (differential), everything on."""

IDEAL = DaqProfile(ao_clamp=False, ao_quantize=False, ai_quantize=False)
"""No converter effects (limits kept for reference only)."""


def dac(u, profile: DaqProfile = USB6008) -> tuple[np.ndarray, np.ndarray]:
    """Voltage the DAC puts out for commands ``u`` [V].

    Returns
    -------
    v : ndarray [V]
        Applied voltage: clamped to ``[ao_min, ao_max]`` (if ``ao_clamp``), then quantized (if
        ``ao_quantize``).
    clamped : ndarray of bool
        Which commands were outside the output range and clamped.
    """
    u = np.asarray(u, dtype=float)
    if profile.ao_clamp:
        v = np.clip(u, profile.ao_min, profile.ao_max)
        clamped = v != u
    else:
        v = u.copy()
        clamped = np.zeros(u.shape, dtype=bool)
    if profile.ao_quantize:
        v = quantize(v, profile.ao_min, profile.ao_max, profile.ao_bits) if profile.ao_clamp \
            else _quantize_unbounded(v, profile.ao_min, profile.ao_lsb)
    return v, clamped


def _quantize_unbounded(v: np.ndarray, lo: float, lsb: float) -> np.ndarray:
    return lo + np.rint((v - lo) / lsb) * lsb


def adc(v, profile: DaqProfile = USB6008) -> np.ndarray:
    """Reading [V] of the ADC for an analog input ``v`` [V] (quantized and saturated if
    ``ai_quantize``, unchanged otherwise)."""
    v = np.asarray(v, dtype=float)
    if not profile.ai_quantize:
        return v.copy()
    return quantize(v, profile.ai_min, profile.ai_max, profile.ai_bits, end_to_end=False)
