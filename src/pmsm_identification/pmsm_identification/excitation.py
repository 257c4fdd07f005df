"""Excitation signals: the exponential chirp of the paper's eq. (1) and the validation inputs of
its Fig. 6 (step, square, sine), sampled at a period ``ts`` and kept inside the DAC range.

The chirp (eq. 1) sweeps from ``f0`` at ``t = 0`` to ``f1`` at ``t = T`` with an exponential
rate ``k = (f1 / f0) ** (1 / T)``::

    x(t) = sin(phi0 + 2 pi f0 (k**t - 1) / ln k)
    u(t) = offset + amplitude x(t)

so the instantaneous frequency is ``f(t) = f0 k**t`` [Hz]. This is
``scipy.signal.chirp(t, f0, T, f1, method='logarithmic', phi=deg(phi0) - 90)`` (scipy writes a
cosine with the phase in degrees).

Every generator returns a float64 array of ``n`` samples ``u[j] = u(j ts)`` held over each
period by the DAC (ZOH), and raises ``ValueError`` when any sample would leave the range
``[u_min, u_max]`` (default the drive profile's command range, ``pmsm_common.drive.DRIVE``:
0..5 V, the NI USB-6008 analog output).

The signals fit the sample rate ``fs = 1 / ts`` (:func:`band_limit`, :func:`check_holds`):

* a frequency (the chirp's ``f1`` and ``f0``, the sine's) above ``0.4 fs`` is refused: there
  a period has 2.5 samples, the DAC's hold attenuates it to ``sinc(0.4) = 0.76`` (-2.4 dB)
  and lags it by 72 degrees, and nearer ``fs / 2`` the sampled sweep turns into a beat that
  aliases; between ``0.25 fs`` (4 samples per period, hold gain 0.90) and ``0.4 fs`` it is
  allowed with a warning (``band_limit`` returns the text);
* every hold of the step and the square (the level before the step, each half period but
  the last, cut by the record's end) lasts at least ``MIN_HOLD_SAMPLES`` (5) samples.

The defaults fit both 1 kHz and 100 Hz (step at 0.05 s: 5 samples at 100 Hz, square 2 Hz:
25, sine 5 Hz: 20 samples per period). ``ChirpSpec()`` sweeps to 60 Hz, beyond 0.4 of 100 Hz:
:meth:`ChirpSpec.for_rate` scales its end to ``min(60 Hz, 0.25 fs)``, which is how the
identification node takes its default from the drive profile's rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pmsm_common.drive import DRIVE

__all__ = ['ChirpSpec', 'chirp', 'step', 'square', 'sine', 'check_range', 'n_samples',
           'band_limit', 'check_holds', 'input_band', 'MAX_BAND_FRACTION',
           'WARN_BAND_FRACTION', 'MIN_HOLD_SAMPLES']

MAX_BAND_FRACTION = 0.4
"""Highest signal frequency, as a fraction of the sample rate (refused above)."""
WARN_BAND_FRACTION = 0.25
"""Signal frequencies above this fraction of the sample rate get a warning."""
MIN_HOLD_SAMPLES = 5
"""Shortest hold of a validation step or square [samples]."""
DEFAULT_CHIRP_F1 = 60.0
"""End of the default chirp [Hz] where the rate allows (:meth:`ChirpSpec.for_rate`)."""


def band_limit(f_hz: float, rate_hz: float, what: str = 'frequency') -> str | None:
    """Check a signal frequency ``f_hz`` against the sample rate ``rate_hz`` [Hz].

    Returns
    -------
    None, or a one-line warning when ``f_hz > WARN_BAND_FRACTION rate_hz``.

    Raises
    ------
    ValueError
        ``f_hz > MAX_BAND_FRACTION rate_hz`` (one line, with the highest allowed value).
    """
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f'sample rate must be positive and finite, got {rate_hz!r}')
    frac = f_hz / rate_hz
    if frac > MAX_BAND_FRACTION:
        raise ValueError(f'{what} = {f_hz:g} Hz is {frac:.3g} of the {rate_hz:g} Hz sample rate, '
                         f'above {MAX_BAND_FRACTION:g} (Nyquist {0.5 * rate_hz:g} Hz): at most '
                         f'{MAX_BAND_FRACTION * rate_hz:g} Hz at this rate')
    if frac > WARN_BAND_FRACTION:
        return (f'{what} = {f_hz:g} Hz is {frac:.3g} of the {rate_hz:g} Hz sample rate (above '
                f'{WARN_BAND_FRACTION:g}: fewer than {1 / WARN_BAND_FRACTION:g} samples per '
                'period, the hold attenuates it)')
    return None


def check_holds(u: np.ndarray, what: str = 'signal',
                min_samples: int = MIN_HOLD_SAMPLES) -> np.ndarray:
    """Raise ``ValueError`` unless every constant stretch of ``u`` but the last (which the
    record's end may cut) lasts at least ``min_samples`` samples."""
    u = np.asarray(u, dtype=float)
    edges = np.flatnonzero(np.diff(u) != 0.0) + 1
    runs = np.diff(np.concatenate([[0], edges]))
    if runs.size and int(runs.min()) < min_samples:
        k = int(np.argmin(runs))
        raise ValueError(f'{what}: a hold of {int(runs[k])} samples (at sample '
                         f'{int(edges[k] - runs[k])}) is shorter than {min_samples} samples at '
                         'this rate: slow it down or sample faster')
    return u


def input_band(u, ts: float, energy: float = 0.99) -> float:
    """Frequency [Hz] below which ``energy`` of the variance of ``u`` lies (spectrum of
    ``u - mean u``, unwindowed: a sweep ends at its highest frequency, which a window would
    hide): the band a recorded excitation reaches (56 Hz for the default 0.2..60 Hz chirp)."""
    u = np.asarray(u, dtype=float)
    if u.size < 8:
        raise ValueError(f'too few samples for a spectrum ({u.size})')
    p = np.abs(np.fft.rfft(u - u.mean())) ** 2
    p[0] = 0.0
    total = float(p.sum())
    if total <= 0.0:
        return 0.0
    k = int(np.searchsorted(np.cumsum(p), energy * total))
    return float(np.fft.rfftfreq(u.size, ts)[min(k, p.size - 1)])



def n_samples(duration: float, ts: float) -> int:
    """Number of samples of ``duration`` [s] at period ``ts`` [s] (both > 0)."""
    if not (math.isfinite(ts) and ts > 0):
        raise ValueError(f'sample period must be positive and finite, got {ts!r}')
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f'duration must be positive and finite, got {duration!r}')
    return max(1, int(round(duration / ts)))


def check_range(u: np.ndarray, u_min: float = DRIVE.u_min, u_max: float = DRIVE.u_max,
                what: str = 'signal') -> np.ndarray:
    """Raise ``ValueError`` unless every sample of ``u`` is finite and in ``[u_min, u_max]``."""
    u = np.asarray(u, dtype=float)
    if not np.all(np.isfinite(u)):
        raise ValueError(f'{what}: non-finite samples')
    lo, hi = float(np.min(u)), float(np.max(u))
    tol = 1e-12 * max(1.0, abs(u_min), abs(u_max))
    if lo < u_min - tol or hi > u_max + tol:
        raise ValueError(
            f'{what} spans {lo:.4g}..{hi:.4g} V, outside the DAC range {u_min:g}..{u_max:g} V')
    return u


@dataclass(frozen=True)
class ChirpSpec:
    """Parameters of the chirp of eq. (1).

    Attributes
    ----------
    f0, f1 : float > 0 [Hz]
        Start and end frequency (``f1 != f0``).
    duration : float > 0 [s]
        Sweep time ``T``; ``k = (f1/f0) ** (1/T)``.
    amplitude : float >= 0 [V]
    offset : float [V]
        DC level the sweep oscillates about (and starts from when ``phi0 = 0``).
    phi0 : float [rad]
        Initial phase.
    """

    f0: float = 0.2
    f1: float = DEFAULT_CHIRP_F1
    duration: float = 8.0
    amplitude: float = 2.0
    offset: float = 2.5
    phi0: float = 0.0

    @classmethod
    def for_rate(cls, rate_hz: float, **kw) -> ChirpSpec:
        """The default chirp (with ``kw`` changed) ending at ``min(60 Hz, 0.25 rate_hz)``
        unless ``f1`` is given: below every warning at any rate."""
        kw.setdefault('f1', min(DEFAULT_CHIRP_F1, WARN_BAND_FRACTION * float(rate_hz)))
        return cls(**kw)

    @property
    def k(self) -> float:
        """Exponential rate ``k = (f1/f0) ** (1/T)`` [1/s as a base]."""
        return (self.f1 / self.f0) ** (1.0 / self.duration)

    def validate(self) -> None:
        for name in ('f0', 'f1', 'duration'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f'chirp {name} must be positive and finite, got {v!r}')
        if self.f1 == self.f0:
            raise ValueError('chirp f1 must differ from f0 (k = 1 is not a sweep)')
        for name in ('amplitude', 'offset', 'phi0'):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f'chirp {name} must be finite')
        if self.amplitude < 0:
            raise ValueError('chirp amplitude must be >= 0')


def chirp(spec: ChirpSpec, ts: float, u_min: float = DRIVE.u_min,
          u_max: float = DRIVE.u_max) -> np.ndarray:
    """Samples ``u[j] = offset + amplitude sin(phi0 + 2 pi f0 (k**t - 1)/ln k)``, ``t = j ts``.

    Parameters
    ----------
    spec : ChirpSpec
    ts : float > 0 [s]
        Sample period.
    u_min, u_max : float [V]
        Allowed command range.

    Returns
    -------
    u : ndarray, shape (round(T/ts),) [V]

    Raises
    ------
    ValueError
        A bad spec, a sample outside the range, or ``max(f0, f1)`` above 0.4 of the sample
        rate (:func:`band_limit`).
    """
    spec.validate()
    n = n_samples(spec.duration, ts)
    band_limit(max(spec.f0, spec.f1), 1.0 / ts, 'chirp f1' if spec.f1 >= spec.f0 else 'chirp f0')
    t = np.arange(n) * ts
    lnk = math.log(spec.k)
    x = np.sin(spec.phi0 + 2.0 * math.pi * spec.f0 * np.expm1(t * lnk) / lnk)
    return check_range(spec.offset + spec.amplitude * x, u_min, u_max, 'chirp')


def step(duration: float, ts: float, initial: float = 0.0, final: float = 2.0,
         t_step: float = 0.0, u_min: float = DRIVE.u_min,
         u_max: float = DRIVE.u_max) -> np.ndarray:
    """Step from ``initial`` to ``final`` [V] at ``t_step`` [s] (``u = final`` for t >= t_step);
    the level before it, and after it, lasts at least ``MIN_HOLD_SAMPLES`` samples."""
    n = n_samples(duration, ts)
    t = np.arange(n) * ts
    u = np.where(t >= t_step - 1e-12, float(final), float(initial))
    after = int(np.count_nonzero(t >= t_step - 1e-12))
    if final != initial and 0 < after < min(n, MIN_HOLD_SAMPLES):
        raise ValueError(f'step: {after} samples after the step, fewer than {MIN_HOLD_SAMPLES} '
                         'at this rate: step earlier or record longer')
    return check_holds(check_range(u, u_min, u_max, 'step'), 'step')


def square(duration: float, ts: float, low: float = 1.0, high: float = 3.0,
           frequency: float = 2.0, u_min: float = DRIVE.u_min,
           u_max: float = DRIVE.u_max) -> np.ndarray:
    """Square wave between ``low`` and ``high`` [V], ``frequency`` [Hz], starting high; each
    half period lasts at least ``MIN_HOLD_SAMPLES`` samples."""
    if not (math.isfinite(frequency) and frequency > 0):
        raise ValueError(f'square frequency must be positive, got {frequency!r}')
    n = n_samples(duration, ts)
    phase = (np.arange(n) * ts * frequency) % 1.0
    u = np.where(phase < 0.5, float(high), float(low))
    return check_holds(check_range(u, u_min, u_max, 'square'),
                       f'square at {frequency:g} Hz')


def sine(duration: float, ts: float, offset: float = 2.5, amplitude: float = 1.5,
         frequency: float = 5.0, u_min: float = DRIVE.u_min,
         u_max: float = DRIVE.u_max) -> np.ndarray:
    """Sine ``offset + amplitude sin(2 pi frequency t)`` [V]; ``frequency`` at most 0.4 of the
    sample rate (:func:`band_limit`)."""
    if not (math.isfinite(frequency) and frequency > 0):
        raise ValueError(f'sine frequency must be positive, got {frequency!r}')
    n = n_samples(duration, ts)
    band_limit(frequency, 1.0 / ts, 'sine frequency')
    t = np.arange(n) * ts
    u = offset + amplitude * np.sin(2.0 * math.pi * frequency * t)
    return check_range(u, u_min, u_max, 'sine')
