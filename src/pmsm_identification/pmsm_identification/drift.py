"""Is the model still the drive? A residual of the running loop and a change detector on it.

The current model ``G`` (continuous: a transfer function, zeros-poles-gain or a state space,
with its input delay ``d = m Ts + f``), ZOH-sampled at the loop period ``Ts`` as
:mod:`pmsm_acs_tuner.margins` samples it, predicts the speed from the recorded commands alone
(an output-error predictor, never corrected by the measurement)::

    y^[n]   = C x[n] + D u[n-m]
    x[n+1]  = Ad x[n] + Bd u[n-m] + B1 (u[n-m-1] - u[n-m])

(sample ``n``'s speed is paired with the command ``u[n]`` answering it, as the identification
pairs them). Its residual ``e = y - y^``, less a slow offset (an exponential mean of time
constant ``offset_tau``: a load or a friction the model does not carry), is normalized by the
noise estimate ``sigma`` (1.4826 x the median absolute residual of the first ``calibrate``
seconds, at least ``sigma_min``): ``z = (e - offset) / sigma``.

The detector works on blocks of ``L`` samples: ``s_b = log(mean(z^2))``, standardized by its
mean and standard deviation over the calibration (``x_b = (s_b - mu) / sd``: a block of a
reference step, where the model's error shows, counts in them; the log makes the statistic
close to normal). A one-sided CUSUM (Page) for an increase of ``shift`` standard deviations::

    g_b = max(0, g_{b-1} + x_b - shift / 2),      alarm when g_b > h

Its threshold ``h`` comes from the stated false-alarm rate: the average run length to a false
alarm ``ARL0 = arl_s / (L Ts)`` blocks, by Siegmund's approximation for a CUSUM of unit
variance increments of mean ``-k`` (``k = shift / 2``)::

    ARL0(h) = (exp(2 k (h + 1.166)) - 1 - 2 k (h + 1.166)) / (2 k^2)

solved for ``h`` (:func:`cusum_threshold`). The estimated change at an alarm
(:meth:`DriftWatch.change`): the onset (the last block where ``g`` was 0), the residual's RMS
since then in units of ``sigma``, and the gain factor of the measured deviations on the
predicted ones since then (least squares; 1: the same gain).

Everything has a leading batch axis ``B`` (several models or runs watched at once); the
state is explicit in the objects and carried from one chunk of samples to the next, so a node
feeds it whatever arrived since its last call.

Re-identification from the running loop (:func:`refit_window`): the last seconds of the
loop's own record (each speed with the command answering it, the controller in the loop)
refit the current model's structure by output error, ``theta = (log k, log b, log c, d)`` as
in :mod:`pmsm_acs_tuner.reidentify` (:func:`perturbed`: the numerator's gain and the last two
denominator coefficients as factors, and the input delay ``d`` [samples]), from the model at
rest under the window's first command, the first ``burn`` s not scored (the loop's state
at the window's start is not known: its transient decays there), on deviations from the
window's means (the load and the operating point drop out). The loop's own moves (reference
steps) are the excitation; where the command moved too little (:class:`PoorExcitation`) the
fit refuses, and a small dither is what helps (``pmsm_bringup.experiments.drift_run``).

No rclpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.signal

from .lti import as_state_space, delay_split, discretize_model

__all__ = ['Predictor', 'DriftWatch', 'WatchSettings', 'Change', 'cusum_threshold',
           'cusum_arl', 'model_of', 'perturbed', 'refit_window', 'PoorExcitation',
           'dominant_pole']

SIEGMUND = 1.166
"""Siegmund's correction of the CUSUM threshold for the overshoot of the last increment."""


def cusum_arl(h: float, shift: float) -> float:
    """Average run length [blocks] to a false alarm of the CUSUM with threshold ``h`` for a
    shift of ``shift`` standard deviations (Siegmund's approximation, module docstring)."""
    k = 0.5 * shift
    a = 2.0 * k * (h + SIEGMUND)
    return (math.expm1(a) - a) / (2.0 * k * k)


def cusum_threshold(arl: float, shift: float) -> float:
    """The threshold ``h`` whose :func:`cusum_arl` is ``arl`` [blocks] (``arl > 1``,
    ``shift > 0``)."""
    if not (shift > 0 and math.isfinite(shift)):
        raise ValueError(f'shift {shift!r} must be a positive number of standard deviations')
    if not (arl > 1 and math.isfinite(arl)):
        raise ValueError(f'average run length {arl!r} must be > 1 block')
    lo, hi = 0.0, 1.0
    while cusum_arl(hi, shift) < arl:
        hi *= 2.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if cusum_arl(mid, shift) < arl:
            lo = mid
        else:
            hi = mid
    return hi


def model_of(model: dict):
    """``(continuous model, delay [s])`` of a model dict as :mod:`pmsm_identification.
    modelio` and the tuner's ``model.*`` parameters carry it: ``num``, ``den`` [rad/s per V]
    and ``delay_s`` (or ``delay_samples`` x ``ts``; absent: 0)."""
    if 'num' not in model or 'den' not in model:
        raise ValueError('a model needs num and den')
    delay = model.get('delay_s')
    if delay is None:
        delay = float(model.get('delay_samples', 0)) * float(model.get('ts', 0.0))
    delay = float(delay)
    if not (math.isfinite(delay) and delay >= 0):
        raise ValueError(f'model delay {delay!r} must be >= 0 s')
    return (list(model['num']), list(model['den'])), delay


class Predictor:
    """The speed the model predicts from the commands (module docstring), ``B`` at once.

    Parameters
    ----------
    model : StateSpace, Zpk or tuple
        Continuous model, command [V] to speed [rad/s] (anything :func:`pmsm_identification.
        lti.as_state_space` takes).
    ts : float > 0 [s]
    delay : float >= 0 [s]
        Input delay of the model.
    batch : int >= 1
    """

    def __init__(self, model, ts: float, delay: float = 0.0, batch: int = 1) -> None:
        if not (math.isfinite(delay) and delay >= 0):
            raise ValueError(f'delay {delay!r} must be >= 0 s')
        if batch < 1:
            raise ValueError(f'batch {batch!r} must be >= 1')
        ss = as_state_space(model)
        self.model = discretize_model(ss, ts)
        self.ts = float(ts)
        self.delay = float(delay)
        m = math.floor(delay / ts + 1e-9)
        f = delay - m * ts
        if f < 1e-9 * ts:
            f = 0.0
        self.m = int(m)
        self.b1 = delay_split(ss, ts, f) if f > 0.0 else np.zeros(self.model.nx)
        self.batch = int(batch)
        try:
            self.gain = float(self.model.cd @ np.linalg.solve(
                np.eye(self.model.nx) - self.model.ad, self.model.bd) + self.model.dd)
        except np.linalg.LinAlgError:
            self.gain = math.inf
        if not math.isfinite(self.gain):
            raise ValueError('the model has no finite static gain (a pole at the origin?)')
        self.reset(np.zeros(batch))

    def reset(self, u0) -> None:
        """At rest under the command ``u0`` (B,) [V]."""
        u0 = np.broadcast_to(np.asarray(u0, dtype=float), (self.batch,))
        md = self.model
        self.x = md.steady_state(u0, self.batch)
        self.line = np.repeat(u0[:, None], self.m + 1, axis=1)   # u[n-m-1] ... u[n-1]

    def predict(self, u) -> np.ndarray:
        """The predicted speed of each sample whose answer is ``u`` (B, N) [V]; the state
        carries on to the next call."""
        u = np.asarray(u, dtype=float).reshape(self.batch, -1)
        md = self.model
        adt, bd, b1, cd, dd = md.ad.T, md.bd, self.b1, md.cd, md.dd
        n = u.shape[1]
        seq = np.concatenate([self.line, u], axis=1)   # seq[:, j + 1] is u[j - m] ... shifted
        yh = np.empty((self.batch, n))
        x = self.x
        for j in range(n):
            ud = seq[:, j + 1]          # u[n - m]
            up = seq[:, j]              # u[n - m - 1]
            yh[:, j] = x @ cd + dd * ud
            x = x @ adt + ud[:, None] * bd + (up - ud)[:, None] * b1
        self.x = x
        self.line = seq[:, n:]
        return yh


@dataclass(frozen=True)
class WatchSettings:
    """Settings of :class:`DriftWatch` (module docstring).

    Attributes
    ----------
    block : int >= 2 [samples]
    calibrate : float > 0 [s]
        The residual's noise and the block statistic's spread are measured over this long
        from the start (the model is taken as true there).
    arl_s : float > 0 [s]
        Average run length to a false alarm (the stated false-alarm rate is its inverse).
    shift : float > 0
        The increase of the block statistic the CUSUM is tuned for [standard deviations].
    offset_tau : float > 0 [s]
        Time constant of the residual's slow offset.
    sigma_min : float > 0 [rad/s]
        Floor of the noise estimate (the ADC's quantization step / sqrt(12), say).
    """

    block: int = 20
    calibrate: float = 4.0
    arl_s: float = 1.0e7
    shift: float = 3.0
    offset_tau: float = 2.0
    sigma_min: float = 0.01

    def __post_init__(self) -> None:
        if int(self.block) != self.block or self.block < 2:
            raise ValueError(f'block {self.block!r} must be a whole number >= 2 of samples')
        for name in ('calibrate', 'arl_s', 'shift', 'offset_tau', 'sigma_min'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f'{name} {v!r} must be a positive number')


@dataclass(frozen=True)
class Change:
    """The estimated change of one watched loop at its alarm.

    Attributes
    ----------
    alarm_s, onset_s : float [s]
        Time of the alarm, and of the last block before it where the CUSUM was at 0, from the
        watch's first sample.
    residual_rms : float
        RMS of the normalized residual since the onset [sigma].
    gain_factor : float
        Least-squares factor of the measured speed deviations on the predicted ones since the
        onset (1: the model's gain).
    """

    alarm_s: float
    onset_s: float
    residual_rms: float
    gain_factor: float

    def as_dict(self) -> dict:
        return {'alarm_s': self.alarm_s, 'onset_s': self.onset_s,
                'residual_rms': self.residual_rms, 'gain_factor': self.gain_factor}


class DriftWatch:
    """The residual of a model against the running loop and its CUSUM (module docstring).

    Feed it the commands and speeds as they come (:meth:`update`); ``alarm`` (B,) says which
    loop's model no longer holds, :meth:`change` what changed.
    """

    HISTORY_S = 10.0
    """Seconds of commands, speeds and predictions kept for :meth:`change` and a
    re-identification."""

    def __init__(self, model, ts: float, delay: float = 0.0, batch: int = 1,
                 settings: WatchSettings | None = None) -> None:
        self.settings = s = settings or WatchSettings()
        self.pred = Predictor(model, ts, delay, batch)
        self.ts = float(ts)
        self.batch = int(batch)
        self.h = cusum_threshold(s.arl_s / (s.block * ts), s.shift)
        self._cal_n = int(round(s.calibrate / ts))
        if self._cal_n < 10 * s.block:
            raise ValueError(f'calibrate {s.calibrate} s holds fewer than 10 blocks of '
                             f'{s.block} samples at {ts} s')
        self._a = 1.0 - math.exp(-ts / s.offset_tau)
        self.n = 0                     # samples seen
        self.started = False
        self.offset = np.zeros(batch)
        self.sigma = np.full(batch, np.nan)
        self.mu = np.full(batch, np.nan)
        self.sd = np.full(batch, np.nan)
        self.g = np.zeros(batch)
        self.alarm = np.zeros(batch, dtype=bool)
        self.alarm_n = np.full(batch, -1)
        self.onset_n = np.zeros(batch, dtype=int)
        self._zero_n = np.zeros(batch, dtype=int)
        self._blk = np.zeros((batch, 0))   # normalized residuals of the open block
        self._cal_e: list[np.ndarray] = []
        self._keep = int(round(self.HISTORY_S / ts))
        self.u_hist = np.zeros((batch, 0))
        self.y_hist = np.zeros((batch, 0))
        self.yh_hist = np.zeros((batch, 0))
        self.z_last = np.zeros(batch)

    @property
    def calibrated(self) -> bool:
        return bool(np.isfinite(self.sd).all())

    def update(self, u, y) -> np.ndarray:
        """Take the commands ``u`` and the speeds ``y`` (B, N) of the next ``N`` samples
        (each speed paired with the command answering it); returns the normalized residual
        (B, N) (NaN while calibrating). ``alarm`` and ``g`` are updated."""
        u = np.asarray(u, dtype=float).reshape(self.batch, -1)
        y = np.asarray(y, dtype=float).reshape(self.batch, -1)
        if u.shape != y.shape:
            raise ValueError(f'commands {u.shape} and speeds {y.shape} differ in shape')
        if not (np.isfinite(u).all() and np.isfinite(y).all()):
            raise ValueError('non-finite command or speed')
        if u.shape[1] == 0:
            return np.zeros((self.batch, 0))
        if not self.started:
            self.pred.reset(u[:, 0])
            self.offset = np.mean(y - self.pred.gain * u, axis=1)   # the first chunk's
            self.started = True
        yh = self.pred.predict(u)
        e = y - yh
        # the slow offset: an exponential mean o[n] = o[n-1] + a (e[n] - o[n-1])
        a = self._a
        off, _ = scipy.signal.lfilter([a], [1.0, a - 1.0], e, axis=1,
                                      zi=((1.0 - a) * self.offset)[:, None])
        self.offset = off[:, -1].copy()
        ec = e - off
        self._history(u, y, yh)
        n0 = self.n
        self.n += e.shape[1]
        z = np.full_like(ec, np.nan)
        if not self.calibrated:
            need = self._cal_n - n0
            self._cal_e.append(ec[:, :max(need, 0)])
            if need <= e.shape[1]:
                self._calibrate()
                z[:, need:] = self._blocks(ec[:, need:], n0 + need)
        else:
            z = self._blocks(ec, n0)
        if z.shape[1]:
            self.z_last = z[:, -1]
        return z

    def _history(self, u, y, yh) -> None:
        k = self._keep
        self.u_hist = np.concatenate([self.u_hist, u], axis=1)[:, -k:]
        self.y_hist = np.concatenate([self.y_hist, y], axis=1)[:, -k:]
        self.yh_hist = np.concatenate([self.yh_hist, yh], axis=1)[:, -k:]

    def _calibrate(self) -> None:
        s = self.settings
        ec = np.concatenate(self._cal_e, axis=1)
        self._cal_e = []
        med = np.median(ec, axis=1, keepdims=True)
        self.sigma = np.maximum(1.4826 * np.median(np.abs(ec - med), axis=1), s.sigma_min)
        L = s.block
        nb = ec.shape[1] // L
        zc = ec[:, :nb * L] / self.sigma[:, None]
        sb = np.log(np.mean(zc.reshape(self.batch, nb, L) ** 2, axis=2) + 1e-12)
        self.mu = sb.mean(axis=1)
        self.sd = np.maximum(sb.std(axis=1, ddof=1), 1e-3)

    def _blocks(self, ec: np.ndarray, n0: int) -> np.ndarray:
        z = ec / self.sigma[:, None]
        s = self.settings
        L = s.block
        k = 0.5 * s.shift
        pend = np.concatenate([self._blk, z], axis=1)
        nb = pend.shape[1] // L
        self._blk = pend[:, nb * L:]
        if nb == 0:
            return z
        ms = np.mean(pend[:, :nb * L].reshape(self.batch, nb, L) ** 2, axis=2)
        x = (np.log(ms + 1e-12) - self.mu[:, None]) / self.sd[:, None]
        # the block that ends at sample index `end` (from the watch's first sample)
        first_end = n0 + z.shape[1] - self._blk.shape[1] - (nb - 1) * L
        for b in range(nb):
            self.g = np.maximum(0.0, self.g + x[:, b] - k)
            end = first_end + b * L
            self._zero_n = np.where(self.g == 0.0, end, self._zero_n)
            new = (self.g > self.h) & ~self.alarm
            self.alarm_n = np.where(new, end, self.alarm_n)
            self.onset_n = np.where(new, self._zero_n, self.onset_n)
            self.alarm |= new
        return z

    def change(self, i: int = 0) -> Change | None:
        """The estimated change of loop ``i`` (None before its alarm)."""
        if not self.alarm[i]:
            return None
        n_hist = self.y_hist.shape[1]
        first = self.n - n_hist                  # sample index of the history's start
        a = max(int(self.onset_n[i]) - first, 0)
        y = self.y_hist[i, a:]
        yh = self.yh_hist[i, a:]
        e = (y - yh - self.offset[i]) / self.sigma[i]
        dy, dyh = y - y.mean(), yh - yh.mean()
        den = float(dyh @ dyh)
        gain = float(dy @ dyh) / den if den > 0 else math.nan
        return Change(alarm_s=float(self.alarm_n[i]) * self.ts,
                      onset_s=float(self.onset_n[i]) * self.ts,
                      residual_rms=float(np.sqrt(np.mean(e ** 2))) if e.size else math.nan,
                      gain_factor=gain)

    def rearm(self, model=None, delay: float | None = None) -> None:
        """Watch again from now: a new model (after a re-identification) or the same one;
        calibrates afresh."""
        batch = self.batch
        if model is not None:
            self.pred = Predictor(model, self.ts, self.pred.delay if delay is None
                                  else delay, batch)
        self.started = False
        self.sigma = np.full(batch, np.nan)
        self.mu = np.full(batch, np.nan)
        self.sd = np.full(batch, np.nan)
        self.g = np.zeros(batch)
        self.alarm = np.zeros(batch, dtype=bool)
        self.alarm_n = np.full(batch, -1)
        self._blk = np.zeros((batch, 0))
        self._cal_e = []
        self._cal_n = self.n + int(round(self.settings.calibrate / self.ts))


def perturbed(num, den, k: float, b: float, c: float) -> tuple[np.ndarray, np.ndarray]:
    """``num`` x ``k``, ``den[-2]`` x ``b`` (when the model has two poles or more),
    ``den[-1]`` x ``c``: the refit's parameterization (the same as a tuner's scenario)."""
    num = np.asarray(num, dtype=float) * k
    den = np.array(den, dtype=float)
    if den.size >= 3:
        den[-2] *= b
    den[-1] *= c
    return num, den


def dominant_pole(poles) -> complex:
    """The pole closest to the origin (of a conjugate pair the one with ``imag >= 0``)."""
    p = np.asarray(poles, dtype=complex)
    if not p.size:
        raise ValueError('no poles')
    p = p[p.imag >= 0]
    return complex(p[np.argmin(np.abs(p))])


class PoorExcitation(ValueError):
    """The window's command moved too little to refit the model from."""


def refit_window(num, den, delay: float, ts: float, u, y, burn: float = 0.3,
                 min_excitation: float = 0.02, max_delay: float = 20.0) -> dict:
    """Refit ``num/den`` (delay ``delay`` [s]) from a closed-loop window (module docstring).

    Parameters
    ----------
    num, den : sequence of float
        The current model [rad/s per V], a transfer function of low order.
    delay : float >= 0 [s]
    ts : float > 0 [s]
    u, y : array (N,)
        Commands [V] and speeds [rad/s] of the window, each speed with the command answering
        it.
    burn : float >= 0 [s]
        Not scored at the start.
    min_excitation : float > 0 [V]
        The command's standard deviation below which the window is refused.
    max_delay : float [samples]

    Returns
    -------
    dict
        ``num``, ``den``, ``delay_s``, ``factors`` (k, b, c), ``fit_percent`` (of the scored
        deviations), ``static_gain`` [rad/s per V], ``dominant_pole`` ([re, im] [1/s]),
        ``excitation`` (the command's standard deviation [V]), ``evaluations``.

    Raises
    ------
    PoorExcitation
        The command's standard deviation is below ``min_excitation``.
    ValueError
        A window too short for ``burn`` or with non-finite samples.
    """
    from scipy.optimize import least_squares

    from .nls import simulate_tf

    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    if u.shape != y.shape or u.ndim != 1:
        raise ValueError(f'refit: commands {u.shape} and speeds {y.shape} must be one window')
    if not (np.isfinite(u).all() and np.isfinite(y).all()):
        raise ValueError('refit: non-finite samples in the window')
    b0 = int(round(burn / ts))
    if u.size < b0 + 50:
        raise ValueError(f'refit: a window of {u.size} samples is too short for a burn-in of '
                         f'{b0}')
    exc = float(u.std())
    if exc < min_excitation:
        raise PoorExcitation(f'the command moved too little to refit the model: std '
                             f'{exc:.3g} V < {min_excitation:g} V (a dither would help)')
    dy = y[b0:] - y[b0:].mean()
    count = [0]

    def resid(theta) -> np.ndarray:
        k, b, c = np.exp(theta[:3])
        n2, d2 = perturbed(num, den, k, b, c)
        count[0] += 1
        ys = simulate_tf(n2, d2, ts, u, float(theta[3]))[b0:]
        e = (ys - ys.mean()) - dy
        return np.where(np.isfinite(e), e, 1e6)

    d0 = min(max(delay / ts, 0.0), max_delay)
    res = least_squares(resid, np.array([0.0, 0.0, 0.0, d0]),
                        bounds=([-2.0, -2.0, -2.0, 0.0], [2.0, 2.0, 2.0, float(max_delay)]),
                        method='trf', diff_step=1e-3, max_nfev=400)
    k, b, c = np.exp(res.x[:3])
    n2, d2 = perturbed(num, den, k, b, c)
    spread = float(np.linalg.norm(dy))
    fit = 100.0 * (1.0 - float(np.linalg.norm(res.fun)) / spread) if spread > 0 else -math.inf
    p = dominant_pole(np.roots(d2))
    return {'num': [float(v) for v in np.trim_zeros(n2, 'f')], 'den': [float(v) for v in d2],
            'delay_s': float(res.x[3]) * ts, 'factors': {'k': k, 'b': b, 'c': c},
            'fit_percent': fit, 'static_gain': float(n2[-1] / d2[-1]),
            'dominant_pole': [p.real, p.imag], 'excitation': exc,
            'evaluations': count[0]}
