"""The drive's measured frequency response: H1 estimate with coherence, the band where a model
is trusted and a multiplicative error bound.

An excitation record ``u[n]`` [V] (command samples, each held over one period ``ts``) and
``y[n]`` (speed samples) gives the frequency response of the *sampled* drive, command sample
to speed sample, ``P(e^{j w ts})``: the zero-order hold, the I/O delay, the drive's own loops,
filters and delays included, which is what the controller's loop ``L = C(z) P(z)`` sees.

H1 estimate (Bendat & Piersol)::

    H(w) = S_yu(w) / S_uu(w),     gamma^2(w) = |S_yu|^2 / (S_uu S_yy)

with the auto and cross spectra averaged, so that the coherence ``gamma^2`` says how much of
the output is the linear response to the input (1: all of it; noise, a nonlinearity the
sweep does not excite coherently, or too little excitation lower it). Two ways to average:

* ``'smoothed'`` (the default, for one swept record such as the chirp of eq. 1): the
  periodograms of the whole record ``(u - u[0], y - y[0])`` (the record starts at rest and
  should end at rest: the identification node holds the chirp's first value for a tail after
  it) are averaged over neighbouring frequency bins with Hann weights over a constant
  relative bandwidth ``+-bandwidth * f`` (at least ``min_bins`` bins). A sweep visits each
  frequency once, so averaging over time segments (Welch) has one segment per frequency and
  its coherence says nothing; averaging over frequency does not have that problem.
* ``'welch'``: ``scipy.signal.csd`` / ``welch`` over Hann segments of ``nperseg`` samples with
  half overlap (for stationary excitation: a random or periodic signal, a long recorded run).

Both give ``H`` on a log-spaced grid of ``points`` frequencies across the excitation band, the
coherence, the effective number of averages ``n_avg`` and the relative standard error of
``H`` (Bendat & Piersol, eq. 9.90)::

    sigma_rel(w) = sqrt((1 - gamma^2) / (2 n_avg gamma^2))

A model's response on the same grid (:func:`discrete_response`) then gives its relative error
``|P_model / H - 1|``; :func:`trusted_band` is the contiguous band from the low end where the
coherence is at least ``min_coherence`` and that error at most ``max_error``;
:func:`error_bound` is the per-frequency multiplicative uncertainty
``Delta(w) >= |P_true / P_model - 1|`` used by the tuner's robust-stability test
``|T Delta| < 1``: the measured error plus ``k`` standard errors, as a running maximum over
neighbouring points. :func:`implied_delay` is the pure delay that best aligns a delay-free
model's phase with the measured phase over a band (the lag a model without it misses).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ['FrequencyResponse', 'estimate_frf', 'discrete_response', 'relative_error',
           'trusted_band', 'error_bound', 'implied_delay', 'crossover_region', 'METHODS']

METHODS = ('smoothed', 'welch')


def _fl(a) -> list[float]:
    return [float(v) for v in np.asarray(a, dtype=float).ravel()]


@dataclass(frozen=True)
class FrequencyResponse:
    """A measured frequency response on a grid of frequencies.

    Attributes
    ----------
    w : ndarray (M,) [rad/s]
        Increasing frequencies, all below the Nyquist frequency ``pi / ts``.
    h : ndarray (M,) complex [output unit per input unit]
        ``P(e^{j w ts})``: speed sample per command sample.
    coherence : ndarray (M,) in [0, 1]
    n_avg : ndarray (M,)
        Effective number of independent averages behind each point.
    ts : float > 0 [s]
        Sample period of the record.
    method : str
        ``'smoothed'`` or ``'welch'``.
    band : (float, float) [rad/s]
        The excitation band the grid spans.
    """

    w: np.ndarray
    h: np.ndarray
    coherence: np.ndarray
    n_avg: np.ndarray
    ts: float
    method: str
    band: tuple[float, float]

    @property
    def rel_std(self) -> np.ndarray:
        """Relative standard error of ``h`` (module docstring); inf where the coherence is 0."""
        g = np.clip(self.coherence, 0.0, 1.0)
        with np.errstate(divide='ignore', invalid='ignore'):
            s = np.sqrt((1.0 - g) / (2.0 * np.maximum(self.n_avg, 1.0) * g))
        return np.where(g > 0, s, np.inf)

    @property
    def magnitude_db(self) -> np.ndarray:
        return 20.0 * np.log10(np.abs(self.h))

    @property
    def phase_deg(self) -> np.ndarray:
        """Unwrapped phase [deg], starting in (-180, 180]."""
        return np.degrees(np.unwrap(np.angle(self.h)))

    def to_dict(self) -> dict:
        """JSON/YAML-able: lists of float (``h`` as ``re``, ``im``)."""
        return {'w': _fl(self.w), 're': _fl(self.h.real), 'im': _fl(self.h.imag),
                'coherence': _fl(self.coherence), 'n_avg': _fl(self.n_avg),
                'ts': float(self.ts), 'method': self.method, 'band': _fl(self.band),
                'units': {'w': 'rad/s', 'h': 'output unit per input unit'}}

    @classmethod
    def from_dict(cls, d: dict) -> FrequencyResponse:
        """The inverse of :meth:`to_dict` (``ValueError`` when malformed)."""
        try:
            w = np.asarray(d['w'], dtype=float)
            h = np.asarray(d['re'], dtype=float) + 1j * np.asarray(d['im'], dtype=float)
            coh = np.asarray(d['coherence'], dtype=float)
            n = np.asarray(d.get('n_avg', np.ones(w.size)), dtype=float)
            ts = float(d['ts'])
            band = tuple(float(v) for v in d.get('band', (w[0], w[-1])))
            method = str(d.get('method', 'smoothed'))
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise ValueError(f'not a frequency response: {exc}') from None
        if not (w.ndim == 1 and w.size >= 2 and h.shape == w.shape == coh.shape == n.shape):
            raise ValueError('frequency response: w, re, im, coherence need equal lengths >= 2')
        if not (np.all(np.isfinite(w)) and np.all(np.diff(w) > 0) and w[0] > 0):
            raise ValueError('frequency response: w must be positive and increasing')
        if not (np.all(np.isfinite(h)) and np.all(np.isfinite(coh))):
            raise ValueError('frequency response: non-finite values')
        if not (math.isfinite(ts) and ts > 0 and w[-1] < math.pi / ts * (1 + 1e-9)):
            raise ValueError('frequency response: ts must be > 0 with w below pi / ts')
        return cls(w=w, h=h, coherence=np.clip(coh, 0.0, 1.0), n_avg=n, ts=ts,
                   method=method, band=(band[0], band[1]))

    def select(self, mask) -> FrequencyResponse:
        """The points where ``mask`` holds (band unchanged)."""
        m = np.asarray(mask, dtype=bool)
        return FrequencyResponse(self.w[m], self.h[m], self.coherence[m], self.n_avg[m],
                                 self.ts, self.method, self.band)


def _check_record(u, y, ts: float) -> tuple[np.ndarray, np.ndarray]:
    u = np.asarray(u, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if u.shape != y.shape:
        raise ValueError(f'frequency response: input and output lengths differ ({u.size} vs '
                         f'{y.size})')
    if u.size < 64:
        raise ValueError(f'frequency response: too few samples ({u.size} < 64)')
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(y))):
        raise ValueError('frequency response: non-finite samples')
    if not (math.isfinite(ts) and ts > 0):
        raise ValueError(f'frequency response: ts must be > 0, got {ts!r}')
    if float(np.ptp(u)) <= 0.0:
        raise ValueError('frequency response: the input does not move')
    return u, y


def _grid(band_hz, ts: float, n: int, points: int) -> np.ndarray:
    nyq = 0.5 / ts
    f_lo = max(float(band_hz[0]), 2.0 / (n * ts))          # at least two bins from DC
    f_hi = min(float(band_hz[1]), 0.45 / ts, nyq * 0.9)
    if not f_hi > f_lo:
        raise ValueError(f'frequency response: empty band {band_hz[0]:g}..{band_hz[1]:g} Hz '
                         f'for {n} samples at {1 / ts:g} Hz')
    return np.geomspace(f_lo, f_hi, int(points))


def estimate_frf(u, y, ts: float, band_hz: tuple[float, float] | None = None,
                 points: int = 120, method: str = 'smoothed', bandwidth: float = 0.08,
                 min_bins: int = 5, nperseg: int | None = None) -> FrequencyResponse:
    """H1 estimate of the frequency response of a record (module docstring).

    Parameters
    ----------
    u, y : array_like (N,)
        Command samples [V] and output samples, the drive at rest at the start.
    ts : float > 0 [s]
    band_hz : (f_lo, f_hi) [Hz], optional
        The excitation band (a chirp's ``f0, f1``); default: where 99 % of the input's
        variance lies (:func:`pmsm_identification.excitation.input_band`), from 1/20 of
        the lowest frequency it holds up.
    points : int >= 4
        Frequencies of the log-spaced grid.
    method : {'smoothed', 'welch'}
    bandwidth : float in (0, 0.5)
        ``'smoothed'``: half-width of the averaging window relative to the frequency.
    min_bins : int >= 1
        ``'smoothed'``: at least this many bins in each window.
    nperseg : int, optional
        ``'welch'``: segment length (default ``N // 8``, at least 64).

    Raises
    ------
    ValueError
        Bad record or settings (one line).
    """
    from .excitation import input_band

    u, y = _check_record(u, y, ts)
    if method not in METHODS:
        raise ValueError(f'frequency response: method must be one of {METHODS}, got {method!r}')
    if not (isinstance(points, int) and points >= 4):
        raise ValueError(f'frequency response: points must be an integer >= 4, got {points!r}')
    n = u.size
    if band_hz is None:
        hi = input_band(u, ts)
        band_hz = (max(hi / 1000.0, 1.0 / (n * ts)), hi)
    f = _grid(band_hz, ts, n, points)
    if method == 'smoothed':
        if not 0.0 < bandwidth < 0.5:
            raise ValueError(f'frequency response: bandwidth must be in (0, 0.5), got '
                             f'{bandwidth!r}')
        du = u - u[0]
        dy = y - y[0]
        U = np.fft.rfft(du)
        Y = np.fft.rfft(dy)
        fb = np.fft.rfftfreq(n, ts)
        df = fb[1]
        suu = np.abs(U) ** 2
        syy = np.abs(Y) ** 2
        syu = Y * np.conj(U)
        h = np.empty(f.size, dtype=complex)
        coh = np.empty(f.size)
        navg = np.empty(f.size)
        for i, fi in enumerate(f):
            half = max(bandwidth * fi, 0.5 * min_bins * df)
            lo = max(1, int(math.floor((fi - half) / df)))
            hi = min(fb.size - 1, int(math.ceil((fi + half) / df)))
            k = np.arange(lo, hi + 1)
            # Hann weights over the window (a cos^2 taper to 0 one bin beyond its edge)
            wgt = np.cos(0.5 * math.pi * np.clip((fb[k] - fi) / (half + df), -1, 1)) ** 2
            sw = float(wgt.sum())
            a = float(wgt @ suu[k]) / sw
            b = float(wgt @ syy[k]) / sw
            c = complex(wgt @ syu[k]) / sw
            h[i] = c / a if a > 0 else np.nan
            coh[i] = abs(c) ** 2 / (a * b) if a > 0 and b > 0 else 0.0
            navg[i] = sw ** 2 / float(wgt @ wgt)
    else:
        import scipy.signal

        seg = int(nperseg) if nperseg else max(64, n // 8)
        seg = min(seg, n)
        kw = {'fs': 1.0 / ts, 'window': 'hann', 'nperseg': seg, 'noverlap': seg // 2,
              'detrend': 'constant'}
        fb, pxx = scipy.signal.welch(u, **kw)
        _, pyy = scipy.signal.welch(y, **kw)
        _, pxy = scipy.signal.csd(u, y, **kw)
        segments = 1 + max(0, (n - seg) // (seg - seg // 2))
        with np.errstate(divide='ignore', invalid='ignore'):
            hb = pxy / pxx
            cb = np.abs(pxy) ** 2 / (pxx * pyy)
        # the grid: the nearest bins' values (linear interpolation of H and the coherence)
        h = np.interp(f, fb, hb.real) + 1j * np.interp(f, fb, hb.imag)
        coh = np.interp(f, fb, np.nan_to_num(cb))
        navg = np.full(f.size, float(segments))
        if f[0] < fb[1]:
            keep = f >= fb[1]
            f, h, coh, navg = f[keep], h[keep], coh[keep], navg[keep]
            if f.size < 2:
                raise ValueError('frequency response: segments too short for the band; '
                                 'raise nperseg')
    ok = np.isfinite(h)
    if not ok.all():
        f, h, coh, navg = f[ok], h[ok], coh[ok], navg[ok]
    w = 2.0 * math.pi * f
    return FrequencyResponse(w=w, h=h, coherence=np.clip(coh, 0.0, 1.0), n_avg=navg,
                             ts=float(ts), method=method,
                             band=(2.0 * math.pi * float(band_hz[0]),
                                   2.0 * math.pi * float(band_hz[1])))


def discrete_response(bd, ad, w, ts: float, delay: float = 0.0) -> np.ndarray:
    """``B(e^{-j w ts}) / A(e^{-j w ts}) e^{-j w ts delay}`` of a discrete model in powers of
    ``z^-1`` (``(bd, ad)`` as :func:`pmsm_identification.nls.zoh_tf` returns them; ``delay``
    in whole samples, the fractional part already in ``bd``)."""
    zi = np.exp(-1j * np.asarray(w, dtype=float) * ts)
    num = np.polyval(np.asarray(bd, dtype=float)[::-1], zi)
    den = np.polyval(np.asarray(ad, dtype=float)[::-1], zi)
    return num / den * zi ** float(delay)


def relative_error(frf: FrequencyResponse, model_h) -> np.ndarray:
    """``|P_model / H - 1|`` on the grid (the model's multiplicative error against the
    measurement)."""
    with np.errstate(divide='ignore', invalid='ignore'):
        return np.abs(np.asarray(model_h) / frf.h - 1.0)


def _bridge(ok: np.ndarray, gap: int) -> np.ndarray:
    """``ok`` with runs of at most ``gap`` failing points between passing ones set true."""
    out = ok.copy()
    idx = np.flatnonzero(ok)
    for a, b in zip(idx[:-1], idx[1:], strict=True):
        if 1 < b - a <= gap + 1:
            out[a:b] = True
    return out


def trusted_band(frf: FrequencyResponse, model_h=None, min_coherence: float = 0.9,
                 max_error: float = 0.3, gap: int = 2) -> tuple[float, float] | None:
    """The band ``(w_lo, w_hi)`` [rad/s] where a model is trusted: the run of grid points from
    the lowest one on with ``coherence >= min_coherence`` and (with ``model_h``) relative
    error ``<= max_error``, runs of at most ``gap`` failing points bridged; None when the
    lowest points already fail."""
    ok = frf.coherence >= min_coherence
    if model_h is not None:
        ok &= relative_error(frf, model_h) <= max_error
    ok = _bridge(ok, gap)
    if not ok.size or not ok[0]:
        # allow the band to start at the first passing point within the lowest decade
        first = np.flatnonzero(ok)
        if not first.size or frf.w[first[0]] > 10.0 * frf.w[0]:
            return None
        start = int(first[0])
    else:
        start = 0
    stop = start
    while stop + 1 < ok.size and ok[stop + 1]:
        stop += 1
    if stop == start:
        return None
    return float(frf.w[start]), float(frf.w[stop])


def error_bound(frf: FrequencyResponse, model_h, k: float = 2.0, spread: int = 2
                ) -> np.ndarray:
    """Per-frequency multiplicative error bound of a model against the measurement:
    ``|P_model / H - 1| + k sigma_rel`` (``sigma_rel`` of :attr:`FrequencyResponse.rel_std`
    carried through the ratio), then the running maximum over ``+-spread`` points."""
    e = relative_error(frf, model_h)
    ratio = np.abs(np.asarray(model_h) / frf.h)
    b = e + k * frf.rel_std * ratio
    b = np.where(np.isfinite(b), b, np.inf)
    if spread > 0 and b.size:
        pad = np.pad(b, spread, mode='edge')
        win = np.lib.stride_tricks.sliding_window_view(pad, 2 * spread + 1)
        b = win.max(axis=1)
    return b


def implied_delay(frf: FrequencyResponse, model_h, band: tuple[float, float] | None = None,
                  max_delay: float | None = None) -> float:
    """The pure delay [s] ``tau >= 0`` that best aligns ``model_h e^{-j w tau}`` (a model
    without that delay) with the measured phase over ``band`` [rad/s] (default: the whole
    grid), weighted by the coherence: the least-squares slope of the phase difference, by a
    scan then a refinement (the phase is wrapped, so a direct fit could take a wrong
    branch)."""
    w = frf.w
    sel = np.ones(w.size, dtype=bool) if band is None else (w >= band[0]) & (w <= band[1])
    if np.count_nonzero(sel) < 2:
        return 0.0
    w = w[sel]
    d = np.angle(frf.h[sel] / np.asarray(model_h)[sel])      # measured - model [rad]
    wt = frf.coherence[sel]
    tmax = max_delay if max_delay is not None else 10.0 * frf.ts

    def cost(tau):
        r = np.angle(np.exp(1j * (d + w * tau)))
        return float(wt @ r ** 2)

    taus = np.linspace(0.0, tmax, 401)
    costs = [cost(t) for t in taus]
    k = int(np.argmin(costs))
    from scipy.optimize import minimize_scalar

    lo, hi = taus[max(k - 1, 0)], taus[min(k + 1, taus.size - 1)]
    if hi > lo:
        r = minimize_scalar(cost, bounds=(lo, hi), method='bounded',
                            options={'xatol': 1e-9 * max(tmax, 1e-6)})
        return float(max(0.0, r.x)) if r.fun <= costs[k] else float(taus[k])
    return float(taus[k])


def crossover_region(frf: FrequencyResponse, band: tuple[float, float] | None = None,
                     phase_deg: tuple[float, float] = (-210.0, -10.0),
                     min_coherence: float = 0.9, min_points: int = 3) -> np.ndarray:
    """Grid points where a PID loop's gain crossover can lie: inside ``band`` (default the
    grid), coherence at least ``min_coherence`` and the measured phase in ``phase_deg``
    (with 45 deg of phase margin and a PID's phase of -90..+90 deg at the crossover the
    plant's phase lies there); when fewer than ``min_points`` qualify, the top 30 % (log) of
    the band. Returns a boolean mask."""
    w = frf.w
    inb = np.ones(w.size, dtype=bool) if band is None else (w >= band[0]) & (w <= band[1])
    ph = frf.phase_deg
    m = inb & (frf.coherence >= min_coherence) & (ph >= phase_deg[0]) & (ph <= phase_deg[1])
    if np.count_nonzero(m) >= min_points:
        return m
    if not inb.any():
        return inb
    lw = np.log(w)
    top = lw[inb].max()
    lo = top - 0.3 * (top - lw[inb].min())
    return inb & (lw >= lo)
