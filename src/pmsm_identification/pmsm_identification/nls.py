"""Output-error nonlinear least-squares identification of low-order transfer functions.

Model structures are named like MATLAB's ``tfest(data, np, nz)``: ``p1`` (one pole), ``p2``
(two poles, the paper's ``k / (a s^2 + b s + c)``, Table 1), ``p2z1`` (two poles, one zero),
``p3`` (three poles); a suffix ``dN`` adds an input delay of ``N`` whole samples.

Parameterization (stable by construction, scale free)
-----------------------------------------------------
The denominator is a product of quadratic factors and at most one real factor::

    den(s) = prod_i (s^2 + b_i s + c_i) * (s + p)          b_i, c_i, p > 0

a polynomial of degree <= 2 is Hurwitz iff its coefficients are positive, and every real
polynomial factors so, hence every stable model is reachable. These are fitted as
``log b_i, log c_i, log p``: coefficients of 1e1 and 1e4 move alike. The numerator is written
with the static gain ``g`` and the zeros' coefficients ``q_j`` in normalized time
``s tau`` (``tau`` fixed from the starting model)::

    num(s) = g den(0) (1 + sum_j q_j (s tau)^j)

so ``theta = [log b_i, log c_i, log p, g, q_j]``.

Output error
------------
The model is discretized with a zero-order hold at the data's period ``ts`` (the DAC holds
each command over one period), giving ``Gd(z) = Bd(z) / Ad(z)``; the plant is taken at rest
under the first input sample ``u[0]`` (every experiment starts so), so the simulated output is::

    yhat = g u[0] + lfilter(Bd, Ad, u[n - d] - u[0])      (u[n - d] = u[0] for n < d)

and ``scipy.optimize.least_squares`` minimizes ``sum (yhat - y)^2`` over ``theta``
(Levenberg-Marquardt; forward-difference Jacobian whose perturbed models are discretized in
one batch: :func:`_zoh_batch`). Starting values come from an ARX least-squares fit
(``y[n] + a_1 y[n-1] + ... = b_1 u[n-1-d] + ...``) whose discrete poles are mapped to
``s = ln(z) / ts`` and projected into the stable region, with the gain then solved linearly;
larger structures also start from the fitted smaller ones.

Input delay
-----------
Each structure is fitted at the delays ``d = 0..max_delay`` (default 5 samples,
:data:`DEFAULT_MAX_DELAY`; :func:`fit_candidates` says how the search is kept cheap); the
delay is then chosen by validation with the parsimony rule
(:func:`pmsm_identification.validation.identify`), or by the lowest cost in :func:`fit_all`.

Standard errors
---------------
With the Jacobian ``J`` of the residuals at the optimum, ``sigma^2 = |r|^2 / (N - n_theta)`` and
``cov(theta) = sigma^2 (J^T J)^-1``; the coefficients' covariance follows by the delta method,
``cov(c) = (dc/dtheta) cov(theta) (dc/dtheta)^T``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.optimize
import scipy.signal

from . import families

__all__ = ['Structure', 'FittedModel', 'parse_structure', 'DEFAULT_STRUCTURES',
           'DEFAULT_MAX_DELAY', 'check_data', 'fit_structure', 'fit_candidates', 'fit_all',
           'simulate_tf', 'zoh_tf', 'arx_fit', 'split_samples', 'frequency_response']



@dataclass(frozen=True)
class Structure:
    """A model structure: ``n_poles`` poles, ``n_zeros`` zeros, ``delay`` samples of input delay.

    Attributes
    ----------
    n_poles : int in 1..4
    n_zeros : int in 0..n_poles-1
    delay : float >= 0 [samples]
        Whole or fractional (a fraction ``f`` of a period: the held command switches ``f ts``
        into the period, integrated exactly; module docstring).
    fit_delay : bool
        The delay is a fitted parameter (``delay`` its start), not a fixed value.
    """

    n_poles: int
    n_zeros: int = 0
    delay: float = 0
    fit_delay: bool = False

    def __post_init__(self) -> None:
        if not 1 <= self.n_poles <= 4:
            raise ValueError(f'n_poles must be in 1..4, got {self.n_poles}')
        if not 0 <= self.n_zeros < self.n_poles:
            raise ValueError(f'n_zeros must be in 0..{self.n_poles - 1}, got {self.n_zeros}')
        if not (math.isfinite(self.delay) and self.delay >= 0):
            raise ValueError(f'delay must be >= 0 samples, got {self.delay}')

    @property
    def name(self) -> str:
        s = f'p{self.n_poles}'
        if self.n_zeros:
            s += f'z{self.n_zeros}'
        if self.delay:
            s += f'd{_delay_text(self.delay)}'
        return s

    @property
    def whole_delay(self) -> bool:
        """The delay is a whole number of samples."""
        return float(self.delay).is_integer()

    @property
    def n_theta(self) -> int:
        """Number of continuous parameters (poles, gain, zeros)."""
        return self.n_poles + 1 + self.n_zeros

    @property
    def n_params(self) -> int:
        """Parameter count used by the parsimony rule (a delay, whole or fitted, counts as
        one)."""
        return self.n_theta + (1 if self.delay or self.fit_delay else 0)

    def with_delay(self, delay: float, fit: bool = False) -> Structure:
        d = float(delay)
        return Structure(self.n_poles, self.n_zeros, int(d) if d.is_integer() else d, fit)


def _delay_text(d: float) -> str:
    """A delay in samples as the structure names write it: ``2``, ``1.37``."""
    d = float(d)
    return str(int(d)) if d.is_integer() else f'{d:.2f}'.rstrip('0').rstrip('.')


def split_samples(delay: float) -> tuple[int, float]:
    """``delay = m + f`` [samples], ``m`` whole, ``0 <= f < 1`` (a fraction within 1e-9 of a
    whole sample is taken as whole)."""
    d = float(delay)
    m = math.floor(d)
    f = d - m
    if f <= 1e-9:
        f = 0.0
    elif 1.0 - f <= 1e-9:
        m, f = m + 1, 0.0
    return int(m), float(f)


def parse_structure(name: str) -> Structure:
    """``'p2'``, ``'p2z1'``, ``'p3d2'``, ``'p2d1.5'``... -> :class:`Structure`: a family of
    :mod:`pmsm_identification.families` with an optional delay (``ValueError`` naming the
    problem if malformed or of no registered family)."""
    fam, d = families.split(name)
    return Structure(fam.n_poles, fam.n_zeros, int(d) if d.is_integer() else d)


DEFAULT_STRUCTURES = families.DEFAULT
"""The structures a fit tries by default: the registry's default families."""
DEFAULT_MAX_DELAY = 5
"""Input delays searched by default [samples]: software-timed I/O adds at least one."""


# --------------------------------------------------------------------------- parameterization
_LOG_MIN = -60.0
_FAST = 200.0     # poles beyond 200/ts [rad/s] act as a pure gain at the data's rate
_SCAN_TOL = 1e-4   # relative tolerance of the fits that only rank the delays
_FD_REL = math.sqrt(np.finfo(float).eps)    # relative finite-difference step


def _polymul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise polynomial product (descending powers): ``(B, m) x (B, k) -> (B, m + k - 1)``."""
    m, k = a.shape[1], b.shape[1]
    out = np.zeros((a.shape[0], m + k - 1))
    for j in range(k):
        out[:, j:j + m] += a * b[:, j:j + 1]
    return out


def _den_batch(th_den: np.ndarray, n_poles: int, ts: float | None = None) -> np.ndarray:
    """Monic denominators ``(B, n_poles + 1)`` from log factor parameters ``(B, n_poles)``;
    with ``ts`` the factors are clipped at ``|s| ~ 200 / ts`` (far beyond Nyquist: keeps
    ``expm`` cheap and ``exp`` finite)."""
    th = np.atleast_2d(np.asarray(th_den, dtype=float))
    hi = math.log(_FAST / ts) if ts else 60.0
    den = np.ones((th.shape[0], 1))
    i = 0
    for _ in range(n_poles // 2):
        b = np.exp(np.clip(th[:, i], _LOG_MIN, hi))
        c = np.exp(np.clip(th[:, i + 1], 2 * _LOG_MIN, 2 * hi))
        den = _polymul(den, np.stack([np.ones_like(b), b, c], axis=1))
        i += 2
    if n_poles % 2:
        p = np.exp(np.clip(th[:, i], _LOG_MIN, hi))
        den = _polymul(den, np.stack([np.ones_like(p), p], axis=1))
    return den


def _den_from_theta(th_den: np.ndarray, n_poles: int, ts: float | None = None) -> np.ndarray:
    """One monic denominator from log factor parameters (see :func:`_den_batch`)."""
    return _den_batch(np.asarray(th_den, dtype=float)[None, :], n_poles, ts)[0]


def _tf_batch(theta: np.ndarray, st: Structure, tau: float, ts: float | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
    """``(num (B, n_zeros + 1), den (B, n_poles + 1))`` of a batch of ``theta (B, n_theta)``."""
    theta = np.atleast_2d(theta)
    npl, nz = st.n_poles, st.n_zeros
    den = _den_batch(theta[:, :npl], npl, ts)
    g = theta[:, npl]
    q = theta[:, npl + 1:] * tau ** np.arange(1, nz + 1)
    # 1 + sum q_j (s tau)^j in descending powers of s
    poly = np.concatenate([q[:, ::-1], np.ones((theta.shape[0], 1))], axis=1)
    return (g * den[:, -1])[:, None] * poly, den


def _tf_from_theta(theta: np.ndarray, st: Structure, tau: float, ts: float | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    num, den = _tf_batch(np.asarray(theta, dtype=float)[None, :], st, tau, ts)
    return num[0], den[0]


def _theta_den_from_poles(poles: np.ndarray, n_poles: int) -> np.ndarray:
    """Stable continuous poles (any order, conjugates paired) -> log factor parameters."""
    poles = np.asarray(poles, dtype=complex)
    re_ = np.minimum(poles.real, -1e-6)
    poles = re_ + 1j * poles.imag
    cplx = sorted([p for p in poles if p.imag > 1e-9], key=lambda p: -abs(p))
    real = sorted([p.real for p in poles if abs(p.imag) <= 1e-9])
    quads: list[tuple[float, float]] = []
    for p in cplx:
        quads.append((-2.0 * p.real, abs(p) ** 2))
    while len(quads) < n_poles // 2 and len(real) >= 2:
        r1, r2 = real.pop(), real.pop()     # pair the slowest remaining reals
        quads.append((-(r1 + r2), r1 * r2))
    th = []
    for b, c in quads[: n_poles // 2]:
        th += [math.log(max(b, 1e-9)), math.log(max(c, 1e-12))]
    if n_poles % 2:
        if real:
            p = -real[0]
        elif cplx:
            p = abs(cplx[0])
        else:
            p = 1.0
        th.append(math.log(max(p, 1e-9)))
    return np.asarray(th, dtype=float)


def _tau_of(den: np.ndarray) -> float:
    """Characteristic time ``den(0) ** (-1/n)`` [s] of a monic denominator."""
    n = den.size - 1
    return float(den[-1] ** (-1.0 / n))


# --------------------------------------------------------------------------- simulation
def _expm_batch(a: np.ndarray) -> np.ndarray:
    """``expm`` of each small matrix of ``a (B, k, k)``: scaling and squaring with a degree-14
    Taylor series, each matrix scaled by its own power of two.

    Plain numpy on purpose: ``scipy.linalg.expm`` goes through a multi-threaded BLAS whose
    thread start-up costs ~1 ms per call on a loaded machine (100x its idle cost), and the
    fit calls this thousands of times. After scaling ``||a / 2^s||_1 <= 1/2`` the truncation
    error is below ``0.5^15 / 15! ~ 2e-17``.
    """
    a = np.asarray(a, dtype=float)
    nrm = np.max(np.sum(np.abs(a), axis=-2), axis=-1)            # 1-norm of each matrix
    nrm = np.where(np.isfinite(nrm), nrm, 0.0)       # a non-finite matrix stays non-finite
    s = np.ceil(np.log2(np.maximum(nrm, 0.5) / 0.5)).astype(int)
    a = a / np.exp2(s)[:, None, None]
    eye = np.eye(a.shape[-1])
    r = eye + a / 14.0
    for k in range(13, 0, -1):
        r = eye + (a @ r) / k
    for j in range(int(s.max(initial=0))):
        r = r @ r if j < s.min() else np.where((s > j)[:, None, None], r @ r, r)
    return r


def _expm_small(a: np.ndarray) -> np.ndarray:
    """``expm(a)`` of one small matrix (:func:`_expm_batch`)."""
    return _expm_batch(np.asarray(a, dtype=float)[None])[0]


def _charpoly(a: np.ndarray) -> np.ndarray:
    """``det(zI - a)`` of each matrix of ``a (B, n, n)``: ``(B, n + 1)``, leading 1
    (Faddeev-LeVerrier, exact in n matrix products; n <= 4 here)."""
    b, n, _ = a.shape
    out = np.empty((b, n + 1))
    out[:, 0] = 1.0
    eye = np.eye(n)
    mk = np.broadcast_to(eye, a.shape)
    for k in range(1, n + 1):
        am = a @ mk
        ck = -np.trace(am, axis1=1, axis2=2) / k
        out[:, k] = ck
        mk = am + ck[:, None, None] * eye
    return out


def _markov_poly(a_poly: np.ndarray, c: np.ndarray, ad: np.ndarray, x: np.ndarray
                 ) -> np.ndarray:
    """``sum_k (sum_j a_j h_{k-j}) z^-k`` for ``k = 1..n`` with the Markov parameters
    ``h_k = c Ad^(k-1) x`` (batched): the numerator of ``c (zI - Ad)^-1 x`` over ``det``."""
    b, n1 = a_poly.shape
    n = n1 - 1
    h = np.empty((b, n))
    for k in range(n):
        h[:, k] = np.einsum('bi,bi->b', c, x)
        x = np.einsum('bij,bj->bi', ad, x)
    out = np.zeros((b, n1))
    for k in range(1, n1):
        out[:, k] = np.einsum('bj,bj->b', a_poly[:, :k], h[:, k - 1::-1])
    return out


def _zoh_batch(num: np.ndarray, den: np.ndarray, ts: float, frac: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """ZOH discretization of a batch: ``num (B, <= n + 1)``, monic ``den (B, n + 1)`` ->
    ``(Bd, Ad)`` in powers of ``z^-1``, ``Ad[:, 0] = 1``; ``Bd`` is ``(B, n + 1)``, or
    ``(B, n + 2)`` with a fractional input delay ``frac (B,)`` in ``[0, 1)`` samples.

    Controllable canonical form, one ``expm([[A, B], [0, 0]] ts)`` per model (batched);
    ``Ad(z) = det(zI - Ad)`` and ``Bd(z) = Dd Ad(z) + sum_k (sum_j a_j h_{k-j}) z^-k`` from the
    Markov parameters ``h_k = C Ad^(k-1) Bd``. With the fraction ``f`` the held input switches
    ``f ts`` into the period: ``x+ = Ad x + B2 u_k + B1 u_{k-1}`` with
    ``B1 = e^{A (1-f) ts} int_0^{f ts} e^{A s} ds B`` and ``B2 = Bd - B1``, so
    ``Bd(z) = B2(z) + z^-1 B1(z)`` (strictly proper models only).
    """
    b, n1 = den.shape
    n = n1 - 1
    numf = np.zeros((b, n1))
    numf[:, n1 - num.shape[1]:] = num
    d = numf[:, 0]
    c = numf[:, 1:] - d[:, None] * den[:, 1:]

    def aug(scale):
        m = np.zeros((b, n1, n1))
        m[:, 0, :n] = -den[:, 1:] * scale[:, None]
        if n > 1:
            m[:, 1:n, :n - 1] = np.eye(n - 1)[None] * scale[:, None, None]
        m[:, 0, n] = scale
        return _expm_batch(m)

    e = aug(np.full(b, float(ts)))
    ad = e[:, :n, :n]
    bd = e[:, :n, n]
    a_poly = _charpoly(ad)
    if frac is None or not np.any(frac > 0.0):
        b_poly = d[:, None] * a_poly + _markov_poly(a_poly, c, ad, bd)
        if frac is not None:
            b_poly = np.concatenate([b_poly, np.zeros((b, 1))], axis=1)
        return b_poly, a_poly
    if np.any(d != 0.0):
        raise ValueError('a fractional input delay needs a strictly proper model')
    f = np.clip(np.asarray(frac, dtype=float), 0.0, 1.0)
    head = aug(f * ts)                     # over f ts: its Bd
    rest = aug((1.0 - f) * ts)             # over (1 - f) ts: its Ad
    b1 = np.einsum('bij,bj->bi', rest[:, :n, :n], head[:, :n, n])
    b2 = bd - b1
    out = np.zeros((b, n1 + 1))
    out[:, :n1] = _markov_poly(a_poly, c, ad, b2)
    out[:, 1:] += _markov_poly(a_poly, c, ad, b1)
    return out, a_poly


def zoh_tf(num, den, ts: float, frac: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """ZOH-discretized transfer function ``(Bd, Ad)`` in powers of ``z^-1`` (``Ad[0] = 1``).

    Realizes ``num/den`` in controllable canonical form, takes ``expm([[A, B], [0, 0]] ts)``
    and returns ``Ad(z) = det(zI - Ad)`` and ``Bd(z)`` from the Markov parameters
    (:func:`_zoh_batch`); with a fractional input delay ``frac`` in ``(0, 1)`` samples
    ``Bd`` has one coefficient more (the input of the period before).
    """
    num = np.atleast_1d(np.asarray(num, float))
    den = np.atleast_1d(np.asarray(den, float))
    num = num / den[0]
    den = den / den[0]
    if num.size > den.size:
        raise ValueError(f'improper model: {num.size - 1} zeros, {den.size - 1} poles')
    fr = np.array([float(frac)]) if frac else None
    b, a = _zoh_batch(num[None, :], den[None, :], ts, fr)
    return b[0], a[0]


def frequency_response(num, den, ts: float, w, delay: float = 0.0) -> np.ndarray:
    """``P(e^{j w ts})`` of ``num/den`` ZOH-sampled at ``ts`` with an input delay of ``delay``
    samples (whole and fractional parts), at frequencies ``w`` [rad/s]: what the measured
    frequency response of :mod:`pmsm_identification.frequency` estimates."""
    from .frequency import discrete_response

    m, f = split_samples(delay)
    bd, ad = zoh_tf(num, den, ts, f)
    return discrete_response(bd, ad, w, ts, m)


def _delayed(du: np.ndarray, delay: int) -> np.ndarray:
    """``du[n - delay]`` (0 before the record)."""
    if not delay:
        return du
    out = np.zeros_like(du)
    if delay < du.size:
        out[delay:] = du[:-delay]
    return out


def simulate_tf(num, den, ts: float, u: np.ndarray, delay: float = 0) -> np.ndarray:
    """Output of ``num/den`` (ZOH at ``ts`` [s], ``delay`` samples, whole or fractional) to
    ``u``, at rest at ``u[0]``.

    Parameters
    ----------
    num, den : sequence of float
        Continuous transfer function, descending powers of ``s``.
    ts : float > 0 [s]
    u : ndarray, shape (N,)
        Input samples.
    delay : float >= 0 [samples]

    Returns
    -------
    y : ndarray, shape (N,)
    """
    u = np.asarray(u, dtype=float)
    m, f = split_samples(delay)
    bd, ad = zoh_tf(num, den, ts, f)
    return _sim(bd, ad, float(num[-1] / den[-1]), u, m)


def _sim(bd, ad, gain, u, delay):
    u0 = u[0]
    return gain * u0 + scipy.signal.lfilter(bd, ad, _delayed(u - u0, delay))


def _responses(thetas: np.ndarray, st: Structure, tau: float, ts: float, u0: float,
               du: np.ndarray, du_raw: np.ndarray | None = None) -> np.ndarray:
    """Responses ``(B, N)`` of a batch of parameter vectors to the deviation input from rest
    at ``u0``: ``du`` already delayed by a whole ``st.delay``; with a fractional or fitted
    delay (``st.fit_delay``: the last entry of each theta, in samples) ``du_raw``
    undelayed. A non-finite response is 1e150 throughout."""
    thetas = np.atleast_2d(thetas)
    nb = thetas.shape[0]
    num, den = _tf_batch(thetas[:, :st.n_theta], st, tau, ts)
    gain = num[:, -1] / den[:, -1]
    out = np.empty((nb, du.size))
    if st.fit_delay or not st.whole_delay:
        d = thetas[:, -1] if st.fit_delay else np.full(nb, float(st.delay))
        d = np.clip(np.nan_to_num(d, nan=0.0), 0.0, float(du.size))
        whole = np.floor(d)
        frac = d - whole
        bd, ad = _zoh_batch(num, den, ts, frac)
        raw = du if du_raw is None else du_raw
        for i in range(nb):
            out[i] = gain[i] * u0 + scipy.signal.lfilter(bd[i], ad[i],
                                                          _delayed(raw, int(whole[i])))
    else:
        bd, ad = _zoh_batch(num, den, ts)
        for i in range(nb):
            out[i] = gain[i] * u0 + scipy.signal.lfilter(bd[i], ad[i], du)
    bad = ~np.all(np.isfinite(out), axis=1)
    out[bad] = 1e150
    return out


# --------------------------------------------------------------------------- data checks
def check_data(u, y, min_samples: int = 200, min_input_span: float = 0.05,
               what: str = 'data') -> tuple[np.ndarray, np.ndarray]:
    """Validate an input/output record; ``ValueError`` with a clear reason otherwise.

    Parameters
    ----------
    u, y : array_like, shape (N,)
        Input [V] and output samples.
    min_samples : int
        Fewer samples than this is an error.
    min_input_span : float [V]
        The input must vary by at least this much (peak to peak), else too little excitation.
    """
    u = np.asarray(u, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if u.shape != y.shape:
        raise ValueError(f'{what}: input and output lengths differ ({u.size} vs {y.size})')
    if u.size < min_samples:
        raise ValueError(f'{what}: too few samples ({u.size} < {min_samples})')
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(y))):
        raise ValueError(f'{what}: non-finite samples')
    span = float(np.ptp(u))
    if span < min_input_span:
        raise ValueError(f'{what}: too little excitation (input varies by {span:.3g} V, '
                         f'need >= {min_input_span:g} V)')
    if float(np.ptp(y)) <= 0.0:
        raise ValueError(f'{what}: the output does not move (constant {y[0]:.4g})')
    return u, y


# --------------------------------------------------------------------------- ARX start
def arx_fit(u: np.ndarray, y: np.ndarray, n: int, delay: int = 0
            ) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares ARX ``y[k] + sum a_i y[k-i] = sum_{j=1..n} b_j u[k-j-delay] + e``.

    Returns ``(a, b)`` with ``a = [1, a_1..a_n]``, ``b = [0, b_1..b_n]`` (``z^-1`` powers,
    after the delay), on deviations from the first sample.
    """
    u = np.asarray(u, float) - u[0]
    y = np.asarray(y, float) - y[0]
    m = n + delay
    rows = y.size - m
    cols = [-y[m - i: m - i + rows] for i in range(1, n + 1)]
    cols += [u[m - j - delay: m - j - delay + rows] for j in range(1, n + 1)]
    cols.append(np.ones(rows))
    phi = np.stack(cols, axis=1)
    scale = np.maximum(np.linalg.norm(phi, axis=0), 1e-300)
    sol, *_ = np.linalg.lstsq(phi / scale, y[m:], rcond=None)
    sol = sol / scale
    return np.concatenate([[1.0], sol[:n]]), np.concatenate([[0.0], sol[n:2 * n]])


def _poles_from_arx(a: np.ndarray, ts: float) -> np.ndarray:
    z = np.roots(a)
    out = []
    nyq = math.pi / ts
    for zi in z:
        r = abs(zi)
        r = min(max(r, 1e-6), 0.9995)
        ang = float(np.angle(zi))
        s = complex(math.log(r) / ts, ang / ts)
        if abs(ang) > 0.5 * math.pi:      # negative-real or near-Nyquist roots: noise fits
            s = complex(-0.5 * nyq, 0.0)
        out.append(s)
    return np.asarray(out)


# --------------------------------------------------------------------------- fitting
@dataclass
class FittedModel:
    """A fitted structure: continuous ``num/den`` (``den[0] = 1``) in the data's units.

    Attributes
    ----------
    structure : Structure
    num, den : ndarray
        Descending powers of ``s``; ``num`` has ``n_zeros + 1`` coefficients.
    num_std, den_std : ndarray
        Standard errors of the coefficients (``den_std[0] = 0``, the leading 1 is fixed).
    ts : float [s]
        Sample period of the estimation data.
    fit_percent : float
        Estimation-data fit (MATLAB compare NRMSE, percent).
    cost : float
        ``0.5 sum r^2`` at the optimum.
    nfev : int
        Model simulations spent, all starts together.
    """

    structure: Structure
    num: np.ndarray
    den: np.ndarray
    num_std: np.ndarray
    den_std: np.ndarray
    ts: float
    fit_percent: float
    cost: float
    nfev: int
    theta: np.ndarray = field(repr=False)
    tau: float = field(repr=False)

    @property
    def name(self) -> str:
        return self.structure.name

    @property
    def delay(self) -> float:
        """Input delay [samples of ``ts``], whole or fractional."""
        return self.structure.delay

    @property
    def delay_s(self) -> float:
        """Input delay [s]."""
        return float(self.structure.delay) * self.ts

    def response(self, w, ts: float | None = None) -> np.ndarray:
        """Frequency response of the sampled model with its delay at ``w`` [rad/s]
        (:func:`frequency_response`; ZOH at ``ts``, default the fit's period)."""
        return frequency_response(self.num, self.den, self.ts if ts is None else ts, w,
                                  self.delay)

    @property
    def gain(self) -> float:
        """Static gain ``num(0)/den(0)``."""
        return float(self.num[-1] / self.den[-1])

    def simulate(self, u, ts: float | None = None) -> np.ndarray:
        """Response to ``u`` from rest at ``u[0]`` (ZOH at ``ts``, default the fit's period)."""
        return simulate_tf(self.num, self.den, self.ts if ts is None else ts,
                           np.asarray(u, float), self.delay)

    def poles(self) -> np.ndarray:
        return np.roots(self.den)


def _fit_percent(y, yhat) -> float:
    den = np.linalg.norm(y - np.mean(y))
    if den == 0.0:
        return float('-inf')
    return float(100.0 * (1.0 - np.linalg.norm(y - yhat) / den))


def _gain_ls(st: Structure, th_den: np.ndarray, q: np.ndarray, tau: float, u, y, ts
             ) -> float:
    """Static gain that best fits ``y`` for fixed poles and zeros (linear least squares)."""
    theta = np.concatenate([th_den, [1.0], q])
    num, den = _tf_from_theta(theta, st, tau, ts)
    h = simulate_tf(num, den, ts, u, st.delay)
    hh = float(h @ h)
    return float(h @ y / hh) if hh > 0 else 1.0


def _starts(st: Structure, u, y, ts, prior: list[FittedModel], arx_start: bool = True
            ) -> list[tuple[np.ndarray, float]]:
    """Candidate ``(theta, tau)`` starting points for ``st``."""
    starts = []
    npl, nz = st.n_poles, st.n_zeros
    pole_sets = []
    try:
        if arx_start:
            a, _ = arx_fit(u, y, npl, split_samples(st.delay)[0])
            pole_sets.append(_poles_from_arx(a, ts))
    except np.linalg.LinAlgError:
        pass
    for m in prior:          # a smaller fitted model plus extra fast/slow poles
        p = m.poles()
        if p.size >= npl:
            continue
        fast = float(np.max(np.abs(p))) if p.size else 1.0 / ts
        for mult in (3.0, 10.0):
            extra = [-mult * fast] * (npl - p.size)
            pole_sets.append(np.concatenate([p, extra]))
    for m in prior:
        if m.poles().size == npl:
            pole_sets.append(m.poles())
    for poles in pole_sets:
        th_den = _theta_den_from_poles(poles, npl)
        den = _den_from_theta(th_den, npl, ts)
        tau = _tau_of(den)
        q = np.zeros(nz)
        g = _gain_ls(st, th_den, q, tau, u, y, ts)
        starts.append((np.concatenate([th_den, [g], q]), tau))
    return starts


def fit_structure(structure: Structure | str, u, y, ts: float,
                  prior: list[FittedModel] | None = None, max_nfev: int = 400,
                  arx_start: bool = True, warm: FittedModel | None = None,
                  tol: float = 1e-10, max_starts: int | None = None) -> FittedModel:
    """Fit one structure to ``(u, y)`` sampled at ``ts`` [s] by output-error NLS.

    Parameters
    ----------
    structure : Structure or str
    u, y : array_like, shape (N,)
        Input [V] and output [output unit]; the plant at rest at ``u[0]`` when the record
        starts.
    ts : float > 0 [s]
    prior : list of FittedModel, optional
        Already fitted (smaller) models used as extra starting points.
    max_nfev : int
        Budget of model simulations per start (Jacobians included).
    arx_start : bool
        Start from the ARX fit of the structure too (else only from ``prior`` and ``warm``).
    warm : FittedModel, optional
        A fit of the same structure (at any delay) to start from as it is (with
        ``structure.fit_delay``, from its poles, zeros and gain at ``structure.delay``).
    tol : float > 0
        Relative tolerance on the cost and the step (``ftol``, ``xtol``).
    max_starts : int, optional
        Run the optimizer only from this many starts, those of the lowest initial cost.

    With ``structure.fit_delay`` the input delay [samples] is fitted too (one more
    parameter, started at ``structure.delay``, kept in ``0..N``); the result's structure
    carries the fitted value.

    Returns
    -------
    FittedModel

    Raises
    ------
    ValueError
        Bad data (see :func:`check_data`) or no start converged to a finite cost.
    """
    st = parse_structure(structure) if isinstance(structure, str) else structure
    fd = bool(st.fit_delay)
    u = np.asarray(u, float)
    y = np.asarray(y, float)
    if not (math.isfinite(ts) and ts > 0):
        raise ValueError(f'ts must be a positive period, got {ts!r}')
    if y.size <= st.n_theta + st.delay + st.n_poles + 1:
        raise ValueError(f'too few samples ({y.size}) for structure {st.name}')
    best = None
    starts = _starts(st, u, y, ts, prior or [], arx_start)
    if warm is not None:
        if (warm.structure.n_poles, warm.structure.n_zeros) != (st.n_poles, st.n_zeros):
            raise ValueError(f'warm start {warm.name} is not of structure {st.name}')
        starts.append((warm.theta[:st.n_theta].copy(), warm.tau))
    if fd:
        starts = [(np.concatenate([th, [float(st.delay)]]), tau) for th, tau in starts]
    u0 = float(u[0])
    du_raw = u - u0
    du = du_raw if fd or not st.whole_delay else _delayed(du_raw, int(st.delay))
    sims = [0]

    def responses(th):
        return _responses(th, st, tau_now[0], ts, u0, du, du_raw)

    tau_now = [1.0]
    if max_starts is not None and len(starts) > max_starts:
        cost0 = []
        for th, tau in starts:
            tau_now[0] = tau
            cost0.append(float(np.sum((responses(th[None, :])[0] - y) ** 2)))
        sims[0] += len(starts)
        starts = [starts[k] for k in np.argsort(cost0, kind='stable')[:max_starts]]
    for theta0, tau in starts:
        cache: dict = {}
        tau_now[0] = tau

        def resid(th, cache=cache):
            r = responses(th[None, :])[0] - y
            sims[0] += 1
            cache['x'], cache['r'] = th.copy(), r
            return r

        def jac(th, cache=cache):
            # forward differences, every perturbed model in one batch (scipy's '2-point' step)
            r0 = cache['r'] if np.array_equal(cache.get('x'), th) else resid(th)
            h = _FD_REL * np.where(th >= 0, 1.0, -1.0) * np.maximum(1.0, np.abs(th))
            h = (th + h) - th
            rp = responses(th[None, :] + np.diag(h)) - y
            sims[0] += th.size
            return ((rp - r0) / h[:, None]).T

        try:
            res = scipy.optimize.least_squares(
                resid, theta0, jac=jac, method='lm', x_scale='jac',
                max_nfev=max(10, max_nfev // (theta0.size + 1)), xtol=tol, ftol=tol)
        except (ValueError, np.linalg.LinAlgError, FloatingPointError):
            continue
        if np.isfinite(res.cost) and (best is None or res.cost < best[0].cost):
            best = (res, tau)
    nfev = sims[0]
    if best is None:
        raise ValueError(f'structure {st.name}: no starting point converged')
    res, tau = best
    theta = res.x
    if fd:
        theta[-1] = min(max(float(theta[-1]), 0.0), float(y.size))
        d_fit = float(theta[-1])
        st = Structure(st.n_poles, st.n_zeros, int(d_fit) if d_fit.is_integer() else d_fit,
                       True)
    num, den = _tf_from_theta(theta[:st.n_theta], st, tau, ts)
    yhat = y + res.fun
    # Standard errors: cov(theta) from the Jacobian, mapped to coefficients (delta method).
    jac = np.asarray(res.jac, float)
    dof = max(1, y.size - theta.size)
    sigma2 = 2.0 * res.cost / dof
    cov_th = sigma2 * np.linalg.pinv(jac.T @ jac)

    def coefs(th):
        n, d = _tf_from_theta(th[:st.n_theta], st, tau, ts)
        return np.concatenate([n[-(st.n_zeros + 1):], d[1:]])

    c0 = coefs(theta)
    dc = np.empty((c0.size, theta.size))
    for j in range(theta.size):
        h = 1e-6 * max(1.0, abs(theta[j]))
        tp = theta.copy()
        tp[j] += h
        tm = theta.copy()
        tm[j] -= h
        dc[:, j] = (coefs(tp) - coefs(tm)) / (2 * h)
    std = np.sqrt(np.maximum(np.diag(dc @ cov_th @ dc.T), 0.0))
    nn = st.n_zeros + 1
    return FittedModel(
        structure=st, num=num[-nn:].copy(), den=den.copy(), num_std=std[:nn],
        den_std=np.concatenate([[0.0], std[nn:]]), ts=float(ts),
        fit_percent=_fit_percent(y, yhat), cost=float(res.cost), nfev=int(nfev),
        theta=theta.copy(), tau=float(tau))


def fit_candidates(u, y, ts: float, structures=DEFAULT_STRUCTURES,
                   max_delay: int = DEFAULT_MAX_DELAY, min_samples: int = 200,
                   fractional: bool = True) -> list[list[FittedModel]]:
    """Fit every structure at every input delay ``0..max_delay`` [samples].

    A structure named with a delay (``p2d1``) is fitted at that delay only. Structures are
    fitted smallest first; per structure:

    1. delay 0 from the ARX start and the smaller structures' delay-0 fits (each plus a fast
       pole, 3x and 10x its fastest);
    2. each delay ``d = 1, 2, ...`` by one LM run to a relative tolerance of 1e-4 (enough to
       rank the delays) from the start of the lowest cost among: the ARX fit at ``d``, the
       smaller structures' fits at ``d`` (plus a fast pole) and this structure's fit at
       ``d - 1``; up to ``max_delay`` or until the cost has risen at two delays in a row
       (the search assumes the cost rises on both sides of the best delay);
    3. if a delay ``d > 0`` has the lowest cost, its fit continued to the full tolerance
       (1e-10);
    4. with ``fractional`` (and ``max_delay > 0``), the delay fitted as a continuous
       parameter in ``0..max_delay`` from the best whole delay (and from half a sample on
       either side): software-timed I/O and a drive's filters give delays that are no whole
       number of periods (2 ms at 100 Hz is 0.2 samples). Its name carries the value
       (``p2d1.37``); a value that rounds to a whole delay already fitted is not added.

    So delay 0 and a better delay are fitted as fully as a structure without the search; the
    other delays are ranked.

    Returns
    -------
    list of list of FittedModel
        Per structure (in the order of ``structures``) its fits, by increasing delay
        (``FittedModel.delay``; the search may stop before ``max_delay``).
    """
    u, y = check_data(u, y, min_samples=min_samples, what='estimation data')
    sts = [parse_structure(s) if isinstance(s, str) else s for s in structures]
    if not sts:
        raise ValueError('no model structure to fit')
    max_delay = int(max_delay)
    if max_delay < 0:
        raise ValueError(f'max_delay must be >= 0 samples, got {max_delay}')
    order = sorted(range(len(sts)), key=lambda i: (sts[i].n_theta, i))
    fitted: dict[int, list[FittedModel]] = {}
    for i in order:
        st = sts[i]
        smaller = [c for j, cs in fitted.items() for c in cs
                   if sts[j].n_poles <= st.n_poles]

        def prior(d, smaller=smaller):
            return [c for c in smaller if c.delay == d]

        if st.delay:
            fitted[i] = [fit_structure(st, u, y, ts, prior=prior(st.delay))]
            continue
        cands = [fit_structure(st, u, y, ts, prior=prior(0))]
        rises = 0
        for d in range(1, max_delay + 1):
            cands.append(fit_structure(st.with_delay(d), u, y, ts, prior=prior(d),
                                       warm=cands[-1], tol=_SCAN_TOL, max_starts=1))
            rises = rises + 1 if cands[-1].cost > cands[-2].cost else 0
            if rises == 2:          # two rises in a row: the best delay is behind
                break
        d = min(range(len(cands)), key=lambda k: cands[k].cost)
        if d > 0:
            again = fit_structure(st.with_delay(d), u, y, ts, arx_start=False, warm=cands[d])
            again.nfev += cands[d].nfev
            cands[d] = again
        if fractional and max_delay > 0:
            frac = _fit_fractional(st, u, y, ts, cands[d], max_delay)
            if frac is not None and frac.name not in {c.name for c in cands}:
                cands.append(frac)
        fitted[i] = cands
    return [fitted[i] for i in range(len(sts))]


def _fit_fractional(st: Structure, u, y, ts: float, best: FittedModel, max_delay: int
                    ) -> FittedModel | None:
    """The structure with its delay fitted (continuous, in ``0..max_delay`` samples) from the
    best whole-delay fit ``best``, started at its delay and half a sample either side; the
    lowest cost (None if no start converged)."""
    out = None
    nfev = 0
    d0 = float(best.delay)
    for start in (d0, d0 + 0.5, d0 - 0.5):
        if not 0.0 <= start <= max_delay:
            continue
        try:
            m = fit_structure(st.with_delay(start, fit=True), u, y, ts, arx_start=False,
                              warm=best)
        except ValueError:
            continue
        nfev += m.nfev
        if m.delay <= max_delay and (out is None or m.cost < out.cost):
            out = m
    if out is not None:
        out.nfev = nfev
    return out


def fit_all(u, y, ts: float, structures=DEFAULT_STRUCTURES,
            max_delay: int = DEFAULT_MAX_DELAY, min_samples: int = 200) -> list[FittedModel]:
    """Fit every structure (:func:`fit_candidates`); each structure's delay in
    ``0..max_delay`` [samples] is the one of the lowest estimation cost (the name then carries
    ``dN``). :func:`pmsm_identification.validation.identify` chooses the delay by validation
    with the parsimony rule instead.

    Returns
    -------
    list of FittedModel, in the order of ``structures``.
    """
    return [min(cs, key=lambda m: m.cost)
            for cs in fit_candidates(u, y, ts, structures, max_delay, min_samples)]
