"""The loop's I/O delay: when each command reaches the drive's input (both simulated plants).

The command computed from the speed sampled at ``t_k = k ts`` reaches the drive's input at::

    a_k = t_k + d_k,    d_k = io_delay + io_jitter (2 r_k - 1),   r_k ~ U[0, 1) (seeded)

and never before the command written before it (``a_k >= a_{k-1}``: the writes are sequential;
only a jitter wider than half a period can reach that). Over the period ``[t_q, t_{q+1})`` the
plant's input is piecewise constant: the command in effect at ``t_q`` (the last one that
arrived before it), then each command that arrives in the period, from its offset
``tau = a_k - t_q`` on. A delay ``d = m ts + f`` (``m`` whole periods, ``0 <= f < ts``)
without jitter gives every period one switch, at ``f``, to the command of sample ``q - m``;
``d = 0`` is the plain zero-order hold (the command of sample ``q`` over the whole period).

:class:`IoTiming` holds the figures, :class:`CommandDelay` is the delay line of one plant
sample by sample (the live node), :func:`schedule` the same rule over a whole batch of runs
(``simulate``). Both draw the jitter one value per command, in sample order, from a
caller-owned ``numpy.random.Generator`` (a batch draws ``(N, B)``: the order of ``N``
successive ``(B,)`` draws), so the node and ``simulate`` agree bit for bit. rclpy-free.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = ['IoTiming', 'CommandDelay', 'Schedule', 'schedule', 'split_delay',
           'switch_index']

_SNAP = 1e-9    # a delay within this many periods of a whole number of periods is that number


def split_delay(d: float, ts: float) -> tuple[int, float]:
    """``d = m ts + tau`` [s]: whole periods ``m >= 0`` and the offset ``0 <= tau < ts``."""
    q = d / ts
    r = round(q)
    if abs(q - r) < _SNAP:
        q = r
    m = math.floor(q)
    return m, (q - m) * ts


def _split_array(d: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`split_delay` elementwise (the same operations, hence the same bits)."""
    q = d / ts
    r = np.rint(q)
    q = np.where(np.abs(q - r) < _SNAP, r, q)
    m = np.floor(q)
    return m.astype(np.int64), (q - m) * ts


def switch_index(tau, dt: float):
    """First inner period (of length ``dt``) whose start sees a switch at offset ``tau``:
    ``ceil(tau / dt)``, a value within 1e-9 of a whole number taken as that number (a plant
    stepped in inner periods samples its input at their starts). Scalar or array."""
    if np.ndim(tau) == 0:
        q = tau / dt
        r = round(q)
        return int(r) if abs(q - r) < _SNAP else math.ceil(q)
    q = np.asarray(tau, dtype=float) / dt
    r = np.rint(q)
    return np.where(np.abs(q - r) < _SNAP, r, np.ceil(q)).astype(np.int64)


@dataclass(frozen=True)
class IoTiming:
    """The I/O delay of a loop of period ``ts``.

    Parameters
    ----------
    ts : float > 0 [s]
        Loop period.
    delay : float >= 0 [s]
        Mean delay from a sample to its command at the drive's input (``io_delay``).
    jitter : float >= 0 [s]
        Half-width of the uniform spread of that delay, ``<= delay`` (``io_jitter``).
    """

    ts: float
    delay: float = 0.0
    jitter: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.ts) and self.ts > 0.0):
            raise ValueError(f'ts must be > 0, got {self.ts!r}')
        for name in ('delay', 'jitter'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f'io_{name} must be >= 0 and finite, got {v!r}')
        if self.jitter > self.delay:
            raise ValueError(f'io_jitter ({self.jitter:g} s) must not exceed io_delay '
                             f'({self.delay:g} s)')
        object.__setattr__(self, 'ts', float(self.ts))
        object.__setattr__(self, 'delay', float(self.delay))
        object.__setattr__(self, 'jitter', float(self.jitter))

    @property
    def active(self) -> bool:
        """False for the plain zero-order hold (no delay, no jitter)."""
        return self.delay > 0.0 or self.jitter > 0.0

    @property
    def whole(self) -> int:
        """Whole periods ``m`` of the mean delay."""
        return split_delay(self.delay, self.ts)[0]

    @property
    def frac(self) -> float:
        """The mean delay's offset within a period ``f`` [s], ``0 <= f < ts``."""
        return split_delay(self.delay, self.ts)[1]

    def draw(self, rng: np.random.Generator | None) -> float:
        """The delay of the next command [s] (one draw from ``rng`` when there is jitter)."""
        if self.jitter == 0.0:
            return self.delay
        if rng is None:
            raise ValueError('io_jitter > 0 needs a numpy Generator')
        return self.delay + self.jitter * (2.0 * float(rng.random()) - 1.0)

    def describe(self) -> str:
        return (f'io_delay={self.delay * 1e3:g} ms ({self.delay / self.ts:.3g} periods) '
                f'io_jitter=+-{self.jitter * 1e3:g} ms')


class CommandDelay:
    """The delay line of one plant, period by period (see the module docstring).

    Parameters
    ----------
    timing : IoTiming
    rng : numpy.random.Generator, optional
        The jitter's generator (needed when ``timing.jitter > 0``).
    u0 : float
        The input in effect before the first command arrives [V].
    """

    def __init__(self, timing: IoTiming, rng: np.random.Generator | None = None,
                 u0: float = 0.0) -> None:
        if timing.jitter > 0.0 and rng is None:
            raise ValueError('io_jitter > 0 needs a numpy Generator')
        self.timing = timing
        self.rng = rng
        self._m, self._f = timing.whole, timing.frac
        self.reset(u0)

    def reset(self, u0: float = 0.0) -> None:
        """Empty line, period 0 next, ``u0`` in effect (the jitter's generator goes on)."""
        self.k = 0
        self.current = float(u0)
        self._pending: deque[tuple[int, float, float]] = deque()
        self._last = (-1, 0.0)

    @property
    def pending(self) -> int:
        """Commands written but not yet at the drive's input."""
        return len(self._pending)

    def period(self, u: float) -> tuple[float, list[tuple[float, float]]]:
        """Write the command ``u`` of the sample that opens the next period; returns that
        period's input: ``(start, [(tau, value), ...])``, the value in effect at its start and
        the switches in it (offset [s] from the period start, in order)."""
        t = self.timing
        if t.jitter > 0.0:
            m, tau = split_delay(t.draw(self.rng), t.ts)
        else:
            m, tau = self._m, self._f
        arrival = (self.k + m, tau)
        if arrival < self._last:
            arrival = self._last
        self._last = arrival
        self._pending.append((arrival[0], arrival[1], float(u)))
        start = self.current
        switches = []
        pend = self._pending
        while pend and pend[0][0] == self.k:
            _, tau_i, v = pend.popleft()
            switches.append((tau_i, v))
            self.current = v
        self.k += 1
        return start, switches


@dataclass(frozen=True)
class Schedule:
    """The input of ``B`` runs of ``N`` periods through the delay line (:func:`schedule`).

    Attributes
    ----------
    start : ndarray (B, N)
        Input in effect at each period's start.
    tau : ndarray (B, N, S) [s]
        Offsets of the switches in each period, in order; ``ts`` past the last one.
    value : ndarray (B, N, S)
        The input from each switch on; past the last switch, the last value (so the
        differences ``value[s] - value[s-1]`` vanish there).
    count : ndarray (B, N) of int
        Switches in each period.
    """

    start: np.ndarray
    tau: np.ndarray
    value: np.ndarray
    count: np.ndarray

    @property
    def width(self) -> int:
        """``S``, the most switches in one period (at least 1)."""
        return self.tau.shape[2]


def schedule(timing: IoTiming, u, rng: np.random.Generator | None = None,
             u0: float = 0.0) -> Schedule:
    """The delay line over whole runs: commands ``u`` (B, N) [V], one per sample, through
    :class:`CommandDelay`'s rule (the same draws, the same offsets)."""
    u = np.atleast_2d(np.asarray(u, dtype=float))
    b, n = u.shape
    ts = timing.ts
    k = np.arange(n)
    if timing.jitter > 0.0:
        if rng is None:
            raise ValueError('io_jitter > 0 needs a numpy Generator')
        d = timing.delay + timing.jitter * (2.0 * rng.random((n, b)).T - 1.0)
        m, tau = _split_array(d, ts)
        p = k[None, :] + m
        if 2.0 * timing.jitter > ts:
            # sequential writes: a command never overtakes the one written before it
            for j in range(1, n):
                later = (p[:, j] > p[:, j - 1]) | ((p[:, j] == p[:, j - 1])
                                                  & (tau[:, j] >= tau[:, j - 1]))
                p[:, j] = np.where(later, p[:, j], p[:, j - 1])
                tau[:, j] = np.where(later, tau[:, j], tau[:, j - 1])
    else:
        p = np.broadcast_to(k + timing.whole, (b, n)).copy()
        tau = np.full((b, n), timing.frac)
    # p is non-decreasing along each row: the commands of a period are consecutive
    new = np.ones((b, n), dtype=bool)
    new[:, 1:] = p[:, 1:] != p[:, :-1]
    rank = k[None, :] - np.maximum.accumulate(np.where(new, k[None, :], 0), axis=1)
    valid = p < n
    rows = np.broadcast_to(np.arange(b)[:, None], (b, n))
    width = int(rank[valid].max()) + 1 if valid.any() else 1
    count = np.zeros((b, n), dtype=np.int64)
    np.add.at(count, (rows[valid], p[valid]), 1)
    tau_s = np.full((b, n, width), ts)
    val_s = np.zeros((b, n, width))
    idx = (rows[valid], p[valid], rank[valid])
    tau_s[idx] = tau[valid]
    val_s[idx] = u[valid]
    # the input at each period's start: the last value of the latest earlier period with one
    last = np.take_along_axis(val_s, np.maximum(count - 1, 0)[:, :, None], axis=2)[:, :, 0]
    q = np.where(count > 0, k[None, :], -1)
    q = np.maximum.accumulate(q, axis=1)
    end = np.where(q >= 0, np.take_along_axis(last, np.maximum(q, 0), axis=1), float(u0))
    start = np.empty((b, n))
    start[:, 0] = float(u0)
    start[:, 1:] = end[:, :-1]
    prev = start
    for s in range(width):
        val_s[:, :, s] = np.where(s < count, val_s[:, :, s], prev)
        prev = val_s[:, :, s]
    return Schedule(start=start, tau=tau_s, value=val_s, count=count)
