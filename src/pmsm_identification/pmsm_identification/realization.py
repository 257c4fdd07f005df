"""Continuous single-input single-output models in the forms that compute well, and the
conversions and connections between them (pmsm_identification.lti discretizes them).

A model is a transfer function ``G(s) = num(s) / den(s)`` (proper), zeros-poles-gain
:class:`Zpk` ``G(s) = k prod(s - z_i) / prod(s - p_i)``, or a state space :class:`StateSpace`
``x' = A x + B u``, ``y = C x + D u``. A polynomial of high order is numerically useless: the
drive's own small-signal model has coefficients of 1e30, and its companion matrix (and the
exponential of it) lose every digit. So the realization follows the order
(:func:`tf_realization`):

* up to :data:`CANONICAL_MAX_ORDER` (the identified models) the controllable canonical form of
  ``scipy.signal.tf2ss``, as always (the same numbers, bit for bit);
* above it the zeros and poles (:func:`tf_to_zpk`: roots of the monic, frequency-scaled
  polynomials), realized as a cascade of first- and second-order sections, balanced
  (:func:`zpk_to_ss`).

:func:`as_state_space` takes any of the three; :func:`series` and :func:`feedback` connect
blocks; :func:`ss_to_zpk` goes back (poles: eigenvalues; zeros: the finite generalized
eigenvalues of the system pencil). No rclpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

__all__ = ['CANONICAL_MAX_ORDER', 'StateSpace', 'Zpk', 'as_state_space', 'balance',
           'feedback', 'freqresp', 'series', 'ss_to_zpk', 'tf_realization', 'tf_to_zpk',
           'validate_tf', 'zpk_to_ss']


def validate_tf(num, den) -> tuple[np.ndarray, np.ndarray]:
    """Check and normalize a transfer function.

    Parameters
    ----------
    num, den : sequence of float
        Polynomial coefficients in descending powers of ``s``.

    Returns
    -------
    num, den : ndarray
        ``den`` normalized to a leading 1, ``num`` scaled alike and left-padded with zeros to
        the length of ``den``.

    Raises
    ------
    ValueError
        Non-finite or empty coefficients, a zero leading denominator coefficient, an improper
        model (more zeros than poles) or an all-zero numerator.
    """
    num = np.atleast_1d(np.asarray(num, dtype=float))
    den = np.atleast_1d(np.asarray(den, dtype=float))
    if num.ndim != 1 or den.ndim != 1 or num.size == 0 or den.size == 0:
        raise ValueError('num and den must be non-empty 1-D coefficient lists')
    if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
        raise ValueError('num and den must be finite')
    den = np.trim_zeros(den, 'f')
    if den.size == 0:
        raise ValueError('den must not be all zero')
    if den.size < 2:
        raise ValueError('den must have at least one pole (degree >= 1)')
    num = np.trim_zeros(num, 'f')
    if num.size == 0:
        raise ValueError('num must not be all zero')
    if num.size > den.size:
        raise ValueError(
            f'improper model: numerator degree {num.size - 1} > denominator degree '
            f'{den.size - 1}'
        )
    lead = den[0]
    num = np.concatenate([np.zeros(den.size - num.size), num]) / lead
    den = den / lead
    return num, den


CANONICAL_MAX_ORDER = 4
"""Highest order :func:`tf_realization` realizes in controllable canonical form (the form and
the numbers of the identified models, whose order is at most 4); above it the zeros and
poles are computed and the model is realized as a balanced cascade (:func:`zpk_to_ss`)."""


@dataclass(frozen=True)
class StateSpace:
    """Continuous single-input single-output model ``x' = A x + B u``, ``y = C x + D u``.

    Attributes
    ----------
    a : ndarray (n, n)
    b, c : ndarray (n,)
    d : float

    ``n = 0`` is a static gain ``d``. The constructor checks shapes and finiteness.
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: float = 0.0

    def __post_init__(self) -> None:
        a = np.atleast_2d(np.asarray(self.a, dtype=float)) if np.size(self.a) else \
            np.zeros((0, 0))
        n = a.shape[0]
        b = np.asarray(self.b, dtype=float).reshape(-1)
        c = np.asarray(self.c, dtype=float).reshape(-1)
        d = np.asarray(self.d, dtype=float).reshape(-1)
        if a.shape != (n, n) or b.shape != (n,) or c.shape != (n,) or d.shape != (1,):
            raise ValueError(f'state space needs A (n, n), B (n,), C (n,) and a scalar D, got '
                             f'{np.shape(self.a)}, {np.shape(self.b)}, {np.shape(self.c)}, '
                             f'{np.shape(self.d)}')
        if not all(np.all(np.isfinite(x)) for x in (a, b, c, d)):
            raise ValueError('state-space matrices must be finite')
        object.__setattr__(self, 'a', a)
        object.__setattr__(self, 'b', b)
        object.__setattr__(self, 'c', c)
        object.__setattr__(self, 'd', float(d[0]))

    @property
    def nx(self) -> int:
        return self.a.shape[0]

    def poles(self) -> np.ndarray:
        """Eigenvalues of ``A`` (complex)."""
        return np.linalg.eigvals(self.a) if self.nx else np.zeros(0, dtype=complex)

    def response(self, s) -> np.ndarray:
        """``G(s) = C (sI - A)^-1 B + D`` at complex frequencies ``s`` (any shape)."""
        s = np.asarray(s, dtype=complex)
        flat = s.reshape(-1)
        if self.nx == 0:
            return np.full(s.shape, self.d, dtype=complex)
        mats = flat[:, None, None] * np.eye(self.nx)[None] - self.a[None]
        rhs = np.broadcast_to(self.b.astype(complex), (flat.size, self.nx))
        with np.errstate(all='ignore'):
            x = np.linalg.solve(mats, rhs[..., None])[..., 0]
        return (x @ self.c + self.d).reshape(s.shape)

    def dc_gain(self) -> float:
        """``G(0) = D - C A^-1 B`` (inf where ``A`` is singular: a pole at the origin)."""
        if self.nx == 0:
            return self.d
        try:
            x = np.linalg.solve(self.a, self.b)
        except np.linalg.LinAlgError:
            return math.inf
        return float(self.d - self.c @ x)

    def scaled(self, k: float) -> StateSpace:
        """The model times the gain ``k`` (``C`` and ``D`` scaled)."""
        return StateSpace(self.a, self.b, self.c * float(k), self.d * float(k))

    def zpk(self) -> Zpk:
        """Zeros, poles and gain (:func:`ss_to_zpk`)."""
        return ss_to_zpk(self)

    def to_tf(self) -> tuple[np.ndarray, np.ndarray]:
        """``num/den`` as :func:`validate_tf` returns them (from the zeros and poles; for
        display: a polynomial of high order is a poor way to compute with the model)."""
        return self.zpk().to_tf()


@dataclass(frozen=True)
class Zpk:
    """``G(s) = gain prod(s - zeros) / prod(s - poles)``; complex zeros and poles in
    conjugate pairs, at most as many zeros as poles (proper)."""

    zeros: np.ndarray
    poles: np.ndarray
    gain: float

    def __post_init__(self) -> None:
        z = np.atleast_1d(np.asarray(self.zeros, dtype=complex)).reshape(-1)
        p = np.atleast_1d(np.asarray(self.poles, dtype=complex)).reshape(-1)
        k = float(self.gain)
        if not (np.all(np.isfinite(z)) and np.all(np.isfinite(p)) and math.isfinite(k)):
            raise ValueError('zeros, poles and gain must be finite')
        if z.size > p.size:
            raise ValueError(f'improper model: {z.size} zeros > {p.size} poles')
        if k == 0.0:
            raise ValueError('gain must not be zero')
        _real_pairs(z, 'zeros')
        _real_pairs(p, 'poles')
        object.__setattr__(self, 'zeros', z)
        object.__setattr__(self, 'poles', p)
        object.__setattr__(self, 'gain', k)

    def response(self, s) -> np.ndarray:
        """``G(s)`` at complex frequencies ``s``, factor by factor."""
        s = np.asarray(s, dtype=complex)
        g = np.full(s.shape, self.gain, dtype=complex)
        with np.errstate(all='ignore'):
            for z in self.zeros:
                g = g * (s - z)
            for p in self.poles:
                g = g / (s - p)
        return g

    def to_ss(self) -> StateSpace:
        """Balanced cascade realization (:func:`zpk_to_ss`)."""
        return zpk_to_ss(self)

    def to_tf(self) -> tuple[np.ndarray, np.ndarray]:
        """``num/den`` as :func:`validate_tf` returns them."""
        num = self.gain * np.real(np.poly(self.zeros)) if self.zeros.size else \
            np.array([self.gain])
        den = np.real(np.poly(self.poles))
        return validate_tf(num, den)


def _real_pairs(r: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Split roots into real ones and one of each conjugate pair (imaginary part > 0), the
    pair averaged; ValueError when a complex root has no conjugate."""
    if r.size == 0:
        return np.zeros(0), np.zeros(0, dtype=complex)
    tol = 1e-9 * np.maximum(np.abs(r), 1e-300)
    real = np.abs(r.imag) <= tol
    up = list(r[(~real) & (r.imag > 0)])
    down = list(r[(~real) & (r.imag < 0)])
    if len(up) != len(down):
        raise ValueError(f'complex {what} must come in conjugate pairs')
    pairs = []
    for u in up:
        j = int(np.argmin([abs(u - np.conj(v)) for v in down]))
        v = down.pop(j)
        if abs(u - np.conj(v)) > 1e-6 * abs(u):
            raise ValueError(f'complex {what} must come in conjugate pairs, {u!r} has none')
        pairs.append(0.5 * (u + np.conj(v)))
    return np.sort(r[real].real), np.asarray(pairs, dtype=complex)


def _scaled_roots(poly: np.ndarray) -> np.ndarray:
    """Roots of a polynomial (descending powers, leading coefficient nonzero), computed on
    the monic polynomial in ``sigma = s / alpha`` with ``alpha`` the geometric mean of the
    root magnitudes (roots at the origin taken out first), so that coefficients of 1e30 and
    more do not reach the companion matrix."""
    poly = np.asarray(poly, dtype=float)
    poly = poly / poly[0]
    n_zero = 0
    while poly.size > 1 and poly[-1] == 0.0:
        poly = poly[:-1]
        n_zero += 1
    n = poly.size - 1
    roots = np.zeros(n_zero, dtype=complex)
    if n == 0:
        return roots
    alpha = abs(poly[-1]) ** (1.0 / n)
    # coefficient of s^(n-i) becomes a_i alpha^-i (with logs: alpha^n may overflow)
    q = poly * np.exp(-np.arange(n + 1) * math.log(alpha))
    return np.concatenate([np.roots(q).astype(complex) * alpha, roots])


def tf_to_zpk(num, den) -> Zpk:
    """Zeros, poles and gain of ``num/den`` (:func:`validate_tf` checks it): the roots of
    the monic, frequency-scaled polynomials (the scale: the geometric mean of the root
    magnitudes), conjugate pairs made exact."""
    num, den = validate_tf(num, den)
    nt = np.trim_zeros(num, 'f')
    zeros = _scaled_roots(nt) if nt.size > 1 else np.zeros(0, dtype=complex)
    poles = _scaled_roots(den)
    return Zpk(_conjugate_exact(zeros), _conjugate_exact(poles), float(nt[0]))


def _conjugate_exact(r: np.ndarray) -> np.ndarray:
    real, pairs = _real_pairs(r, 'roots')
    return np.concatenate([real.astype(complex), pairs, np.conj(pairs)])


def _section(poles: list, zeros: list) -> StateSpace:
    """One section ``prod(s - z) / prod(s - p)`` of order 1 or 2 (poles: one real, a real
    pair, or one of a complex pair; at most as many zeros, real or one of a pair)."""
    zs = []
    for z in zeros:
        zs.extend([z, np.conj(z)] if z.imag != 0 else [z])
    num = np.real(np.poly(zs)) if zs else np.array([1.0])
    if len(poles) == 1 and poles[0].imag == 0:
        p = poles[0].real
        num = np.concatenate([np.zeros(2 - num.size), num])       # b1 s + b0
        d = num[0]
        return StateSpace(np.array([[p]]), np.array([1.0]), np.array([num[1] + d * p]), d)
    num = np.concatenate([np.zeros(3 - num.size), num])           # b2 s^2 + b1 s + b0
    if len(poles) == 1:                                            # sigma +- j omega
        sg, om = poles[0].real, abs(poles[0].imag)
        a1, a0 = -2.0 * sg, sg * sg + om * om
        a = np.array([[sg, om], [-om, sg]])
        b = np.array([0.0, 1.0])
    else:                                                          # real p1, p2
        p1, p2 = poles[0].real, poles[1].real
        a1, a0 = -(p1 + p2), p1 * p2
        a = np.array([[p1, 0.0], [1.0, p2]])
        b = np.array([1.0, 0.0])
    d = num[0]
    r1, r0 = num[1] - d * a1, num[2] - d * a0
    if len(poles) == 1:
        c = np.array([(r0 + r1 * sg) / om, r1])
    else:
        c = np.array([r1, r0 + r1 * p2])
    return StateSpace(a, b, c, d)


def _pole_scale(poles: list) -> float:
    mags = [abs(p) for p in poles if abs(p) > 0]
    return float(np.exp(np.mean(np.log(mags)))) if mags else 1.0


def zpk_to_ss(model) -> StateSpace:
    """A well-conditioned realization of a :class:`Zpk` (or ``(zeros, poles, gain)``).

    The poles become sections of order 1 (a real pole) or 2 (a complex pair, in the real
    block form ``[[sigma, omega], [-omega, sigma]]``; two real poles in a lower-triangular
    block where a complex pair of zeros needs them); each zero goes to the section with room
    whose poles are nearest. Each section is scaled to unit gain at its own frequency (the
    geometric mean of its pole magnitudes) and the remaining gain shared evenly; the
    sections are connected in series, slowest first, and the whole ``[[A, B], [C, 0]]`` is
    balanced by a diagonal similarity of powers of 2 (``scipy.linalg.matrix_balance``; the
    input and output scaled inversely), which changes no value of ``G(s)``.
    """
    zpk = model if isinstance(model, Zpk) else Zpk(*model)
    rp, cp = _real_pairs(zpk.poles, 'poles')
    rz, cz = _real_pairs(zpk.zeros, 'zeros')
    secs = [{'p': [complex(p)], 'z': [], 'room': 2} for p in cp]
    secs += [{'p': [complex(p)], 'z': [], 'room': 1} for p in rp]

    def dist(sec, z):
        return min(abs(p - z) for p in sec['p'])

    for z in cz:                            # a complex pair needs two free places
        free = [s for s in secs if s['room'] >= 2]
        if not free:
            fresh = sorted((s for s in secs if s['room'] == 1 and len(s['p']) == 1
                            and s['p'][0].imag == 0), key=lambda s: dist(s, z))
            a, b = fresh[0], fresh[1]
            secs.remove(b)
            a['p'] = a['p'] + b['p']
            a['room'] = 2
            free = [a]
        sec = min(free, key=lambda s: dist(s, z))
        sec['z'].append(complex(z))
        sec['room'] -= 2
    for z in rz:
        sec = min((s for s in secs if s['room'] >= 1), key=lambda s: dist(s, z))
        sec['z'].append(complex(z))
        sec['room'] -= 1
    if not secs:
        return StateSpace(np.zeros((0, 0)), np.zeros(0), np.zeros(0), zpk.gain)
    secs.sort(key=lambda s: _pole_scale(s['p']))
    parts, rest = [], zpk.gain
    for sec in secs:
        part = _section(sec['p'], sec['z'])
        g = abs(complex(part.response(1j * _pole_scale(sec['p']))))
        g = 1.0 / g if np.isfinite(g) and g > 0 else 1.0
        parts.append(part.scaled(g))
        rest /= g
    share = abs(rest) ** (1.0 / len(parts))
    parts = [p.scaled(share * (math.copysign(1.0, rest) if i == 0 else 1.0))
             for i, p in enumerate(parts)]
    return balance(series(*parts))


def balance(model: StateSpace) -> StateSpace:
    """``model`` under the diagonal similarity that balances ``[[A, B], [C, 0]]``
    (powers of 2, so exact; :func:`scipy.linalg.matrix_balance`): same ``G(s)``."""
    n = model.nx
    if n == 0:
        return model
    m = np.zeros((n + 1, n + 1))
    m[:n, :n] = model.a
    m[:n, n] = model.b
    m[n, :n] = model.c
    _, (scale, _) = scipy.linalg.matrix_balance(m, permute=False, separate=True)
    t, u = scale[:n], scale[n]
    return StateSpace(model.a * (t[None, :] / t[:, None]), model.b * (u / t),
                      model.c * (t / u), model.d)


def ss_to_zpk(model: StateSpace) -> Zpk:
    """Zeros, poles and gain of a state-space model.

    Poles: the eigenvalues of ``A``. Zeros: the finite generalized eigenvalues of the pencil
    ``([[A, B], [C, D]], diag(I, 0))`` (the transmission zeros). Gain: from ``G(s0)`` at
    ``s0 = j w0``, ``w0`` the geometric mean of the pole magnitudes.
    """
    n = model.nx
    poles = model.poles()
    if n == 0:
        return Zpk([], [], model.d)
    m = np.zeros((n + 1, n + 1))
    m[:n, :n] = model.a
    m[:n, n] = model.b
    m[n, :n] = model.c
    m[n, n] = model.d
    e = np.zeros((n + 1, n + 1))
    e[:n, :n] = np.eye(n)
    alpha, beta = scipy.linalg.eig(m, e, right=False, homogeneous_eigvals=True)
    big = np.max(np.abs(m)) * 1e8
    with np.errstate(all='ignore'):
        lam = alpha / beta
    zeros = lam[np.isfinite(lam) & (np.abs(lam) < big)]
    zeros = _conjugate_exact(zeros)
    poles = _conjugate_exact(poles)
    s0 = 1j * _pole_scale(list(poles))
    ref = Zpk(zeros, poles, 1.0).response(np.array([s0]))[0]
    g = model.response(np.array([s0]))[0] / ref
    return Zpk(zeros, poles, float(g.real))


def series(*models: StateSpace) -> StateSpace:
    """``models[0]`` then ``models[1]`` ... (the output of each the input of the next)."""
    if not models:
        raise ValueError('series needs at least one model')
    out = as_state_space(models[0])
    for nxt in models[1:]:
        g2 = as_state_space(nxt)
        n1, n2 = out.nx, g2.nx
        a = np.zeros((n1 + n2, n1 + n2))
        a[:n1, :n1] = out.a
        a[n1:, n1:] = g2.a
        a[n1:, :n1] = np.outer(g2.b, out.c)
        b = np.concatenate([out.b, g2.b * out.d])
        c = np.concatenate([g2.d * out.c, g2.c])
        out = StateSpace(a, b, c, g2.d * out.d)
    return out


def feedback(forward, back=None, sign: float = -1.0) -> StateSpace:
    """Closed loop ``y = G (r + sign H y)`` of ``forward`` G with ``back`` H in the feedback
    path (None: unity), negative feedback by default: ``G / (1 + G H)``.

    Raises
    ------
    ValueError
        An algebraic loop that has no solution (``1 - sign D_G D_H = 0``).
    """
    g = as_state_space(forward)
    h = StateSpace(np.zeros((0, 0)), np.zeros(0), np.zeros(0), 1.0) if back is None else \
        as_state_space(back)
    q = 1.0 - sign * g.d * h.d
    if q == 0.0:
        raise ValueError('feedback: the loop is algebraic (1 - sign D_G D_H = 0)')
    q = 1.0 / q
    n1, n2 = g.nx, h.nx
    # y = q (C1 x1 + D1 sign C2 x2 + D1 r), e = r + sign (C2 x2 + D2 y)
    cy = np.concatenate([q * g.c, q * g.d * sign * h.c])
    dy = q * g.d
    ce = sign * h.d * cy
    ce[n1:] += sign * h.c
    de = 1.0 + sign * h.d * dy
    a = np.zeros((n1 + n2, n1 + n2))
    a[:n1, :n1] = g.a
    a[n1:, n1:] = h.a
    a[:n1, :] += np.outer(g.b, ce)
    a[n1:, :] += np.outer(h.b, cy)
    b = np.concatenate([g.b * de, h.b * dy])
    return StateSpace(a, b, cy, dy)


def tf_realization(num, den) -> StateSpace:
    """The realization of ``num/den`` this module computes with: controllable canonical
    (``scipy.signal.tf2ss``'s, bit for bit) up to order :data:`CANONICAL_MAX_ORDER`,
    :func:`zpk_to_ss` of :func:`tf_to_zpk` above it."""
    num, den = validate_tf(num, den)
    if den.size - 1 <= CANONICAL_MAX_ORDER:
        return _controller_canonical(num, den)
    return zpk_to_ss(tf_to_zpk(num, den))


def _controller_canonical(num: np.ndarray, den: np.ndarray) -> StateSpace:
    # scipy.signal.tf2ss of the unpadded numerator, written out: the same arithmetic in the
    # same order, so the same bits (a test compares them), without importing scipy.signal
    # (about 1.2 s at a node's start). Its normalize step: divide by den[0], drop leading
    # numerator coefficients of at most 1e-14 (keeping one; scipy warns there, this does not).
    num = np.trim_zeros(num, 'f')
    num, den = num / den[0], den / den[0]
    k = 0
    while k < num.size - 1 and abs(num[k]) <= 1e-14:
        k += 1
    num = np.concatenate([np.zeros(den.size - num.size + k), num[k:]])
    a = np.vstack([-den[1:][None, :], np.eye(den.size - 2, den.size - 1)])
    b = np.eye(den.size - 1, 1)[:, 0]
    c = num[1:] - num[0] * den[1:]
    return StateSpace(a, b, c, float(num[0]))


def as_state_space(model, den=None) -> StateSpace:
    """A continuous model as :class:`StateSpace`.

    ``model`` is a :class:`StateSpace` (as is), a :class:`Zpk` (:func:`zpk_to_ss`), or a
    tuple in the manner of ``scipy.signal.lti``: ``(num, den)`` (:func:`tf_realization`),
    ``(zeros, poles, gain)`` or ``(A, B, C, D)``; ``as_state_space(num, den)`` is the
    transfer function too.
    """
    if den is not None:
        return tf_realization(model, den)
    if isinstance(model, StateSpace):
        return model
    if isinstance(model, Zpk):
        return zpk_to_ss(model)
    if isinstance(model, (tuple, list)):
        if len(model) == 2:
            return tf_realization(*model)
        if len(model) == 3:
            return zpk_to_ss(Zpk(*model))
        if len(model) == 4:
            return StateSpace(*model)
    raise TypeError(f'need a StateSpace, a Zpk or a (num, den), (zeros, poles, gain) or '
                    f'(A, B, C, D) tuple, got {type(model).__name__}')


def freqresp(model, w) -> np.ndarray:
    """``G(j w)`` of a continuous model (anything :func:`as_state_space` takes) at angular
    frequencies ``w`` [rad/s]."""
    if isinstance(model, Zpk):
        return model.response(1j * np.asarray(w, dtype=float))
    return as_state_space(model).response(1j * np.asarray(w, dtype=float))
