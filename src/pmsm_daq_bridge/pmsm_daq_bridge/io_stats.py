"""A plant-side loop's own I/O time per status window, and when its deadline misses begin.

Each period the bridge records how long its device write and read took [ns], the whole I/O
(write start to read end), how many AI samples its reading averaged and, when the command it
wrote arrived after the previous sample, the time from the end of that sample's read to the
end of the write (``sample_to_write``: the I/O delay of the loop as the bridge sees it,
without the controller's side before the command arrived being separable).
:meth:`IoWindow.summary` gives, over the periods since the previous summary (the status
window; at most ``capacity`` of them, the latest), the last, mean, 50th and 99th percentiles
and the maximum of each time in microseconds, and the least, median and most AI samples per
period, then starts a new window; ``io_us_max_all`` is the largest I/O time since start.
(``sim_plant`` records the same: its "write" is the model step under the command, its "read"
the sample and its publication.)

:class:`MissOnset` turns the cumulative count of missed deadlines into one event when misses
begin (the node logs it once), and again only after ``quiet_s`` without a new miss.

rclpy-free, no clock of its own.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ['IoWindow', 'MissOnset']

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

    def summary(self, reset: bool = True) -> dict[str, float | int]:
        """``read_us_last, read_us_mean, read_us_p50, read_us_p99, read_us_max``, the same for
        ``write_us``, ``io_us`` and ``sample_to_write_us``, ``ai_samples_min, ai_samples_p50,
        ai_samples_max`` and ``io_window_periods`` over the window (NaN with no period in it),
        and ``io_us_max_all``; then a new window when ``reset``."""
        m = min(self._n, self.capacity)
        out: dict[str, float | int] = {}
        if m:
            last = (self._n - 1) % self.capacity
            # the ring's periods in time order (the oldest first once it has wrapped)
            order = np.roll(np.arange(m), -(last + 1)) if self._n > self.capacity else None
            for j, key in enumerate(_KEYS):
                t = self._t[:m, j] * 1e-3
                if order is not None:
                    t = t[order]
                t = t[~np.isnan(t)]
                if t.size:
                    p50, p99 = np.percentile(t, [50.0, 99.0])
                    out[f'{key}_us_last'] = float(t[-1])
                    out[f'{key}_us_mean'] = float(t.mean())
                    out[f'{key}_us_p50'] = float(p50)
                    out[f'{key}_us_p99'] = float(p99)
                    out[f'{key}_us_max'] = float(t.max())
                else:
                    for q in _STATS:
                        out[f'{key}_us_{q}'] = math.nan
            ai = self._ai[:m]
            out['ai_samples_min'] = int(ai.min())
            out['ai_samples_p50'] = float(np.median(ai))
            out['ai_samples_max'] = int(ai.max())
        else:
            for key in _KEYS:
                for q in _STATS:
                    out[f'{key}_us_{q}'] = math.nan
            out['ai_samples_min'] = out['ai_samples_p50'] = out['ai_samples_max'] = math.nan
        out['io_window_periods'] = self._n
        out['io_us_max_all'] = self.io_max_all_ns * 1e-3 if self.total else math.nan
        if reset:
            self._n = 0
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
