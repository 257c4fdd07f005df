"""A watchdog on a thread of its own: ``check()`` every ``period`` seconds, never behind an
executor's queue.

A node's timer runs in its executor's thread, after whatever callbacks are queued before it
(samples, parameter services, the graph polls); on a loaded machine that queue delays the
0 V of a stale watchdog beyond its timeout. This thread waits on nothing but its own
:class:`threading.Event` and takes the real-time settings of :mod:`pmsm_common.realtime`
(``rt.*``: a SCHED_FIFO priority lets it run ahead of every ordinary thread of the machine);
``check`` takes the node's own lock and publishes, no DDS wait is in its path. rclpy-free.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from pmsm_common.realtime import RtReport, RtRequest, apply_realtime

__all__ = ['Watchdog']


class Watchdog:
    """Call ``check()`` every ``period`` [s] on a daemon thread until :meth:`stop`.

    Parameters
    ----------
    period : float > 0 [s]
    check : callable
        The watchdog's test and reaction; an exception is handed to ``on_error`` and the
        thread goes on.
    name : str
        Thread name (``ps -L``, ``top -H``).
    rt : RtRequest, optional
        Real-time settings applied to the thread when it starts; :attr:`report` says what it
        got and ``on_ready(report)`` is called with it from the thread.
    """

    def __init__(self, period: float, check: Callable[[], None], name: str = 'watchdog',
                 rt: RtRequest | None = None,
                 on_error: Callable[[BaseException], None] | None = None,
                 on_ready: Callable[[RtReport], None] | None = None) -> None:
        if not period > 0:
            raise ValueError(f'watchdog period must be > 0, got {period!r}')
        self.period = float(period)
        self._check = check
        self._rt = rt
        self._on_error = on_error
        self._on_ready = on_ready
        self.report: RtReport | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> Watchdog:
        self._thread.start()
        return self

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the thread and wait for it (no ``check`` runs after this returns, unless it
        was stuck longer than ``timeout``)."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)

    def _run(self) -> None:
        if self._rt is not None:
            self.report = apply_realtime(self._rt)
            if self._on_ready is not None:
                self._on_ready(self.report)
        while not self._stop.wait(self.period):
            try:
                self._check()
            except Exception as exc:  # noqa: BLE001 - a watchdog must outlive one bad check
                if self._on_error is not None:
                    self._on_error(exc)
