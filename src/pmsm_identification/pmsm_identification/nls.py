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
(Levenberg-Marquardt, finite-difference Jacobian). Starting values come from an ARX
least-squares fit (``y[n] + a_1 y[n-1] + ... = b_1 u[n-1-d] + ...``) whose discrete poles are
mapped to ``s = ln(z) / ts`` and projected into the stable region, with the gain then solved
linearly; larger structures also start from the fitted smaller ones.

Standard errors
---------------
With the Jacobian ``J`` of the residuals at the optimum, ``sigma^2 = |r|^2 / (N - n_theta)`` and
``cov(theta) = sigma^2 (J^T J)^-1``; the coefficients' covariance follows by the delta method,
``cov(c) = (dc/dtheta) cov(theta) (dc/dtheta)^T``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np
import scipy.optimize
import scipy.signal

__all__ = ['Structure', 'FittedModel', 'parse_structure', 'DEFAULT_STRUCTURES', 'check_data',
           'fit_structure', 'fit_all', 'simulate_tf', 'zoh_tf', 'arx_fit']

_NAME_RX = re.compile(r'^p(\d)(?:z(\d))?(?:d(\d+))?$')


@dataclass(frozen=True)
class Structure:
    """A model structure: ``n_poles`` poles, ``n_zeros`` zeros, ``delay`` samples of input delay.

    Attributes
    ----------
    n_poles : int in 1..4
    n_zeros : int in 0..n_poles-1
    delay : int >= 0 [samples]
    """

    n_poles: int
    n_zeros: int = 0
    delay: int = 0

    def __post_init__(self) -> None:
        if not 1 <= self.n_poles <= 4:
            raise ValueError(f'n_poles must be in 1..4, got {self.n_poles}')
        if not 0 <= self.n_zeros < self.n_poles:
            raise ValueError(f'n_zeros must be in 0..{self.n_poles - 1}, got {self.n_zeros}')
        if self.delay < 0:
            raise ValueError(f'delay must be >= 0 samples, got {self.delay}')

    @property
    def name(self) -> str:
        s = f'p{self.n_poles}'
        if self.n_zeros:
            s += f'z{self.n_zeros}'
        if self.delay:
            s += f'd{self.delay}'
        return s

    @property
    def n_theta(self) -> int:
        """Number of continuous parameters (poles, gain, zeros)."""
        return self.n_poles + 1 + self.n_zeros

    @property
    def n_params(self) -> int:
        """Parameter count used by the parsimony rule (a delay counts as one)."""
        return self.n_theta + (1 if self.delay else 0)

    def with_delay(self, delay: int) -> Structure:
        return Structure(self.n_poles, self.n_zeros, int(delay))


def parse_structure(name: str) -> Structure:
    """``'p2'``, ``'p2z1'``, ``'p3d2'``... -> :class:`Structure` (``ValueError`` if malformed)."""
    m = _NAME_RX.match(name.strip())
    if not m:
        raise ValueError(f'unknown model structure {name!r} (expected like p1, p2, p2z1, p3, '
                         'p2d1)')
    return Structure(int(m.group(1)), int(m.group(2) or 0), int(m.group(3) or 0))


DEFAULT_STRUCTURES = ('p1', 'p2', 'p2z1', 'p3')


# --------------------------------------------------------------------------- parameterization
_LOG_MIN = -60.0
_FAST = 200.0     # poles beyond 200/ts [rad/s] act as a pure gain at the data's rate


def _den_from_theta(th_den: np.ndarray, n_poles: int, ts: float | None = None) -> np.ndarray:
    """Monic denominator from log factor parameters; with ``ts`` the factors are clipped at
    ``|s| ~ 200 / ts`` (far beyond Nyquist: keeps ``expm`` cheap and ``exp`` finite)."""
    hi = math.log(_FAST / ts) if ts else 60.0
    den = np.ones(1)
    i = 0
    for _ in range(n_poles // 2):
        b = math.exp(min(max(th_den[i], _LOG_MIN), hi))
        c = math.exp(min(max(th_den[i + 1], 2 * _LOG_MIN), 2 * hi))
        den = np.convolve(den, [1.0, b, c])
        i += 2
    if n_poles % 2:
        den = np.convolve(den, [1.0, math.exp(min(max(th_den[i], _LOG_MIN), hi))])
    return den


def _tf_from_theta(theta: np.ndarray, st: Structure, tau: float, ts: float | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    npl = st.n_poles
    den = _den_from_theta(theta[:npl], npl, ts)
    g = theta[npl]
    q = theta[npl + 1:]
    # 1 + sum q_j (s tau)^j in descending powers of s
    poly = np.concatenate([(q * tau ** np.arange(1, st.n_zeros + 1))[::-1], [1.0]])
    num = g * den[-1] * poly
    return num, den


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
def _expm_small(a: np.ndarray) -> np.ndarray:
    """``expm(a)`` of a small matrix: scaling and squaring with a degree-14 Taylor series.

    Plain numpy on purpose: ``scipy.linalg.expm`` goes through a multi-threaded BLAS whose
    thread start-up costs ~1 ms per call on a loaded machine (100x its idle cost), and the
    fit calls this thousands of times. After scaling ``||a / 2^s||_1 <= 1/2`` the truncation
    error is below ``0.5^15 / 15! ~ 2e-17``.
    """
    nrm = float(np.max(np.sum(np.abs(a), axis=0)))
    s = max(0, math.ceil(math.log2(nrm / 0.5))) if nrm > 0.5 else 0
    a = a / (2.0 ** s)
    eye = np.eye(a.shape[0])
    r = eye + a / 14.0
    for k in range(13, 0, -1):
        r = eye + (a @ r) / k
    for _ in range(s):
        r = r @ r
    return r


def zoh_tf(num, den, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """ZOH-discretized transfer function ``(Bd, Ad)`` in powers of ``z^-1`` (``Ad[0] = 1``).

    Realizes ``num/den`` in controllable canonical form, takes ``expm([[A, B], [0, 0]] ts)``
    and returns ``Ad(z) = det(zI - Ad)``, ``Bd(z) = det(zI - Ad + Bd Cd) + (Dd - 1) Ad(z)``.
    """
    num = np.asarray(num, float)
    den = np.asarray(den, float)
    den = den / den[0]
    n = den.size - 1
    numf = np.concatenate([np.zeros(n + 1 - num.size), num / 1.0]) if num.size <= n + 1 \
        else num
    numf = numf / 1.0
    d = numf[0]
    c = numf[1:] - d * den[1:]
    m = np.zeros((n + 1, n + 1))
    m[0, :n] = -den[1:] * ts
    if n > 1:
        m[1:n, :n - 1] = np.eye(n - 1) * ts
    m[0, n] = ts
    e = _expm_small(m)
    ad = e[:n, :n]
    bd = e[:n, n]
    a_poly = np.real(np.poly(ad))
    b_poly = np.real(np.poly(ad - np.outer(bd, c))) + (d - 1.0) * a_poly
    return b_poly, a_poly


def simulate_tf(num, den, ts: float, u: np.ndarray, delay: int = 0) -> np.ndarray:
    """Output of ``num/den`` (ZOH at ``ts`` [s], ``delay`` samples) to ``u``, at rest at ``u[0]``.

    Parameters
    ----------
    num, den : sequence of float
        Continuous transfer function, descending powers of ``s``.
    ts : float > 0 [s]
    u : ndarray, shape (N,)
        Input samples.
    delay : int >= 0 [samples]

    Returns
    -------
    y : ndarray, shape (N,)
    """
    u = np.asarray(u, dtype=float)
    bd, ad = zoh_tf(num, den, ts)
    return _sim(bd, ad, float(num[-1] / den[-1]), u, delay)


def _sim(bd, ad, gain, u, delay):
    u0 = u[0]
    du = u - u0
    if delay:
        du = np.concatenate([np.zeros(min(delay, u.size)), du[:-delay] if delay < u.size
                             else du[:0]])
    return gain * u0 + scipy.signal.lfilter(bd, ad, du)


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
    def delay(self) -> int:
        return self.structure.delay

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


def _starts(st: Structure, u, y, ts, prior: list[FittedModel]) -> list[tuple[np.ndarray,
                                                                             float]]:
    """Candidate ``(theta, tau)`` starting points for ``st``."""
    starts = []
    npl, nz = st.n_poles, st.n_zeros
    pole_sets = []
    try:
        a, _ = arx_fit(u, y, npl, st.delay)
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
                  prior: list[FittedModel] | None = None, max_nfev: int = 400
                  ) -> FittedModel:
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
        Budget of model simulations per start.

    Returns
    -------
    FittedModel

    Raises
    ------
    ValueError
        Bad data (see :func:`check_data`) or no start converged to a finite cost.
    """
    st = parse_structure(structure) if isinstance(structure, str) else structure
    u = np.asarray(u, float)
    y = np.asarray(y, float)
    if not (math.isfinite(ts) and ts > 0):
        raise ValueError(f'ts must be a positive period, got {ts!r}')
    if y.size <= st.n_theta + st.delay + st.n_poles + 1:
        raise ValueError(f'too few samples ({y.size}) for structure {st.name}')
    best = None
    nfev = 0
    for theta0, tau in _starts(st, u, y, ts, prior or []):

        def resid(th, tau=tau):
            num, den = _tf_from_theta(th, st, tau, ts)
            bd, ad = zoh_tf(num, den, ts)
            r = _sim(bd, ad, float(num[-1] / den[-1]), u, st.delay) - y
            if not np.all(np.isfinite(r)):
                return np.full_like(y, 1e150)
            return r

        try:
            res = scipy.optimize.least_squares(resid, theta0, method='lm', x_scale='jac',
                                               max_nfev=max_nfev, xtol=1e-10, ftol=1e-10)
        except (ValueError, np.linalg.LinAlgError, FloatingPointError):
            continue
        nfev += res.nfev
        if np.isfinite(res.cost) and (best is None or res.cost < best[0].cost):
            best = (res, tau)
    if best is None:
        raise ValueError(f'structure {st.name}: no starting point converged')
    res, tau = best
    theta = res.x
    num, den = _tf_from_theta(theta, st, tau, ts)
    yhat = y + res.fun
    # Standard errors: cov(theta) from the Jacobian, mapped to coefficients (delta method).
    jac = np.asarray(res.jac, float)
    dof = max(1, y.size - theta.size)
    sigma2 = 2.0 * res.cost / dof
    cov_th = sigma2 * np.linalg.pinv(jac.T @ jac)

    def coefs(th):
        n, d = _tf_from_theta(th, st, tau, ts)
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


def fit_all(u, y, ts: float, structures=DEFAULT_STRUCTURES, max_delay: int = 0,
            min_samples: int = 200) -> list[FittedModel]:
    """Fit every structure (smallest first, each seeding the larger ones).

    With ``max_delay > 0`` each structure's input delay is chosen in ``0..max_delay`` by the
    estimation cost (the name then carries ``dN``).

    Returns
    -------
    list of FittedModel, in the order of ``structures``.
    """
    u, y = check_data(u, y, min_samples=min_samples, what='estimation data')
    sts = [parse_structure(s) if isinstance(s, str) else s for s in structures]
    if not sts:
        raise ValueError('no model structure to fit')
    order = sorted(range(len(sts)), key=lambda i: (sts[i].n_theta, i))
    fitted: dict[int, FittedModel] = {}
    for i in order:
        st = sts[i]
        delays = [st.delay] if max_delay <= 0 else range(0, int(max_delay) + 1)
        prior = [m for m in fitted.values() if m.structure.n_poles <= st.n_poles]
        best = None
        for d in delays:
            m = fit_structure(st.with_delay(d), u, y, ts,
                              prior=[p for p in prior if p.delay == d])
            if best is None or m.cost < best.cost:
                best = m
        fitted[i] = best
    return [fitted[i] for i in range(len(sts))]
