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
noise estimate ``sigma`` (1.4826 x the median absolute residual of the ``calibrate`` seconds
after the first ``settle`` s, at least ``sigma_min``): ``z = (e - offset) / sigma``.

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
refit the current model (reduced to second order, :func:`second_order`, when it is of higher
order) by output error, ``theta = (log k, log b, log c, d)`` as
in :mod:`pmsm_acs_tuner.reidentify` (:func:`perturbed`: the numerator's gain and the last two
denominator coefficients as factors, and the input delay ``d`` [samples], started from the
model's delay and 2 and 5 samples more), from the model at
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
           'dominant_pole', 'second_order', 'FaultWatch', 'Pairing']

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
    settle : float >= 0 [s]
        After a start (or :meth:`DriftWatch.rearm`) the predictor runs this long before the
        calibration begins: its start at rest under the first command, and a loop that
        starts from rest, settle there.
    """

    block: int = 20
    calibrate: float = 4.0
    arl_s: float = 1.0e7
    shift: float = 3.0
    offset_tau: float = 2.0
    sigma_min: float = 0.01
    settle: float = 1.0

    def __post_init__(self) -> None:
        if int(self.block) != self.block or self.block < 2:
            raise ValueError(f'block {self.block!r} must be a whole number >= 2 of samples')
        if not (math.isfinite(self.settle) and self.settle >= 0):
            raise ValueError(f'settle {self.settle!r} must be >= 0 s')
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
        self._settle_n = int(round(s.settle / ts))
        self._cal_from = self._settle_n
        self._cal_n = self._settle_n + int(round(s.calibrate / ts))
        if self._cal_n - self._settle_n < 10 * s.block:
            raise ValueError(f'calibrate {s.calibrate} s holds fewer than 10 blocks of '
                             f'{s.block} samples at {ts} s')
        self._a = 1.0 - math.exp(-ts / s.offset_tau)
        self.n = 0                     # samples seen
        self.offset = np.zeros(batch)
        self.onset_n = np.zeros(batch, dtype=int)
        self._zero_n = np.zeros(batch, dtype=int)
        self._fresh()
        self._keep = int(round(self.HISTORY_S / ts))
        self.u_hist = np.zeros((batch, 0))
        self.y_hist = np.zeros((batch, 0))
        self.yh_hist = np.zeros((batch, 0))
        self.z_last = np.zeros(batch)

    def _fresh(self) -> None:
        """Uncalibrated, no alarm, the predictor to start again at the next sample."""
        batch = self.batch
        self.started = False
        self.sigma = np.full(batch, np.nan)
        self.mu = np.full(batch, np.nan)
        self.sd = np.full(batch, np.nan)
        self.g = np.zeros(batch)
        self.alarm = np.zeros(batch, dtype=bool)
        self.alarm_n = np.full(batch, -1)
        self._blk = np.zeros((batch, 0))   # normalized residuals of the open block
        self._cal_e: list[np.ndarray] = []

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
            skip = min(max(self._cal_from - n0, 0), ec.shape[1])
            self._cal_e.append(ec[:, skip:max(need, skip)])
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
        self._fresh()
        self._cal_from = self.n + self._settle_n
        self._cal_n = self._cal_from + int(round(self.settings.calibrate / self.ts))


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


def second_order(num, den) -> tuple[np.ndarray, np.ndarray, float]:
    """``num/den`` reduced to second order: its dominant pole pair (or its two slowest real
    poles) with its static gain, ``g p1 p2 / ((s - p1)(s - p2))``, and the lag of what was
    dropped as a delay [s] (the time constants of the other poles less those of the
    left-half-plane zeros, at least 0); a model of order two or less as it is (delay 0)."""
    from .lti import dc_gain, tf_to_zpk, validate_tf

    n, d = validate_tf(num, den)
    if d.size <= 3:
        return n, d, 0.0
    z = tf_to_zpk(n, d)
    poles = np.asarray(z.poles, dtype=complex)
    p1 = dominant_pole(poles)
    if abs(p1.imag) > 0:
        pair = [p1, p1.conjugate()]
    else:
        real = poles[np.abs(poles.imag) == 0]
        pair = list(real[np.argsort(np.abs(real))][:2])
    rest = list(poles)
    for q in pair:
        rest.pop(int(np.argmin(np.abs(np.asarray(rest) - q))))
    lag = float(np.sum(1.0 / np.abs(np.real(rest))))
    d2 = np.real(np.poly(pair))
    return np.array([dc_gain(n, d) * d2[-1]]), d2, max(lag, 0.0)


def refit_window(num, den, delay: float, ts: float, u, y, burn: float = 0.3,
                 min_excitation: float = 0.02, max_delay: float = 20.0) -> dict:
    """Refit ``num/den`` (delay ``delay`` [s]) from a closed-loop window (module docstring).

    Parameters
    ----------
    num, den : sequence of float
        The current model [rad/s per V] (above second order: :func:`second_order` of it).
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
    num, den, lag = second_order(num, den)
    delay = delay + lag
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
    res = None
    for d_start in sorted({d0, min(d0 + 2.0, max_delay), min(d0 + 5.0, max_delay)}):
        r = least_squares(resid, np.array([0.0, 0.0, 0.0, d_start]),
                          bounds=([-2.0, -2.0, -2.0, 0.0], [2.0, 2.0, 2.0, float(max_delay)]),
                          method='trf', diff_step=1e-3, max_nfev=200)
        if res is None or r.cost < res.cost:
            res = r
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


class FaultWatch:
    """Changes no retune can handle: the drive held at its torque limit, a stalled motor.

    * at the limit: ``|effort| >= (1 - tol) torque_limit`` [N m] (``JointState.effort``, the
      drive's active current as torque; :mod:`pmsm_identification.limits`) for ``limit_time``
      s without a break (0 ``torque_limit``: not checked);
    * stalled: ``|speed| <= stall_speed`` [rad/s] while ``|command| >= stall_command`` [V]
      for ``stall_time`` s without a break.

    :meth:`update` returns the first reason found (None: none). NaN efforts (a plant that
    measures none) never count.
    """

    def __init__(self, ts: float, torque_limit: float = 0.0, tol: float = 0.01,
                 limit_time: float = 0.2, stall_speed: float = 1.0,
                 stall_command: float = 0.5, stall_time: float = 0.5) -> None:
        for name, v in (('ts', ts), ('limit_time', limit_time), ('stall_time', stall_time)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f'{name} {v!r} must be > 0 s')
        if not (math.isfinite(torque_limit) and torque_limit >= 0):
            raise ValueError(f'torque_limit {torque_limit!r} must be >= 0 N m')
        self.ts = float(ts)
        self.torque_limit, self.tol = float(torque_limit), float(tol)
        self.stall_speed, self.stall_command = float(stall_speed), float(stall_command)
        self._n_limit = max(1, int(round(limit_time / ts)))
        self._n_stall = max(1, int(round(stall_time / ts)))
        self._at_limit = 0
        self._stalled = 0

    @staticmethod
    def _run_end(flags: np.ndarray, before: int) -> tuple[int, int]:
        """(the longest run of True including the carried ``before``, the run at the end)."""
        longest, run = 0, before
        for f in flags:
            run = run + 1 if f else 0
            longest = max(longest, run)
        return longest, run

    def update(self, u, y, effort) -> str | None:
        u = np.asarray(u, dtype=float)
        y = np.asarray(y, dtype=float)
        e = np.asarray(effort, dtype=float)
        reason = None
        if self.torque_limit > 0:
            at = np.abs(e) >= (1.0 - self.tol) * self.torque_limit   # NaN: False
            longest, self._at_limit = self._run_end(at, self._at_limit)
            if longest >= self._n_limit:
                peak = float(np.nanmax(np.abs(e)))
                reason = (f'the drive is at its torque limit ({self.torque_limit:.3g} N m, '
                          f'|torque| up to {peak:.3g} N m) for {longest * self.ts:.2f} s: the '
                          'load needs more than the drive can give')
        stall = (np.abs(y) <= self.stall_speed) & (np.abs(u) >= self.stall_command)
        longest, self._stalled = self._run_end(stall, self._stalled)
        if reason is None and longest >= self._n_stall:
            reason = (f'the motor is stalled: |speed| <= {self.stall_speed:g} rad/s under '
                      f'|command| >= {self.stall_command:g} V for {longest * self.ts:.2f} s')
        return reason


class Pairing:
    """Which command answers which speed sample, from two topics of their own.

    The controller answers sample ``n`` with command ``n``, but the two messages can reach a
    third node in either order, and one of them may come a sample late: a command's arrival
    tells its sample only up to one either way. So the offset between the counts (command
    ``i`` answers speed ``i + offset``) is found once from the data: over the first
    ``align_n`` commands the median of ``speeds received - 1 - i`` at each command's
    arrival, and of that value and its two neighbours the one whose pairs the model
    predicts best (:class:`Predictor`, the residual's variance after 100 samples). Then the
    pairs come by count. Messages lost (the controller off: samples unanswered) show as
    arrivals off that offset by more than one for ``lost_after`` commands in a row: the
    pairing aligns afresh (``realigned`` counts it, ``take`` says it).

    Parameters
    ----------
    predictor : callable
        ``predictor() -> Predictor`` of the current model (batch 1).
    """

    def __init__(self, predictor, align_n: int = 500, lost_after: int = 20,
                 keep: int = 2000) -> None:
        self._predictor = predictor
        self.align_n = int(align_n)
        self.lost_after = int(lost_after)
        self.keep = int(keep)
        self.realigned = 0
        self._fresh = False
        self._reset()

    def _reset(self) -> None:
        self._speeds: dict[int, tuple[float, float]] = {}
        self._commands: dict[int, float] = {}
        self._d: list[int] = []
        self.ns = self.nc = 0
        self.offset: int | None = None
        self._next = 0            # next command index to pair
        self._off_run = 0
        self._out: list[tuple[float, float, float, float]] = []

    def speed(self, y: float, effort: float = math.nan, stamp: float = math.nan) -> None:
        self._speeds[self.ns] = (float(y), float(effort), float(stamp))
        self.ns += 1
        self._pair()

    def command(self, u: float) -> None:
        d = self.ns - 1 - self.nc
        off = self.offset is not None and abs(d - self.offset) > 1
        if not off:                  # a command off the offset is not paired
            self._commands[self.nc] = float(u)
        self.nc += 1
        if self.offset is None:
            self._d.append(d)
            if len(self._d) >= self.align_n:
                self._align()
        else:
            self._off_run = self._off_run + 1 if off else 0
            if self._off_run >= self.lost_after:
                self.realigned += 1
                self._fresh = True
                self._reset()
                return
        self._pair()

    def _pairs(self, offset: int, start: int = 0) -> tuple[list[int], list[tuple]]:
        idx = [i for i in range(start, self.nc) if i in self._commands
               and i + offset in self._speeds]
        return idx, [(self._commands[i], *self._speeds[i + offset]) for i in idx]

    def _align(self) -> None:
        c = int(np.median(self._d))
        best, best_var = None, math.inf
        for o in (c - 1, c, c + 1):
            _, pairs = self._pairs(o)
            if len(pairs) < 200:
                continue
            a = np.asarray(pairs, dtype=float)
            p = self._predictor()
            p.reset(a[0, 0])
            e = a[100:, 1] - p.predict(a[:, 0])[0, 100:]
            var = float(np.var(e))
            if var < best_var:
                best, best_var = o, var
        if best is None:
            self._d = self._d[len(self._d) // 2:]     # not enough yet: keep collecting
            return
        self.offset = best
        self._next = 0

    def _pair(self) -> None:
        if self.offset is not None:
            while self._next < self.nc:
                i = self._next
                j = i + self.offset
                if j >= self.ns:
                    break                               # its speed is still to come
                u = self._commands.pop(i, None)
                ye = self._speeds.get(j)
                if u is not None and ye is not None and math.isfinite(u) \
                        and math.isfinite(ye[0]):
                    self._out.append((u, *ye))
                self._next += 1
        self._speeds.pop(self.ns - self.keep, None)      # one in, one out: kept bounded
        self._commands.pop(self.nc - self.keep, None)

    def take(self) -> tuple[list[tuple[float, float, float, float]], bool]:
        """The pairs ``(command, speed, effort, stamp)`` since the last call, and whether the
        pairing aligned afresh since then (a gap: the watch starts afresh)."""
        out, self._out = self._out, []
        fresh, self._fresh = self._fresh, False
        return out, fresh
