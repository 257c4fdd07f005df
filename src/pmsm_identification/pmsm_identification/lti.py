"""Linear time-invariant models: transfer function to state space, ZOH discretization, and a
batched discrete simulation with explicit state (the shape of ``scipy.signal.lfilter`` with
``zi``).

A continuous model ``G(s) = num(s) / den(s)`` (proper, ``len(num) <= len(den)``) is realized in
controllable canonical form ``x' = A x + B u``, ``y = C x + D u`` and discretized with a
zero-order hold at sampling period ``Ts``::

    Ad = expm(A Ts),   Bd = int_0^Ts expm(A t) dt B,   Cd = C,   Dd = D

computed from one matrix exponential of the augmented matrix ``[[A, B], [0, 0]] Ts`` (this is
``scipy.signal.cont2discrete(method='zoh')``). The discrete model steps as::

    y[n] = Cd x[n] + Dd u[n]
    x[n+1] = Ad x[n] + Bd u[n]

Everything carries a leading batch axis: ``x`` has shape ``(B, nx)``, ``u`` shape ``(B,)`` or
``(B, N)`` for a whole trajectory.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.signal

__all__ = ['DiscreteModel', 'discretize', 'tf_to_ss', 'validate_tf', 'dc_gain', 'simulate']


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


def tf_to_ss(num, den) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Controllable canonical realization ``(A, B, C, D)`` of ``num/den``."""
    num, den = validate_tf(num, den)
    return scipy.signal.tf2ss(np.trim_zeros(num, 'f'), den)


def dc_gain(num, den) -> float:
    """Static gain ``G(0) = num(0) / den(0)`` (inf for a pole at the origin)."""
    num, den = validate_tf(num, den)
    if den[-1] == 0.0:
        return float('inf')
    return float(num[-1] / den[-1])


@dataclass(frozen=True)
class DiscreteModel:
    """ZOH-discretized state-space model ``(Ad, Bd, Cd, Dd)`` at period ``ts`` [s].

    ``Ad`` is ``(nx, nx)``, ``Bd`` ``(nx,)``, ``Cd`` ``(nx,)``, ``Dd`` a float (single input,
    single output).
    """

    ad: np.ndarray
    bd: np.ndarray
    cd: np.ndarray
    dd: float
    ts: float
    num: np.ndarray
    den: np.ndarray

    @property
    def nx(self) -> int:
        return self.ad.shape[0]

    def initial_state(self, batch: int = 1) -> np.ndarray:
        """Zero state, shape ``(batch, nx)``."""
        return np.zeros((batch, self.nx))

    def steady_state(self, u0, batch: int = 1) -> np.ndarray:
        """State at rest under constant input ``u0`` (``x = (I - Ad)^-1 Bd u0``)."""
        u0 = np.broadcast_to(np.asarray(u0, dtype=float), (batch,))
        xs = np.linalg.solve(np.eye(self.nx) - self.ad, self.bd)
        return u0[:, None] * xs[None, :]

    def output(self, x: np.ndarray, u) -> np.ndarray:
        """``y = Cd x + Dd u`` for a batch of states ``x`` ``(B, nx)``."""
        return x @ self.cd + self.dd * np.asarray(u, dtype=float)

    def step(self, x: np.ndarray, u) -> tuple[np.ndarray, np.ndarray]:
        """One sample: returns ``(y[n], x[n+1])`` for states ``(B, nx)`` and inputs ``(B,)``."""
        u = np.asarray(u, dtype=float)
        y = x @ self.cd + self.dd * u
        x_next = x @ self.ad.T + u[..., None] * self.bd
        return y, x_next


def discretize(num, den, ts: float) -> DiscreteModel:
    """ZOH discretization of ``num/den`` at period ``ts`` [s] > 0."""
    if not (np.isfinite(ts) and ts > 0):
        raise ValueError(f'ts must be a positive finite period, got {ts!r}')
    num, den = validate_tf(num, den)
    # tf2ss on the unpadded numerator: leading zeros would trip scipy's BadCoefficients.
    a, b, c, d = scipy.signal.tf2ss(np.trim_zeros(num, 'f'), den)
    n = a.shape[0]
    m = np.zeros((n + 1, n + 1))
    m[:n, :n] = a * ts
    m[:n, n] = b[:, 0] * ts
    e = scipy.linalg.expm(m)
    return DiscreteModel(
        ad=e[:n, :n].copy(),
        bd=e[:n, n].copy(),
        cd=c[0].copy(),
        dd=float(d[0, 0]),
        ts=float(ts),
        num=num,
        den=den,
    )


def simulate(model: DiscreteModel, u, x0=None) -> tuple[np.ndarray, np.ndarray]:
    """Simulate a batch of input trajectories.

    Parameters
    ----------
    model : DiscreteModel
    u : array_like, shape (B, N) or (N,)
        Input samples [model input unit], held over each period.
    x0 : array_like, shape (B, nx), optional
        Initial state (zero by default).

    Returns
    -------
    y : ndarray, shape like ``u``
        Output at each sample instant ``y[n] = Cd x[n] + Dd u[n]``.
    x_final : ndarray, shape (B, nx)
        State after the last sample, to continue a simulation.
    """
    u = np.asarray(u, dtype=float)
    squeeze = u.ndim == 1
    u2 = u[None, :] if squeeze else u
    b, n = u2.shape
    x = model.initial_state(b) if x0 is None else np.array(x0, dtype=float, copy=True)
    if x.shape != (b, model.nx):
        raise ValueError(f'x0 must have shape {(b, model.nx)}, got {x.shape}')
    # Output-only recursion through scipy's IIR filter on the discrete transfer function
    # would lose the explicit state; the state recursion is short (nx <= 4) and exact.
    y = np.empty_like(u2)
    adt = model.ad.T
    for k in range(n):
        uk = u2[:, k]
        y[:, k] = x @ model.cd + model.dd * uk
        x = x @ adt + uk[:, None] * model.bd
    return (y[0] if squeeze else y), x
