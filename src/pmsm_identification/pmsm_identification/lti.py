"""Linear time-invariant models: ZOH discretization and a batched discrete simulation with
explicit state (the shape of ``scipy.signal.lfilter`` with ``zi``).

A continuous model is a transfer function ``num/den``, zeros-poles-gain or a state space
(:mod:`pmsm_identification.realization`, whose names this module re-exports: a transfer
function of order above :data:`CANONICAL_MAX_ORDER` is realized from its zeros and poles as a
balanced cascade, not in the canonical form of its polynomials). The ZOH discretization at
sampling period ``Ts``::

    Ad = expm(A Ts),   Bd = int_0^Ts expm(A t) dt B,   Cd = C,   Dd = D

is computed from one matrix exponential of the augmented matrix ``[[A, B], [0, 0]] Ts`` (this
is ``scipy.signal.cont2discrete(method='zoh')``); :func:`delay_split` gives the input vector
of a command that switches within the period (a fractional I/O delay). The discrete model
steps as::

    y[n] = Cd x[n] + Dd u[n]
    x[n+1] = Ad x[n] + Bd u[n]

Everything carries a leading batch axis: ``x`` has shape ``(B, nx)``, ``u`` shape ``(B,)`` or
``(B, N)`` for a whole trajectory.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .realization import (
    CANONICAL_MAX_ORDER,
    StateSpace,
    Zpk,
    as_state_space,
    balance,
    feedback,
    freqresp,
    series,
    ss_to_zpk,
    tf_realization,
    tf_to_zpk,
    validate_tf,
    zpk_to_ss,
)

__all__ = ['CANONICAL_MAX_ORDER', 'DiscreteModel', 'StateSpace', 'Zpk', 'as_state_space',
           'balance', 'dc_gain', 'delay_split', 'discretize', 'discretize_model', 'feedback',
           'freqresp', 'series', 'simulate', 'ss_to_zpk', 'tf_realization', 'tf_to_ss',
           'tf_to_zpk', 'validate_tf', 'zpk_to_ss']


def tf_to_ss(num, den) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(A, B, C, D)`` (shapes ``(n, n), (n, 1), (1, n), (1, 1)`` as ``scipy.signal.tf2ss``)
    of :func:`tf_realization`: the state coordinates :func:`discretize` uses."""
    ss = tf_realization(num, den)
    return ss.a.copy(), ss.b[:, None].copy(), ss.c[None, :].copy(), np.array([[ss.d]])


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
    single output). ``num``, ``den``: the transfer function (normalized as by
    :func:`validate_tf`; for display when the model came as zeros-poles-gain or state space);
    ``continuous``: the continuous realization the state coordinates are those of.
    """

    ad: np.ndarray
    bd: np.ndarray
    cd: np.ndarray
    dd: float
    ts: float
    num: np.ndarray
    den: np.ndarray
    continuous: StateSpace | None = None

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
    """ZOH discretization of ``num/den`` at period ``ts`` [s] > 0.

    Realized by :func:`tf_realization`: the controllable canonical form up to order
    :data:`CANONICAL_MAX_ORDER` (the results of the identified models, bit for bit), a
    balanced cascade from the zeros and poles above it."""
    _check_ts(ts)
    num, den = validate_tf(num, den)
    return discretize_model(tf_realization(num, den), ts, num=num, den=den)


def _check_ts(ts) -> None:
    if not (np.isfinite(ts) and ts > 0):
        raise ValueError(f'ts must be a positive finite period, got {ts!r}')


def _zoh(a: np.ndarray, b: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    # Ad = e^{A ts}, Bd = int_0^ts e^{A s} ds B from one exponential of the augmented matrix.
    n = a.shape[0]
    m = np.zeros((n + 1, n + 1))
    m[:n, :n] = a * ts
    m[:n, n] = b * ts
    e = scipy.linalg.expm(m)
    return e[:n, :n].copy(), e[:n, n].copy()


def discretize_model(model, ts: float, num=None, den=None) -> DiscreteModel:
    """ZOH discretization of a continuous model at period ``ts`` [s] > 0.

    Parameters
    ----------
    model : StateSpace, Zpk or a tuple
        Anything :func:`as_state_space` takes; its state coordinates are those of the result.
    ts : float > 0 [s]
    num, den : ndarray, optional
        The model's transfer function as :func:`validate_tf` returns it, kept in the result
        for display (computed from the zeros and poles when not given).
    """
    _check_ts(ts)
    ss = as_state_space(model)
    if num is None or den is None:
        num, den = ss.to_tf()
    ad, bd = _zoh(ss.a, ss.b, ts)
    return DiscreteModel(ad=ad, bd=bd, cd=ss.c.copy(), dd=float(ss.d), ts=float(ts),
                         num=num, den=den, continuous=ss)


def delay_split(model, ts: float, frac: float) -> np.ndarray:
    """Input vector ``B1 = e^{A (ts - f)} int_0^f e^{A s} ds B`` of the command still in
    effect over the first ``f = frac`` [s] of a period ``ts`` (``0 < f < ts``; the
    fractional-delay split of the zero-order hold: ``x_{k+1} = Ad x_k + Bd u_new + B1 (u_old -
    u_new)``), in the state coordinates of :func:`as_state_space` of ``model``."""
    _check_ts(ts)
    if not (np.isfinite(frac) and 0.0 < frac < ts):
        raise ValueError(f'frac must lie in (0, ts), got {frac!r}')
    ss = as_state_space(model)
    rest, _ = _zoh(ss.a, ss.b, ts - frac)
    _, head = _zoh(ss.a, ss.b, frac)
    return rest @ head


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
    # would lose the explicit state (and a polynomial of high order its accuracy); the
    # state recursion is short and exact.
    y = np.empty_like(u2)
    adt = model.ad.T
    for k in range(n):
        uk = u2[:, k]
        y[:, k] = x @ model.cd + model.dd * uk
        x = x @ adt + uk[:, None] * model.bd
    return (y[0] if squeeze else y), x
