"""Margins of a candidate against the measured frequency response, and robust stability.

A model is never the drive. The identification measures the sampled drive's frequency
response ``H(w) = P(e^{j w Ts})`` (command sample to speed sample, with the I/O delay, the
drive's loops and filters; :mod:`pmsm_identification.frequency`), names the band
``[w_lo, w_hi]`` where the model agrees with it and bounds the model's error there by a
multiplicative ``Delta(w) >= |P / P_model - 1|``. For the law's discrete PID ``C(z)``
(:func:`pmsm_acs_tuner.margins.pid_response`) a candidate is feasible only if, besides the
margins on the model (:mod:`pmsm_acs_tuner.margins`):

* on the measured loop ``L_m = C H`` over the band: the phase margin at every gain crossover
  inside it is at least ``PM_min``, the gain margin at every phase crossover inside it at
  least ``GM_min``, and ``min |1 + L_m|`` (the modulus margin) at least ``MM_min``;
* its gain crossover (on the model) lies inside the band, below ``w_hi / crossover_room``:
  where nothing was measured nothing is known;
* robust stability against the bound: ``|T(e^{j w Ts}) Delta(w)| < 1`` over the band, with
  ``T = L / (1 + L)`` of the model's loop; above the band the error is taken as at least
  100 % (``|T| max(1, Delta(w_hi)) < 1``).

:func:`check` returns the figures of a batch and a relative shortfall (0: feasible) for the
search, as :meth:`pmsm_acs_tuner.tuner.Tuner.margin_shortfall` does for the model's margins.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .margins import as_sampled_plant, pid_response

__all__ = ['Measurement', 'RobustSpec', 'check', 'model_figures', 'measurement_from_parameters',
           'MEASUREMENT_PARAMETERS']

MEASUREMENT_PARAMETERS = ('model.ts', 'model.frf.w', 'model.frf.re', 'model.frf.im',
                          'model.frf.coherence', 'model.band', 'model.error_bound')
"""The tuner's parameters that carry a measurement (``[0.0]``: none)."""


@dataclass(frozen=True)
class Measurement:
    """The measured frequency response the tuner checks candidates against.

    Attributes
    ----------
    w : ndarray (M,) [rad/s]
    h : ndarray (M,) complex
        ``P(e^{j w Ts})`` at the loop's period ``ts``.
    band : (float, float) [rad/s]
        Where the model is trusted.
    bound : ndarray (M,)
        Multiplicative error bound of the model on the grid.
    coherence : ndarray (M,)
    ts : float > 0 [s]
        Sample period of the record (the response is that of the loop at this period).
    """

    w: np.ndarray
    h: np.ndarray
    band: tuple[float, float]
    bound: np.ndarray
    coherence: np.ndarray
    ts: float

    def __post_init__(self) -> None:
        m = self.w.size
        if not (self.w.ndim == 1 and m >= 2 and self.h.shape == (m,)
                and self.bound.shape == (m,) and self.coherence.shape == (m,)):
            raise ValueError('measurement: w, h, bound and coherence need one value per '
                             'frequency (at least 2)')
        if not (np.all(np.isfinite(self.w)) and self.w[0] > 0 and np.all(np.diff(self.w) > 0)):
            raise ValueError('measurement: frequencies must be positive and increasing')
        if not np.all(np.isfinite(self.h)):
            raise ValueError('measurement: non-finite frequency response')
        lo, hi = self.band
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
            raise ValueError(f'measurement: band must be 0 < lo < hi [rad/s], got {self.band}')
        if np.any(np.isnan(self.bound)) or np.any(self.bound < 0):
            raise ValueError('measurement: error bound must be >= 0')
        if not (math.isfinite(self.ts) and self.ts > 0 and self.w[-1] < math.pi / self.ts):
            raise ValueError(f'measurement: needs its period model.ts > 0 [s] with every '
                             f'frequency below pi / ts, got ts = {self.ts!r}')

    def for_model(self, h_old, h_new) -> Measurement:
        """The measurement with the error bound of another model: its own error against the
        measurement plus the statistical part of the bound (``bound - |P_old / H - 1|``)
        carried over."""
        with np.errstate(divide='ignore', invalid='ignore'):
            stat = np.maximum(0.0, self.bound - np.abs(np.asarray(h_old) / self.h - 1.0))
            b = np.abs(np.asarray(h_new) / self.h - 1.0) + stat
        return Measurement(self.w, self.h, self.band, np.where(np.isfinite(b), b, 1e6),
                           self.coherence, self.ts)

    @property
    def in_band(self) -> np.ndarray:
        return (self.w >= self.band[0] * (1 - 1e-12)) & (self.w <= self.band[1] * (1 + 1e-12))


def measurement_from_parameters(values: dict) -> Measurement | None:
    """A :class:`Measurement` from the tuner's ``model.frf.*``, ``model.band`` and
    ``model.error_bound`` parameters (None when ``model.frf.w`` is ``[0.0]`` or empty);
    ``ValueError`` names what is malformed."""
    w = [float(x) for x in values.get('model.frf.w', [0.0])]
    if not w or w == [0.0]:
        return None
    n = len(w)
    arrays = {}
    for k in ('model.frf.re', 'model.frf.im', 'model.frf.coherence', 'model.error_bound'):
        a = [float(x) for x in values.get(k, [0.0])]
        if len(a) != n:
            raise ValueError(f'{k} needs {n} values (one per model.frf.w), got {len(a)}')
        arrays[k] = np.asarray(a)
    band = [float(x) for x in values.get('model.band', [0.0])]
    if len(band) != 2:
        raise ValueError(f'model.band needs [w_lo, w_hi] [rad/s], got {band}')
    return Measurement(w=np.asarray(w), h=arrays['model.frf.re'] + 1j * arrays['model.frf.im'],
                       band=(band[0], band[1]), bound=arrays['model.error_bound'],
                       coherence=arrays['model.frf.coherence'],
                       ts=float(values.get('model.ts', 0.0)))


@dataclass(frozen=True)
class RobustSpec:
    """Requirements of :func:`check` (0 switches one off).

    Attributes
    ----------
    min_gain_margin_db : float [dB]
    min_phase_margin_deg : float [deg]
    min_modulus_margin : float
    crossover_room : float >= 1
        The model loop's gain crossover must lie below ``w_hi / crossover_room``.
    """

    min_gain_margin_db: float = 6.0
    min_phase_margin_deg: float = 45.0
    min_modulus_margin: float = 0.5
    crossover_room: float = 1.0


def _crossings(f: np.ndarray) -> np.ndarray:
    s = np.sign(f)
    return (s[:, :-1] * s[:, 1:]) < 0


def _measured_margins(lm: np.ndarray, sel: np.ndarray):
    """Gain margin [dB], phase margin [deg] (the worst crossing inside the band) and modulus
    margin of measured loops ``lm (B, M)`` over the points ``sel``."""
    lb = lm[:, sel]
    nb = lb.shape[0]
    with np.errstate(divide='ignore', invalid='ignore'):
        lmag = np.log(np.abs(lb))
        ph = np.unwrap(np.angle(lb), axis=1)
        gc = _crossings(lmag)
        t = lmag[:, :-1] / (lmag[:, :-1] - lmag[:, 1:])
        ph_x = np.degrees(ph[:, :-1] + t * (ph[:, 1:] - ph[:, :-1]))
        pms = np.where(gc, np.mod(ph_x, 360.0) - 180.0, np.inf)
        pm = np.min(pms, axis=1) if pms.shape[1] else np.full(nb, np.inf)
        # phase crossovers: Im L changes sign with Re L < 0
        im, re = lb.imag, lb.real
        pc = _crossings(im)
        t2 = im[:, :-1] / (im[:, :-1] - im[:, 1:])
        re_x = re[:, :-1] + t2 * (re[:, 1:] - re[:, :-1])
        gms = np.where(pc & (re_x < 0), -1.0 / re_x, np.inf)
        gm = np.min(gms, axis=1) if gms.shape[1] else np.full(nb, np.inf)
        gm_db = np.where(np.isinf(gm), np.inf, 20.0 * np.log10(gm))
    mm = np.min(np.abs(1.0 + lb), axis=1) if lb.shape[1] else np.full(nb, np.inf)
    return gm_db, pm, mm


def _model_crossover(lmod: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The highest gain crossover [rad/s] of model loops ``lmod (B, N)`` on ``w`` (nan:
    none)."""
    with np.errstate(divide='ignore'):
        lmag = np.log(np.abs(lmod))
    gc = _crossings(lmag)
    out = np.full(lmod.shape[0], np.nan)
    rows, cols = np.nonzero(gc)
    if rows.size:
        t = lmag[rows, cols] / (lmag[rows, cols] - lmag[rows, cols + 1])
        wx = np.exp(np.log(w[cols]) + t * (np.log(w[cols + 1]) - np.log(w[cols])))
        np.fmax.at(out, rows, wx)
    return out


def model_figures(plant, kp, ki, kd, d_filter_tau: float, w_lo: float | None = None
                  ) -> dict:
    """The model loop's highest gain crossover ``crossover_rad_s`` (nan: none) and its
    modulus margin ``modulus_margin`` (``min |1 + L|``) on a log grid from ``w_lo``
    (default ``1e-3`` of Nyquist) to Nyquist, for a batch of gains ``(B,)``."""
    p = as_sampled_plant(plant)
    ts = p.ts
    kp, ki, kd = (np.atleast_1d(np.asarray(g, dtype=float)) for g in (kp, ki, kd))
    nyq = math.pi / ts
    wg = np.geomspace(w_lo if w_lo else 1e-3 * nyq, nyq * 0.999, 600)
    lg = pid_response(kp, ki, kd, ts, d_filter_tau, wg * ts) * p.response(wg * ts)[None, :]
    with np.errstate(invalid='ignore'):
        mm = np.min(np.abs(1.0 + lg), axis=1)
    return {'crossover_rad_s': _model_crossover(lg, wg), 'modulus_margin': mm}


def check(meas: Measurement, plant, kp, ki, kd, d_filter_tau: float,
          spec: RobustSpec | None = None) -> dict:
    """Figures of a batch of PID gains ``(B,)`` against the measurement and the model
    ``plant`` (a :class:`pmsm_acs_tuner.margins.SampledPlant` at the measurement's period):

    ``gain_margin_db``, ``phase_margin_deg``, ``modulus_margin`` (measured loop, over the
    band), ``crossover_rad_s`` (model loop), ``robust_peak`` (``max |T Delta|``, band and
    above), and ``shortfall`` (B,): the sum of the relative shortfalls (0: feasible, capped
    at 10).
    """
    spec = RobustSpec() if spec is None else spec
    p = as_sampled_plant(plant)
    ts = p.ts
    kp, ki, kd = (np.atleast_1d(np.asarray(g, dtype=float)) for g in (kp, ki, kd))
    sel = meas.in_band
    theta = meas.w * ts
    c = pid_response(kp, ki, kd, ts, d_filter_tau, theta)          # (B, M)
    lm = c * meas.h[None, :]
    gm_db, pm, mm = _measured_margins(lm, sel)
    # robust stability: the model's complementary sensitivity against the bound
    lmod = c * p.response(theta)[None, :]
    with np.errstate(divide='ignore', invalid='ignore'):
        tmod = lmod / (1.0 + lmod)
        rs_band = np.max(np.abs(tmod[:, sel]) * meas.bound[sel][None, :], axis=1) \
            if sel.any() else np.zeros(kp.size)
    w_hi = meas.band[1]
    wa = np.geomspace(w_hi, math.pi / ts * 0.999, 200)
    la = pid_response(kp, ki, kd, ts, d_filter_tau, wa * ts) * p.response(wa * ts)[None, :]
    top = float(meas.bound[sel][-1]) if sel.any() else 1.0
    with np.errstate(divide='ignore', invalid='ignore'):
        rs_above = np.max(np.abs(la / (1.0 + la)), axis=1) * max(1.0, top)
    peak = np.maximum(rs_band, rs_above)
    wc = model_figures(p, kp, ki, kd, d_filter_tau, meas.w[0])['crossover_rad_s']
    short = np.zeros(kp.size)
    with np.errstate(invalid='ignore', divide='ignore'):
        if spec.min_phase_margin_deg > 0:
            short += np.maximum(0.0, 1.0 - pm / spec.min_phase_margin_deg)
        if spec.min_gain_margin_db > 0:
            short += np.maximum(0.0, 1.0 - gm_db / spec.min_gain_margin_db)
        if spec.min_modulus_margin > 0:
            short += np.maximum(0.0, 1.0 - mm / spec.min_modulus_margin)
        short += np.maximum(0.0, peak - 1.0)
        hi = w_hi / max(spec.crossover_room, 1.0)
        out_hi = np.where(np.isfinite(wc), np.maximum(0.0, np.log(wc / hi)), 1.0)
        out_lo = np.where(np.isfinite(wc), np.maximum(0.0, np.log(meas.band[0] / wc)), 0.0)
        short += out_hi + out_lo
    short = np.where(np.isfinite(short), np.minimum(short, 10.0), 10.0)
    return {'gain_margin_db': gm_db, 'phase_margin_deg': pm, 'modulus_margin': mm,
            'crossover_rad_s': wc, 'robust_peak': peak, 'shortfall': short}
