"""Step-response metrics, vectorized over a leading batch axis.

A step of the reference from ``y0`` to ``r`` is applied at ``t[0]``; ``y`` is sampled at
``t[k] = t[0] + k Ts``. With the step amplitude ``A = r - y0``, the signed progress
``p[k] = (y[k] - y0) / A`` and the error ``e[k] = r - y[k]``:

* rise time (10-90 %): ``t_r = t(p = 0.9) - t(p = 0.1)``, each the first crossing, linearly
  interpolated between the two samples around it (``inf`` if the trace never gets there);
* delay time: ``t_d = t(p = 0.5) - t[0]``, the first crossing of half the step, interpolated
  alike (``inf`` if never reached);
* maximum overshoot: ``M_p = 100 max(0, max_k p[k] - 1)`` [%];
* settling time (2 % band): ``t_s`` = the instant after which ``|e| < 0.02 |A|`` for good,
  interpolated between the last sample outside the band and the first inside it (``t[0]`` if
  the trace never leaves the band, ``inf`` if the last sample is outside: not settled);
* steady-state error: ``e_ss = |e[N-1]|`` [signal unit] and ``100 e_ss / |A|`` [%];
* integral criteria by the rectangle rule over the samples:
  ``IAE = Ts sum |e|``, ``ISE = Ts sum e^2``, ``ITAE = Ts sum (t - t[0]) |e|``.

Differences from ``control.step_info(y, T, yfinal=r)``: step_info takes the first sample at or
beyond each limit, so its rise and settling times are whole multiples of ``Ts``; here the
crossings are interpolated (``interpolate=False`` gives step_info's sample-based times). Both
measure against the reference ``r`` (the value the loop must reach) rather than the last
sample, so that a loop that never settles is reported as such instead of being measured
against wherever its oscillation happened to end. step_info raises on a trace that never
reaches 90 %; here that is ``inf``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ['METRIC_NAMES', 'StepMetrics', 'step_metrics']

METRIC_NAMES = ('rise_time', 'overshoot_percent', 'settling_time', 'steady_state_error',
                'steady_state_error_percent', 'iae', 'ise', 'itae', 'delay_time')


@dataclass(frozen=True)
class StepMetrics:
    """Step metrics of a batch of traces, each field an array of shape ``(B,)``.

    Attributes
    ----------
    rise_time : ndarray [s]
        10-90 % rise time, ``inf`` if 90 % is never reached.
    overshoot_percent : ndarray [%]
        Maximum overshoot beyond the reference, relative to the step amplitude.
    settling_time : ndarray [s]
        2 % settling time from the step, ``inf`` if not settled at the end of the trace.
    steady_state_error : ndarray [signal unit]
        ``|r - y|`` at the last sample.
    steady_state_error_percent : ndarray [%]
        The same relative to the step amplitude.
    iae, ise, itae : ndarray
        Integral of ``|e|`` [unit s], ``e^2`` [unit^2 s], ``t |e|`` [unit s^2].
    delay_time : ndarray [s]
        Time to half the step (first crossing), ``inf`` if never reached.
    """

    rise_time: np.ndarray
    overshoot_percent: np.ndarray
    settling_time: np.ndarray
    steady_state_error: np.ndarray
    steady_state_error_percent: np.ndarray
    iae: np.ndarray
    ise: np.ndarray
    itae: np.ndarray
    delay_time: np.ndarray

    @property
    def settled(self) -> np.ndarray:
        """True where the trace rose to 90 % and settled inside the horizon."""
        return np.isfinite(self.settling_time) & np.isfinite(self.rise_time)

    def row(self, i: int = 0) -> dict[str, float]:
        """Metrics of trace ``i`` as a plain dict of floats (JSON friendly, inf kept)."""
        return {name: float(getattr(self, name)[i]) for name in METRIC_NAMES}

    def as_arrays(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in METRIC_NAMES}


def _first_crossing(p: np.ndarray, level: float, ts: float, interpolate: bool) -> np.ndarray:
    """Time from the first sample of the first upward crossing of ``p >= level`` per row."""
    above = p >= level
    hit = above.any(axis=1)
    k = np.argmax(above, axis=1)
    t = k * ts
    if interpolate:
        rows = np.nonzero(hit & (k > 0))[0]
        kk = k[rows]
        p0 = p[rows, kk - 1]
        p1 = p[rows, kk]
        t[rows] = (kk - 1 + (level - p0) / (p1 - p0)) * ts
    return np.where(hit, t, np.inf)


def step_metrics(y, r: float, ts: float, y0: float = 0.0, band: float = 0.02,
                 rise_limits: tuple[float, float] = (0.1, 0.9),
                 interpolate: bool = True) -> StepMetrics:
    """Step metrics of sampled responses.

    Parameters
    ----------
    y : array_like, shape (B, N) or (N,)
        Output samples [signal unit], ``y[:, 0]`` taken at the step instant.
    r : float
        Reference after the step [signal unit], ``r != y0``.
    ts : float > 0
        Sampling period [s].
    y0 : float
        Value before the step [signal unit].
    band : float in (0, 1)
        Settling band relative to the step amplitude.
    rise_limits : (float, float)
        Rise-time limits relative to the amplitude, ``0 <= low < high <= 1``.
    interpolate : bool
        Interpolate crossing instants linearly (default) or take the first sample beyond the
        limit, like ``control.step_info``.

    Returns
    -------
    StepMetrics
        Arrays of shape ``(B,)`` (``(1,)`` for a 1-D ``y``).

    Raises
    ------
    ValueError
        Empty or non-2-D traces, ``r == y0``, a bad ``ts``, band or rise limits.
    """
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[None, :]
    if y.ndim != 2 or y.shape[1] == 0:
        raise ValueError(f'y must have shape (B, N) with N >= 1, got {y.shape}')
    if not (np.isfinite(ts) and ts > 0):
        raise ValueError(f'ts must be a positive finite period [s], got {ts!r}')
    amp = float(r) - float(y0)
    if not np.isfinite(amp) or amp == 0.0:
        raise ValueError(f'the step amplitude r - y0 must be finite and non-zero, got {amp!r}')
    if not 0.0 < band < 1.0:
        raise ValueError(f'band must be in (0, 1), got {band!r}')
    lo, hi = rise_limits
    if not 0.0 <= lo < hi <= 1.0:
        raise ValueError(f'rise_limits must satisfy 0 <= low < high <= 1, got {rise_limits!r}')
    n = y.shape[1]
    finite = np.all(np.isfinite(y), axis=1)
    y = np.where(np.isfinite(y), y, 0.0)
    p = (y - y0) / amp
    e = r - y
    ae = np.abs(e)

    t_half = _first_crossing(p, 0.5, ts, interpolate)
    t_lo = _first_crossing(p, lo, ts, interpolate)
    t_hi = _first_crossing(p, hi, ts, interpolate)
    rise = t_hi - t_lo
    rise[~np.isfinite(t_hi)] = np.inf

    overshoot = 100.0 * np.maximum(0.0, p.max(axis=1) - 1.0)

    # Settling: the band is |e| < band |A|; d > 0 outside, d < 0 inside.
    d = ae - band * abs(amp)
    outside = d >= 0.0
    any_out = outside.any(axis=1)
    last = n - 1 - np.argmax(outside[:, ::-1], axis=1)
    settle = np.zeros(y.shape[0])
    rows = np.nonzero(any_out)[0]
    lk = last[rows]
    ok = lk < n - 1
    settle[rows[~ok]] = np.inf
    rr, kk = rows[ok], lk[ok]
    if interpolate:
        d0 = d[rr, kk]
        d1 = d[rr, kk + 1]
        settle[rr] = (kk + d0 / (d0 - d1)) * ts
    else:
        settle[rr] = (kk + 1) * ts

    ess = ae[:, -1].copy()
    tk = np.arange(n) * ts
    iae = ae.sum(axis=1) * ts
    ise = (e * e).sum(axis=1) * ts
    itae = (ae * tk).sum(axis=1) * ts

    bad = ~finite
    for a in (rise, settle, ess, iae, ise, itae, overshoot, t_half):
        a[bad] = np.inf
    return StepMetrics(rise_time=rise, overshoot_percent=overshoot, settling_time=settle,
                       steady_state_error=ess, steady_state_error_percent=100.0 * ess / abs(amp),
                       iae=iae, ise=ise, itae=itae, delay_time=t_half)
