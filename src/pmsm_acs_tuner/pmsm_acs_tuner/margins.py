"""Margins of the discrete PID loop as the controller runs it: ZOH plant, I/O delay, the law.

The plant is ``G(s) = num(s) / den(s)`` (or zeros-poles-gain, or a state space: realized
by :func:`pmsm_identification.lti.as_state_space`, well-conditioned at any order) driven
through a zero-order hold at the loop period ``Ts``, with the loop's I/O delay ``d >= 0``:
the command ``u_k`` computed from the speed sampled at ``t_k = k Ts`` reaches the drive at
``t_k + d``. With ``d = m Ts + f`` (``m`` whole periods, ``0 <= f < Ts``) the plant input
over ``[t_k, t_k + f)`` is ``u_{k-m-1}`` and over ``[t_k + f, t_{k+1})`` it is ``u_{k-m}``.
Integrating exactly over the two pieces (the modified z-transform, in state space)::

    x_{k+1} = Ad x_k + B2 u_{k-m} + B1 u_{k-m-1}
            = Ad x_k + Bd u_{k-m} + B1 (u_{k-m-1} - u_{k-m})
    y_k     = C x_k

    Ad = e^{A Ts},   Bd = int_0^Ts e^{A s} ds B,   B2 = int_0^{Ts-f} e^{A s} ds B,
    B1 = e^{A (Ts-f)} int_0^f e^{A s} ds B = Bd - B2

(``f = 0``: ``B1 = 0``, a whole-period delay ``z^-m``). In the z domain::

    P(z) = z^-m C (zI - Ad)^-1 (B2 + B1 z^-1)

The controller is the law of ``pmsm_controller.law`` unsaturated, with its setpoint weights
off (they shape the reference path only, not the loop): integral updated after the output,
derivative through the first-order filter ``Tf`` (backward Euler, ``a = Ts / (Tf + Ts)``)::

    C(z) = Kp + Ki Ts / (z - 1) + Kd (a / Ts) (z - 1) / (z - (1 - a))

The loop gain is ``L(z) = C(z) P(z)`` (negative feedback). What :func:`loop_margins` gives,
on the unit circle ``z = e^{j w Ts}``, ``0 < w <= pi / Ts``:

* gain margin ``1 / |L|`` where the phase of ``L`` crosses -180 deg (``L`` real negative;
  ``w = pi / Ts`` included), the crossing closest to 1 in ratio when there are several, as
  ``control.margin`` picks it; ``inf`` where no crossing;
* phase margin ``arg L + 180 deg`` (wrapped to (-180, 180]) where ``|L| = 1``, the smallest in
  magnitude; ``inf`` where ``|L|`` never crosses 1;
* the modulus margin ``min |1 + L|`` (the inverse of the peak sensitivity);
* the closed-loop poles: the eigenvalues of the loop's state matrix (plant, delay line and the
  law's integral, filter and last-input states), their largest magnitude and ``stable``
  (``< 1``). Margins alone do not prove stability; ``stable`` does.

:func:`ultimate_gain` is the ultimate gain ``Ku`` and period ``Tu`` of the P-only loop of the
same sampled plant with its delay, :func:`integral_ultimate_gain` the smallest ``Ki`` that
destabilizes the I-only loop. Everything here is numpy and scipy; the tests cross-check it with
python-control.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass

import numpy as np
from pmsm_identification.lti import (
    DiscreteModel,
    StateSpace,
    as_state_space,
    delay_split,
    discretize_model,
    tf_realization,
    validate_tf,
)

__all__ = ['SampledPlant', 'LoopMargins', 'sample_plant', 'sample_model', 'as_sampled_plant',
           'split_delay', 'pid_response', 'loop_matrix', 'closed_loop_poles',
           'spectral_radius', 'loop_margins', 'grid_margins', 'ultimate_gain',
           'integral_ultimate_gain', 'pid_loop_analysis']

# Frequency grid of the margin search: log-spaced over (0, pi / Ts], in units of w Ts.
_THETA_MIN = 1e-5
_N_GRID = 4000


def split_delay(io_delay: float, ts: float) -> tuple[int, float]:
    """``io_delay = m ts + f`` with ``m`` whole periods and ``0 <= f < ts`` [s].

    A fraction within ``1e-9 ts`` of 0 or of ``ts`` is taken as a whole period, so that a
    delay written as a multiple of the period (``0.002`` at 1 kHz) is whole.
    """
    if not (math.isfinite(io_delay) and io_delay >= 0.0):
        raise ValueError(f'io_delay must be finite and >= 0 [s], got {io_delay!r}')
    if not (math.isfinite(ts) and ts > 0.0):
        raise ValueError(f'ts must be > 0 [s], got {ts!r}')
    q = io_delay / ts
    m = math.floor(q)
    f = io_delay - m * ts
    if f <= 1e-9 * ts:
        f = 0.0
    elif ts - f <= 1e-9 * ts:
        m, f = m + 1, 0.0
    return int(m), float(f)


@dataclass(frozen=True)
class SampledPlant:
    """ZOH plant at period ``ts`` with the input delay ``io_delay = whole ts + frac``.

    ``x_{k+1} = ad x_k + bd u_{k-whole} + b1 (u_{k-whole-1} - u_{k-whole})``,
    ``y_k = cd x_k`` (module docstring). ``model`` is the delay-free ZOH model (``ad``,
    ``bd``, ``cd`` are its arrays).
    """

    model: DiscreteModel
    b1: np.ndarray
    io_delay: float
    whole: int
    frac: float

    @property
    def ad(self) -> np.ndarray:
        return self.model.ad

    @property
    def bd(self) -> np.ndarray:
        return self.model.bd

    @property
    def cd(self) -> np.ndarray:
        return self.model.cd

    @property
    def ts(self) -> float:
        return self.model.ts

    @property
    def nx(self) -> int:
        return self.model.nx

    @property
    def b2(self) -> np.ndarray:
        """Input vector of ``u_{k-whole}`` (``bd - b1``)."""
        return self.bd - self.b1

    @property
    def n_delay(self) -> int:
        """Past commands the plant still needs: ``whole``, plus one with a fraction."""
        return self.whole + (1 if self.frac > 0.0 else 0)

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A, B, C)`` with input ``u_k`` of the plant and its delay line.

        State ``[x, u_{k-1}, ..., u_{k-n_delay}]``, ``x_{k+1} = A x_k + B u_k``,
        ``y_k = C x_k``.
        """
        nx, nd, m = self.nx, self.n_delay, self.whole
        n = nx + nd
        a = np.zeros((n, n))
        b = np.zeros(n)
        c = np.zeros(n)
        a[:nx, :nx] = self.ad
        c[:nx] = self.cd
        # u_{k-m}: the input itself (m = 0) or delay state m; u_{k-m-1}: delay state m + 1.
        if m == 0:
            b[:nx] = self.b2
        else:
            a[:nx, nx + m - 1] += self.b2
        if self.frac > 0.0:
            a[:nx, nx + m] += self.b1
        if nd:
            b[nx] = 1.0
            for j in range(1, nd):
                a[nx + j, nx + j - 1] = 1.0
        return a, b, c

    def response(self, theta) -> np.ndarray:
        """``P(e^{j theta})`` for ``theta = w Ts`` [rad] (array)."""
        theta = np.asarray(theta, dtype=float)
        z = np.exp(1j * theta)
        nx = self.nx
        eye = np.eye(nx)
        zz = z.reshape(-1)
        # (zI - Ad)^-1 (B2 + B1 / z), one small solve per frequency (batched).
        mats = zz[:, None, None] * eye[None] - self.ad[None]
        rhs = self.b2[None, :] + self.b1[None, :] / zz[:, None]
        with np.errstate(all='ignore'):
            xs = np.linalg.solve(mats, rhs[..., None])[..., 0]
        p = (xs @ self.cd) * z.reshape(-1) ** (-self.whole)
        return p.reshape(theta.shape)

    def transfer_function(self) -> tuple[np.ndarray, np.ndarray]:
        """``P(z) = num(z) / den(z)``, coefficients in descending powers of ``z``."""
        import scipy.signal

        a, b, c = self.state_space()
        num, den = scipy.signal.ss2tf(a, b[:, None], c[None, :], np.zeros((1, 1)))
        num = np.asarray(num[0], dtype=float)
        # ss2tf leaves rounding residue in the leading coefficients (spurious roots)
        num[np.abs(num) <= 1e-12 * np.max(np.abs(num))] = 0.0
        return np.trim_zeros(num, 'f'), np.asarray(den, dtype=float)


def sample_plant(num, den, ts: float, io_delay: float = 0.0) -> SampledPlant:
    """ZOH-discretize ``num/den`` at ``ts`` [s] with the input delay ``io_delay`` [s].

    ``Ad``, ``Bd``, ``Cd`` are those of :func:`pmsm_identification.lti.discretize` (the same
    realization and arithmetic), ``B1 = e^{A (Ts-f)} int_0^f e^{A s} ds B`` from the same
    realization discretized over ``Ts - f`` and ``f``
    (:func:`pmsm_identification.lti.delay_split`). With ``den`` None, ``num`` is a model as
    :func:`sample_model` takes it.
    """
    if den is None:
        return sample_model(num, ts, io_delay)
    num, den = validate_tf(num, den)
    return _sample(tf_realization(num, den), ts, io_delay, num, den)


def sample_model(model, ts: float, io_delay: float = 0.0) -> SampledPlant:
    """:func:`sample_plant` of a model given as zeros-poles-gain or state space (anything
    :func:`pmsm_identification.lti.as_state_space` takes: ``StateSpace``, ``Zpk`` or a
    ``(num, den)``, ``(zeros, poles, gain)`` or ``(A, B, C, D)`` tuple), in its own state
    coordinates."""
    return _sample(as_state_space(model), ts, io_delay)


def _sample(ss: StateSpace, ts: float, io_delay: float, num=None, den=None) -> SampledPlant:
    whole, frac = split_delay(float(io_delay), float(ts))
    from scipy.signal import BadCoefficients

    with warnings.catch_warnings():
        warnings.simplefilter('ignore', BadCoefficients)
        model = discretize_model(ss, ts, num=num, den=den)
        b1 = delay_split(ss, ts, frac) if frac > 0.0 else np.zeros(model.nx)
    return SampledPlant(model=model, b1=np.ascontiguousarray(b1), io_delay=float(io_delay),
                        whole=whole, frac=frac)


def as_sampled_plant(plant) -> SampledPlant:
    """A :class:`SampledPlant` as is; a delay-free ``DiscreteModel`` as one with no delay."""
    if isinstance(plant, SampledPlant):
        return plant
    if isinstance(plant, DiscreteModel):
        return SampledPlant(model=plant, b1=np.zeros(plant.nx), io_delay=0.0, whole=0,
                            frac=0.0)
    raise TypeError(f'need a SampledPlant or a DiscreteModel, got {type(plant).__name__}')


def _gains(kp, ki, kd) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    kp, ki, kd = np.broadcast_arrays(*(np.atleast_1d(np.asarray(g, dtype=float))
                                       for g in (kp, ki, kd)))
    if kp.ndim != 1:
        raise ValueError('gains must be scalars or 1-D (batch,)')
    if not (np.all(np.isfinite(kp)) and np.all(np.isfinite(ki)) and np.all(np.isfinite(kd))):
        raise ValueError('gains must be finite')
    return kp, ki, kd


def _filter_a(ts: float, d_filter_tau: float) -> float:
    if not (math.isfinite(d_filter_tau) and d_filter_tau >= 0.0):
        raise ValueError(f'd_filter_tau must be finite and >= 0 [s], got {d_filter_tau!r}')
    return ts / (d_filter_tau + ts)


def pid_response(kp, ki, kd, ts: float, d_filter_tau: float, theta) -> np.ndarray:
    """``C(e^{j theta})`` of the law's discrete PID, shape ``(B, N)`` for gains ``(B,)``."""
    kp, ki, kd = _gains(kp, ki, kd)
    a = _filter_a(ts, d_filter_tau)
    z = np.exp(1j * np.asarray(theta, dtype=float))[None, :]
    with np.errstate(divide='ignore', invalid='ignore'):
        integ = ts / (z - 1.0)
        deriv = (a / ts) * (z - 1.0) / (z - (1.0 - a))
    return kp[:, None] + ki[:, None] * integ + kd[:, None] * deriv


def loop_matrix(plant, kp, ki, kd, d_filter_tau: float) -> np.ndarray:
    """State matrices ``(B, n, n)`` of the unsaturated closed loops, zero reference.

    State ``[xa, I, df, s_prev]`` with ``xa`` the plant and its delay line
    (:meth:`SampledPlant.state_space`), ``s = -C xa``::

        df' = (1 - a) df + (a / Ts) (s - s_prev),   v = -kp C xa + I + kd df'
        I'  = I - ki Ts C xa,   s_prev' = s,   xa' = A xa + B v

    A candidate with ``ki = 0`` has no integral state (its I is a constant offset).
    """
    p = as_sampled_plant(plant)
    kp, ki, kd = _gains(kp, ki, kd)
    ap, bp, cp = p.state_space()
    ts = p.ts
    a = _filter_a(ts, d_filter_tau)
    na = ap.shape[0]
    n = na + 3
    nb = kp.shape[0]
    ix, ii, idf, isp = slice(0, na), na, na + 1, na + 2
    df_row = np.zeros(n)
    df_row[ix] = -(a / ts) * cp
    df_row[idf] = 1.0 - a
    df_row[isp] = -(a / ts)
    v_rows = kd[:, None] * df_row[None, :]
    v_rows[:, ix] += -kp[:, None] * cp[None, :]
    has_i = ki != 0.0
    v_rows[:, ii] = np.where(has_i, 1.0, 0.0)
    m = np.zeros((nb, n, n))
    m[:, ix, :] = bp[None, :, None] * v_rows[:, None, :]
    m[:, ix, ix] += ap[None]
    m[:, ii, ix] = -(ki * ts)[:, None] * cp[None, :]
    m[:, ii, ii] = np.where(has_i, 1.0, 0.0)
    m[:, idf, :] = df_row[None, :]
    m[:, isp, ix] = -cp[None, :]
    return m


def closed_loop_poles(plant, kp, ki, kd, d_filter_tau: float) -> np.ndarray:
    """Closed-loop poles ``(B, n)`` (complex) of :func:`loop_matrix`."""
    return np.linalg.eigvals(loop_matrix(plant, kp, ki, kd, d_filter_tau))


def spectral_radius(plant, kp, ki, kd, d_filter_tau: float) -> np.ndarray:
    """Largest closed-loop pole magnitude ``(B,)``; ``< 1``: the unsaturated loop is stable."""
    return np.max(np.abs(closed_loop_poles(plant, kp, ki, kd, d_filter_tau)), axis=1)


@dataclass(frozen=True)
class LoopMargins:
    """Margins and poles of one loop (see the module docstring).

    Attributes
    ----------
    gain_margin : float [-]
        ``1 / |L|`` at the phase crossover (inf: none).
    gain_margin_db : float [dB]
    phase_margin_deg : float [deg]
        (inf: no gain crossover.)
    phase_crossover_rad_s, gain_crossover_rad_s : float [rad/s]
        Where the gain and the phase margin are read (nan: none).
    modulus_margin : float [-]
        ``min |1 + L|`` over the unit circle.
    max_pole_magnitude : float
    stable : bool
        All closed-loop poles inside the unit circle.
    """

    gain_margin: float
    gain_margin_db: float
    phase_margin_deg: float
    phase_crossover_rad_s: float
    gain_crossover_rad_s: float
    modulus_margin: float
    max_pole_magnitude: float
    stable: bool

    def as_dict(self) -> dict:
        """JSON-safe (non-finite -> None)."""
        out = {}
        for k, v in asdict(self).items():
            if isinstance(v, float) and not math.isfinite(v):
                v = None
            out[k] = v
        return out


def _grid(ts: float) -> np.ndarray:
    th = np.geomspace(_THETA_MIN, math.pi, _N_GRID)
    th[-1] = math.pi
    return th


def _crossings(f: np.ndarray) -> np.ndarray:
    """Indices ``i`` with a sign change of ``f`` between ``i`` and ``i + 1`` (along -1)."""
    s = np.sign(f)
    return (s[..., :-1] * s[..., 1:]) < 0


def loop_margins(plant, kp: float, ki: float, kd: float, d_filter_tau: float) -> LoopMargins:
    """Margins and poles of one PID loop on the sampled plant (refined crossings)."""
    from scipy.optimize import brentq, minimize_scalar

    p = as_sampled_plant(plant)
    ts = p.ts

    def lresp(theta):
        th = np.atleast_1d(theta)
        return pid_response(kp, ki, kd, ts, d_filter_tau, th)[0] * p.response(th)

    th = _grid(ts)
    lv = lresp(th)
    lv[-1] = complex(lv[-1].real, 0.0)        # z = -1: L is real there
    # phase crossovers: Im L changes sign with Re L < 0; and w = pi / Ts when L(-1) < 0
    wpc, gms = [], []
    im = lv.imag
    for i in np.flatnonzero(_crossings(im[:-1])):
        r = brentq(lambda t: float(lresp(t)[0].imag), th[i], th[i + 1], xtol=1e-14,
                   rtol=1e-13)
        v = lresp(r)[0]
        if v.real < 0:
            wpc.append(r / ts)
            gms.append(-1.0 / v.real)
    if lv[-1].real < 0:
        wpc.append(math.pi / ts)
        gms.append(-1.0 / lv[-1].real)
    # gain crossovers: |L| = 1
    lm = np.log(np.abs(lv))
    wgc, pms = [], []
    for i in np.flatnonzero(_crossings(lm)):
        r = brentq(lambda t: float(np.log(np.abs(lresp(t)[0]))), th[i], th[i + 1],
                   xtol=1e-14, rtol=1e-13)
        ang = math.degrees(np.angle(lresp(r)[0]))
        wgc.append(r / ts)
        pms.append(((ang % 360.0) + 360.0) % 360.0 - 180.0)
    if gms:
        gms_a = np.asarray(gms)
        k = int(np.argmin(np.abs(np.log(gms_a))))
        gm, wg = float(gms_a[k]), float(wpc[k])
    else:
        gm, wg = math.inf, math.nan
    if pms:
        k = int(np.argmin(np.abs(pms)))
        pm, wp = float(pms[k]), float(wgc[k])
    else:
        pm, wp = math.inf, math.nan
    # modulus margin: the grid minimum of |1 + L|, refined between its neighbours
    d = np.abs(1.0 + lv)
    k = int(np.argmin(d))
    sm = float(d[k])
    lo, hi = th[max(k - 1, 0)], th[min(k + 1, th.size - 1)]
    if hi > lo:
        res = minimize_scalar(lambda t: float(np.abs(1.0 + lresp(t)[0])), bounds=(lo, hi),
                              method='bounded', options={'xatol': 1e-12})
        sm = min(sm, float(res.fun))
    rho = float(spectral_radius(p, kp, ki, kd, d_filter_tau)[0])
    gm_db = 20.0 * math.log10(gm) if math.isfinite(gm) and gm > 0 else (
        math.inf if gm == math.inf else math.nan)
    return LoopMargins(gain_margin=gm, gain_margin_db=gm_db, phase_margin_deg=pm,
                       phase_crossover_rad_s=wg, gain_crossover_rad_s=wp,
                       modulus_margin=sm, max_pole_magnitude=rho, stable=bool(rho < 1.0))


def grid_margins(plant, kp, ki, kd, d_filter_tau: float,
                 n: int = 1000) -> tuple[np.ndarray, np.ndarray]:
    """Gain margin [dB] and phase margin [deg] of a batch ``(B,)``, from a log grid of ``n``
    frequencies with linear interpolation between grid points (no refinement: for screening
    many candidates; within a fraction of a dB / degree of :func:`loop_margins`). Same
    choice of crossing as :func:`loop_margins`; inf where there is none.
    """
    p = as_sampled_plant(plant)
    ts = p.ts
    th = np.geomspace(_THETA_MIN, math.pi, n)
    th[-1] = math.pi
    lv = pid_response(kp, ki, kd, ts, d_filter_tau, th) * p.response(th)[None, :]
    lv[:, -1] = lv[:, -1].real
    nb = lv.shape[0]
    # phase crossovers: linear interpolation of Im L, Re L at the root
    im, re = lv.imag, lv.real
    cross = _crossings(im[:, :-1])
    with np.errstate(divide='ignore', invalid='ignore'):
        w = im[:, :-2] / (im[:, :-2] - im[:, 1:-1])
        re_x = re[:, :-2] + w * (re[:, 1:-1] - re[:, :-2])
        gm_x = np.where(cross & (re_x < 0), -1.0 / re_x, np.nan)
    gm_end = np.where(re[:, -1] < 0, -1.0 / re[:, -1], np.nan)
    gms = np.concatenate([gm_x, gm_end[:, None]], axis=1)
    with np.errstate(divide='ignore', invalid='ignore'):
        score = np.abs(np.log(gms))
    has = np.isfinite(score).any(axis=1)
    k = np.argmin(np.where(np.isfinite(score), score, np.inf), axis=1)
    gm = np.where(has, gms[np.arange(nb), k], np.inf)
    # gain crossovers: linear interpolation of log |L|, and of the phase (unwrapped)
    with np.errstate(divide='ignore'):
        lm = np.log(np.abs(lv))
    ph = np.unwrap(np.angle(lv), axis=1)
    cross = _crossings(lm)
    with np.errstate(divide='ignore', invalid='ignore'):
        w = lm[:, :-1] / (lm[:, :-1] - lm[:, 1:])
        ph_x = np.degrees(ph[:, :-1] + w * (ph[:, 1:] - ph[:, :-1]))
    pms = np.where(cross, np.mod(ph_x, 360.0) - 180.0, np.nan)
    has = cross.any(axis=1)
    k = np.argmin(np.where(cross, np.abs(pms), np.inf), axis=1)
    pm = np.where(has, pms[np.arange(nb), k], np.inf)
    with np.errstate(divide='ignore', invalid='ignore'):
        gm_db = np.where(np.isinf(gm), np.inf, 20.0 * np.log10(gm))
    return gm_db, pm


def _bisect_unstable(radius, hi: float) -> float:
    """Smallest ``k`` in ``(0, hi]`` with ``radius(k) >= 1`` (inf if ``radius(hi) < 1``)."""
    if radius(hi) < 1.0:
        return math.inf
    lo = 0.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if radius(mid) < 1.0 else (lo, mid)
        if hi - lo <= 1e-12 * hi:
            break
    return hi


def ultimate_gain(plant, kp_max: float = 1e3) -> tuple[float, float]:
    """Ultimate gain ``Ku`` [V per output unit] and period ``Tu`` [s] of the P-only loop.

    ``Ku`` is the smallest ``kp`` for which ``A - kp B C`` (the plant with its delay line) has
    an eigenvalue on the unit circle (bisection on the spectral radius), ``Tu = 2 pi Ts /
    |arg(lambda)|`` from that eigenvalue. ``(inf, nan)`` if the loop is stable up to
    ``kp_max``.
    """
    p = as_sampled_plant(plant)
    a, b, c = p.state_space()
    bc = np.outer(b, c)

    def radius(k):
        return float(np.max(np.abs(np.linalg.eigvals(a - k * bc))))

    ku = _bisect_unstable(radius, kp_max)
    if not math.isfinite(ku):
        return math.inf, math.nan
    ev = np.linalg.eigvals(a - ku * bc)
    lam = ev[np.argmax(np.abs(ev))]
    ang = abs(np.angle(lam))
    return ku, (2.0 * math.pi * p.ts / ang) if ang > 0 else math.nan


def integral_ultimate_gain(plant, ki_max: float = 1e6) -> float:
    """Smallest ``Ki`` [V per output unit s] that destabilizes the I-only loop
    ``C(z) = Ki Ts / (z - 1)`` on the sampled plant (inf: stable up to ``ki_max``)."""
    p = as_sampled_plant(plant)

    def radius(k):
        return float(spectral_radius(p, 0.0, k, 0.0, 0.0)[0])

    return _bisect_unstable(radius, ki_max)


def pid_loop_analysis(num, den, kp: float, ki: float, kd: float, ts: float,
                      d_filter_tau: float, io_delay: float = 0.0) -> dict:
    """The loop of the law's PID on ``num/den`` (or a model as :func:`sample_model` takes it,
    ``den`` None) at ``ts`` with ``io_delay``, as a dict.

    Keys: ``ts``, ``io_delay``, ``d_filter_tau``, ``kp``, ``ki``, ``kd``, the fields of
    :class:`LoopMargins` (JSON-safe: None where not finite), and ``ultimate_gain`` [V per
    output unit] / ``ultimate_period`` [s] of the P-only loop of the same sampled plant.
    """
    plant = sample_plant(num, den, ts, io_delay)
    m = loop_margins(plant, kp, ki, kd, d_filter_tau)
    ku, tu = ultimate_gain(plant)
    out = {'ts': float(ts), 'io_delay': float(io_delay), 'd_filter_tau': float(d_filter_tau),
           'kp': float(kp), 'ki': float(ki), 'kd': float(kd), **m.as_dict(),
           'ultimate_gain': ku if math.isfinite(ku) else None,
           'ultimate_period': tu if math.isfinite(tu) else None}
    return out
