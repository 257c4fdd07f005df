"""Leaving a process once its work is done, without the interpreter's teardown.

:func:`exit_now` does what the interpreter does first at exit, in its order: it waits for the
threads that are not daemons (``threading._shutdown``: the workers of a
``concurrent.futures`` pool finish their job and leave, a fit or a figure is completed), then
runs the exit handlers (``atexit``: logging's flush, temporary folders), flushes stdout and
stderr and ends the process with ``os._exit``. What it skips is the
finalization of every module and object still alive: with numba and matplotlib imported that
alone took 0.3 s each (``python -c "import numba"``: 0.62 s against 0.33 s), paid by every
``pmsm`` command and every node process after its last line, and waited for by whoever waits
for that process (the experiments for each run's recorder, the graph's stop). Call it only
where every file the process writes is closed and nothing else is to run: the end of a
console command's ``main``."""

from __future__ import annotations

import atexit
import os
import sys
import threading

__all__ = ['exit_now']


def exit_now(code: int | None) -> None:
    """End the process with exit status ``code`` (None: 0) after its other threads, the exit
    handlers and a flush of stdout and stderr (module docstring)."""
    threading._shutdown()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):   # a closed pipe: nothing left to lose
            pass
    os._exit(code if isinstance(code, int) else 0)
