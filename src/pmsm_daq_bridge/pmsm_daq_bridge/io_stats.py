"""A plant-side loop's own I/O time per status window, and when its deadline misses begin.

Each period the bridge records how long its device write and read took [ns], the whole I/O
(write start to read end), how many AI samples its reading averaged and, when the command it
wrote arrived after the previous sample, the time from the end of that sample's read to the
end of the write (``sample_to_write``: the I/O delay of the loop as the bridge sees it,
without the controller's side before the command arrived being separable).
:meth:`IoWindow.summary` gives, over the periods since the previous summary (the status
window; at most ``capacity`` of them, the latest), the last, mean, 50th and 99th percentiles
and the maximum of each time in microseconds, and the least, median and most AI samples per
period, then starts a new window; ``io_us_max_all`` is the largest I/O time since start. A
node takes the window's copy (:meth:`IoWindow.take`) under the lock its loop thread shares
and computes the statistics (:meth:`IoSnapshot.summary`) after it.
(``sim_plant`` records the same: its "write" is the model step under the command, its "read"
the sample and its publication.)

:class:`MissOnset` turns the cumulative count of missed deadlines into one event when misses
begin (the node logs it once), and again only after ``quiet_s`` without a new miss.

rclpy-free, no clock of its own.
"""

from __future__ import annotations

import math

import numpy as np
from pmsm_common.quantile import percentiles

__all__ = ['IoSnapshot', 'IoWindow', 'MissOnset']

_KEYS = ('read', 'write', 'io', 'sample_to_write')
_STATS = ('last', 'mean', 'p50', 'p99', 'max')


class IoWindow:
    """Read, write and I/O times of the periods of one status window.

    Parameters
    ----------
    capacity : int > 0
        Most periods kept per window (the latest ones; a longer window is summarized over
        them and says so in ``io_window_periods``).
    """

    def __init__(self, capacity: int = 1 << 16) -> None:
        if capacity < 1:
            raise ValueError(f'capacity must be >= 1, got {capacity}')
        self.capacity = int(capacity)
        self._t = np.zeros((self.capacity, len(_KEYS)))
        self._ai = np.zeros(self.capacity, dtype=np.int64)
        self._n = 0               # periods recorded in this window
        self.total = 0            # periods recorded since start
        self.io_max_all_ns = 0    # largest whole I/O time since start

    def record(self, read_ns: int, write_ns: int, io_ns: int, ai_samples: int = 1,
               sample_to_write_ns: int | None = None) -> None:
        """One period: its read, write and whole I/O time [ns], the AI samples averaged, and
        the sample-to-write time [ns] (None: no new command since the previous sample)."""
        i = self._n % self.capacity
        self._t[i, 0] = read_ns
        self._t[i, 1] = write_ns
        self._t[i, 2] = io_ns
        self._t[i, 3] = math.nan if sample_to_write_ns is None else sample_to_write_ns
        self._ai[i] = ai_samples
        self.io_max_all_ns = max(self.io_max_all_ns, int(io_ns))
        self._n += 1
        self.total += 1

    def take(self, reset: bool = True) -> IoSnapshot:
        """The window's periods, copied in time order (the oldest first), then a new window
        when ``reset``. Cheap (one copy of at most ``capacity`` rows): a node takes it under
        the lock its loop thread shares and computes :meth:`IoSnapshot.summary` after it."""
        m = min(self._n, self.capacity)
        if self._n > self.capacity:
            # the ring has wrapped: the oldest period is the one after the latest
            i = self._n % self.capacity
            t = np.concatenate((self._t[i:], self._t[:i]))
            ai = np.concatenate((self._ai[i:], self._ai[:i]))
        else:
            t, ai = self._t[:m].copy(), self._ai[:m].copy()
        snap = IoSnapshot(t, ai, self._n, self.io_max_all_ns if self.total else None)
        if reset:
            self._n = 0
        return snap

    def summary(self, reset: bool = True) -> dict[str, float | int]:
        """:meth:`take` and its :meth:`IoSnapshot.summary` in one call."""
        return self.take(reset).summary()


class IoSnapshot:
    """The periods of one status window (from :meth:`IoWindow.take`), in time order."""

    def __init__(self, t_ns: np.ndarray, ai: np.ndarray, periods: int,
                 io_max_all_ns: int | None) -> None:
        self.t_ns = t_ns              # (m, 4): read, write, io, sample_to_write [ns]
        self.ai = ai
        self.periods = periods        # periods recorded in the window (may exceed m)
        self.io_max_all_ns = io_max_all_ns

    def summary(self) -> dict[str, float | int]:
        """``read_us_last, read_us_mean, read_us_p50, read_us_p99, read_us_max``, the same for
        ``write_us``, ``io_us`` and ``sample_to_write_us``, ``ai_samples_min, ai_samples_p50,
        ai_samples_max`` and ``io_window_periods`` over the window (NaN with no period in it),
        and ``io_us_max_all``."""
        out: dict[str, float | int] = {}
        m = self.t_ns.shape[0]
        cols = [self.t_ns[:, j] * 1e-3 for j in range(len(_KEYS))]
        if m:
            cols[3] = cols[3][~np.isnan(cols[3])]
        for key, t in zip(_KEYS, cols, strict=True):
            if t.size:
                p50, p99 = percentiles(t, (50.0, 99.0))
                out[f'{key}_us_last'] = float(t[-1])
                out[f'{key}_us_mean'] = float(t.mean())
                out[f'{key}_us_p50'] = float(p50)
                out[f'{key}_us_p99'] = float(p99)
                out[f'{key}_us_max'] = float(t.max())
            else:
                for stat in _STATS:
                    out[f'{key}_us_{stat}'] = math.nan
        if m:
            out['ai_samples_min'] = int(self.ai.min())
            out['ai_samples_p50'] = percentiles(self.ai, (50.0,))[0]
            out['ai_samples_max'] = int(self.ai.max())
        else:
            out['ai_samples_min'] = out['ai_samples_p50'] = out['ai_samples_max'] = math.nan
        out['io_window_periods'] = self.periods
        out['io_us_max_all'] = (self.io_max_all_ns * 1e-3 if self.io_max_all_ns is not None
                                else math.nan)
        return out


class MissOnset:
    """When deadline misses begin: one event at the first miss, then none until a stretch of
    ``quiet_s`` without a new miss has passed (so a node logs an episode once, not every
    report).

    Parameters
    ----------
    quiet_s : float >= 0 [s]
        A stretch this long without a new miss ends the episode.
    """

    def __init__(self, quiet_s: float = 10.0) -> None:
        if not (math.isfinite(quiet_s) and quiet_s >= 0.0):
            raise ValueError(f'quiet_s must be >= 0, got {quiet_s!r}')
        self.quiet_s = float(quiet_s)
        self.episodes = 0
        self._seen = 0
        self._last_miss_s: float | None = None

    @property
    def active(self) -> bool:
        """Misses have begun and the quiet stretch has not passed since the latest one."""
        return self._last_miss_s is not None

    def update(self, missed: int, now_s: float) -> int:
        """Take the cumulative count of missed deadlines at ``now_s`` [s]; returns the new
        misses when an episode begins now (the node logs them), else 0."""
        new = int(missed) - self._seen
        self._seen = max(int(missed), self._seen)
        if new <= 0:
            if self._last_miss_s is not None and now_s - self._last_miss_s >= self.quiet_s:
                self._last_miss_s = None
            return 0
        began = self._last_miss_s is None
        self._last_miss_s = float(now_s)
        if began:
            self.episodes += 1
            return new
        return 0
