"""Deadline accounting of a periodic loop against its nominal schedule.

A loop of period ``T`` whose schedule starts at ``t0`` owes one period of work in each
window ``W_n = [t0 + n T, t0 + (n + 1) T)``. Each time it does that work (from ``start`` to
``end``) it reports it with :meth:`DeadlineAccount.record`; the work serves the window its
start falls in::

    n = floor((start - t0) / T)        lateness = start - (t0 + n T)   in [0, T)

and each window is counted once:

* **on time**: served, ``lateness <= tolerance``, and the work ended before the window
  closed (``end < t0 + (n + 1) T``);
* **late**: served with ``lateness > tolerance`` (the sample was taken late);
* **overrun**: served, but the work ended after the window closed (it ate into the next
  period);
* **skipped**: the window closed without being served: a missed deadline, whatever the
  reason (a timer that fired late by more than a period, a blocked loop, a device outage);
* **extra**: work started in a window that was already served (a burst after a late wake):
  it gains no window.

``periods`` is the nominal count: the windows closed since ``t0`` (plus the current one once
it is served); ``missed = periods - on_time`` (late, overrun and skipped periods together).
The schedule can be stopped (a paused loop owes nothing) and started again with a new
origin; the counts add up over the segments.

Each miss is also kept until :meth:`DeadlineAccount.take_misses` (a node's status reports
them, so a long run says when each one happened): a :class:`Miss` with its window, kind,
lateness and work; a run of skipped windows is one entry, found when the next window is
served.

Times are integers in nanoseconds of one monotonic clock; nothing here reads a clock, so the
accounting is exact and testable. rclpy-free.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

__all__ = ['DeadlineAccount', 'DeadlineStats', 'Miss', 'MISS_LOG']

MISS_LOG = 200
"""Misses a :class:`DeadlineAccount` keeps between two :meth:`~DeadlineAccount.take_misses`
(the later ones are only counted)."""


class Miss(NamedTuple):
    """One missed period: ``window`` (index in its segment; the segment's origin is
    ``t0_ns``), ``kind`` ('late', 'overrun', 'late_overrun' or 'skipped'), ``count`` (windows:
    more than 1 for a run of skipped ones), ``lateness_ns`` and ``work_ns`` (0 when
    skipped)."""

    t0_ns: int
    window: int
    kind: str
    count: int
    lateness_ns: int
    work_ns: int

    def text(self, period_ns: int) -> str:
        """``window@ms kind lateness/work us`` (time from the segment's origin)."""
        at = f'{self.window}@{self.window * period_ns * 1e-6:.1f}ms'
        if self.kind == 'skipped':
            return f'{at} skipped x{self.count}'
        return f'{at} {self.kind} {self.lateness_ns * 1e-3:.0f}/{self.work_ns * 1e-3:.0f}us'


@dataclass(frozen=True)
class DeadlineStats:
    """Counts of a :class:`DeadlineAccount` at one instant (see the module docstring)."""

    period_s: float
    periods: int
    on_time: int
    late: int
    overruns: int
    skipped: int
    extra: int
    lateness_max_s: float
    work_max_s: float

    @property
    def missed(self) -> int:
        """Periods not on time: late, overrun or skipped."""
        return self.periods - self.on_time

    @property
    def on_time_percent(self) -> float:
        return 100.0 * self.on_time / self.periods if self.periods else 100.0

    def as_dict(self) -> dict:
        return {'period_s': self.period_s, 'periods': self.periods, 'on_time': self.on_time,
                'missed': self.missed, 'late': self.late, 'overruns': self.overruns,
                'skipped': self.skipped, 'extra': self.extra,
                'on_time_percent': self.on_time_percent,
                'lateness_max_s': self.lateness_max_s, 'work_max_s': self.work_max_s}


class DeadlineAccount:
    """Count on-time, late, overrun and skipped periods of a loop (see the module docstring).

    Parameters
    ----------
    period_ns : int > 0 [ns]
        Nominal period ``T``.
    tolerance_ns : int >= 0 [ns]
        Largest lateness of an on-time period, ``< period_ns``.
    early_ns : int >= 0 [ns], optional
        Work that starts at most this long before a window opens serves that window (a
        wake-up a few microseconds early, or a timer on another clock). Default ``T / 20``.
    """

    def __init__(self, period_ns: int, tolerance_ns: int, early_ns: int | None = None) -> None:
        period_ns, tolerance_ns = int(period_ns), int(tolerance_ns)
        if period_ns <= 0:
            raise ValueError(f'period_ns must be > 0, got {period_ns}')
        if not 0 <= tolerance_ns < period_ns:
            raise ValueError(f'tolerance_ns must be in [0, period_ns), got {tolerance_ns}')
        self.period_ns = period_ns
        self.tolerance_ns = tolerance_ns
        self.early_ns = period_ns // 20 if early_ns is None else int(early_ns)
        if not 0 <= self.early_ns < period_ns:
            raise ValueError(f'early_ns must be in [0, period_ns), got {self.early_ns}')
        self.t0: int | None = None       # origin of the running segment (None: stopped)
        self._last = -1                  # last window served in the running segment
        self._served = 0                 # windows served in the running segment
        self._closed = 0                 # periods of the segments already stopped
        self._skipped_closed = 0
        self.on_time = 0
        self.late = 0
        self.overruns = 0
        self.extra = 0
        self.lateness_max_ns = 0
        self.work_max_ns = 0
        self._misses: list[Miss] = []
        self.misses_dropped = 0         # misses past MISS_LOG between two takes

    @property
    def running(self) -> bool:
        return self.t0 is not None

    def start(self, t0_ns: int) -> None:
        """Start a schedule segment whose window 0 opens at ``t0_ns`` (may be in the future)."""
        self.t0 = int(t0_ns)
        self._last = -1
        self._served = 0

    def stop(self, now_ns: int) -> None:
        """End the running segment at ``now_ns``: its closed windows are final."""
        if self.t0 is None:
            return
        periods, skipped = self._segment(now_ns)
        self._closed += periods
        self._skipped_closed += skipped
        self.t0 = None

    def window(self, t_ns: int) -> int:
        """Index of the window of the running segment that time ``t_ns`` falls in."""
        if self.t0 is None:
            raise RuntimeError('the schedule is stopped')
        return (int(t_ns) - self.t0 + self.early_ns) // self.period_ns

    def deadline(self, n: int) -> int:
        """Opening time [ns] of window ``n`` of the running segment."""
        if self.t0 is None:
            raise RuntimeError('the schedule is stopped')
        return self.t0 + n * self.period_ns

    def record(self, start_ns: int, end_ns: int) -> str:
        """Account one period of work done from ``start_ns`` to ``end_ns``.

        Returns
        -------
        str
            'on_time', 'late', 'overrun', 'late_overrun' or 'extra' (a window already served).
        """
        if self.t0 is None:
            raise RuntimeError('record() on a stopped schedule: call start() first')
        n = max(self.window(start_ns), 0)
        if n <= self._last:
            self.extra += 1
            return 'extra'
        if n > self._last + 1:
            self._miss(self._last + 1, 'skipped', n - self._last - 1, 0, 0)
        self._last = n
        self._served += 1
        opens = self.t0 + n * self.period_ns
        lateness = max(int(start_ns) - opens, 0)
        work = max(int(end_ns) - int(start_ns), 0)
        self.lateness_max_ns = max(self.lateness_max_ns, lateness)
        self.work_max_ns = max(self.work_max_ns, work)
        late = lateness > self.tolerance_ns
        overrun = int(end_ns) >= opens + self.period_ns
        self.late += late
        self.overruns += overrun
        if not (late or overrun):
            self.on_time += 1
            return 'on_time'
        kind = 'late_overrun' if late and overrun else ('late' if late else 'overrun')
        self._miss(n, kind, 1, lateness, work)
        return kind

    def _miss(self, window: int, kind: str, count: int, lateness: int, work: int) -> None:
        if len(self._misses) < MISS_LOG:
            self._misses.append(Miss(self.t0, window, kind, count, lateness, work))
        else:
            self.misses_dropped += 1

    def take_misses(self) -> list[Miss]:
        """The misses since the previous call (at most :data:`MISS_LOG`), oldest first."""
        out, self._misses = self._misses, []
        return out

    def take_misses_text(self) -> str:
        """:meth:`take_misses` as one line of :meth:`Miss.text` ('; ' between), '' if none."""
        return '; '.join(m.text(self.period_ns) for m in self.take_misses())

    def _segment(self, now_ns: int) -> tuple[int, int]:
        """(periods, skipped) of the running segment at ``now_ns``."""
        closed = max((int(now_ns) - self.t0) // self.period_ns, 0)   # windows 0..closed-1
        served_open = 1 if self._last >= closed else 0               # the current one, served
        periods = closed + served_open
        return periods, max(periods - self._served, 0)

    def stats(self, now_ns: int) -> DeadlineStats:
        """The counts at ``now_ns`` (windows of the running segment closed by then)."""
        periods, skipped = self._segment(now_ns) if self.t0 is not None else (0, 0)
        return DeadlineStats(
            period_s=self.period_ns * 1e-9, periods=self._closed + periods,
            on_time=self.on_time, late=self.late, overruns=self.overruns,
            skipped=self._skipped_closed + skipped, extra=self.extra,
            lateness_max_s=self.lateness_max_ns * 1e-9, work_max_s=self.work_max_ns * 1e-9)
