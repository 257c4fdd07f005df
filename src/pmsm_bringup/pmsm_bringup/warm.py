"""Kernels compiled ahead of their first use, in background processes, one group each.

::

    python -m pmsm_bringup.warm [GROUP ...]      # default: every group, one process each

A kernel compiles at its first call (:mod:`pmsm_common.jit`); a command that knows it will
need a group soon starts :func:`start` at its beginning, and the group compiles on another core
while the command does other work. Each group calls the very code path that will use the
kernels, with tiny inputs, so it compiles the signatures that path needs. When the command
reaches the kernel first it waits for the helper's compilation (the kernel's compile lock)
and loads it; a group already in the cache only loads (about a second). ``pmsm demo`` warms
``tuner`` while the graph starts and identifies; the test session warms every group.

Groups (:data:`GROUPS`): ``tuner`` (the tuner's closed loop on its default path and the ACS
colony, PID and FSTOPID), ``tuner_serial`` (the serial closed loop, ``threads=0``), ``law``
(the controller's law: one sample, a batch, a trace; the fuzzy kernel), ``physical`` (the
physical drive model).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable

__all__ = ['GROUPS', 'warm', 'start', 'main']


def _tuner(threads: int) -> None:
    from pmsm_acs_tuner.acs import AcsParams
    from pmsm_acs_tuner.tuner import TuneError, Tuner
    from pmsm_common.drive import DRIVE

    from pmsm_controller import controllers

    for target in controllers.names():
        try:        # two candidates: whether one passes does not matter, only compiling
            Tuner(*DRIVE.model_rad(), target=target, threads=threads,
                  acs=AcsParams(ants=2, iterations=1)).tune()
        except TuneError:
            pass


def _law() -> None:
    import numpy as np
    from pmsm_controller.rules import load_rules
    from pmsm_controller.speed_controller import SpeedController

    from pmsm_controller import fuzzy, law

    tables = load_rules()
    SpeedController().warm_up()
    params = law.pack_params(kp=np.array([0.1]), ki=np.array([5.0]), kd=np.array([5e-4]))
    for mode in ('pid', 'fstpid'):
        opts = law.pack_options(mode=mode, batch=1)
        state = law.init_state(1)
        law.step(params, opts, tables, 60.0, 0.0, 1e-3, state)
        law.run_trace(params, opts, tables, np.full((1, 4), 60.0), np.zeros((1, 4)), 1e-3,
                      state)
    fuzzy.fuzzy_multipliers(np.zeros(2), np.zeros(2), tables)


def _physical() -> None:
    import numpy as np
    from pmsm_daq_bridge.physical import PhysicalPlant, simulate_motor

    phys = PhysicalPlant()
    phys.advance_scalar([0.0] * phys.nx, phys.input_scalar(1.0, 0.0))
    phys.warm_up()          # sim_plant's path: a state array, with and without the I/O delay
    phys.simulate(np.ones((1, 3)))
    simulate_motor(phys.drive, np.zeros((2, 2)))


GROUPS: dict[str, Callable[[], None]] = {
    'tuner': lambda: _tuner(1),
    'tuner_serial': lambda: _tuner(0),
    'law': _law,
    'physical': _physical,
}
"""Group name -> the calls that compile (or load) its kernels."""


def warm(group: str) -> float:
    """Compile or load group ``group``'s kernels in this process; the seconds it took."""
    t0 = time.perf_counter()
    GROUPS[group]()
    return time.perf_counter() - t0


def start(groups=None, log=None) -> list[subprocess.Popen]:
    """One background process per group (default: all), niced so that the command that
    started them keeps its priority; ``log`` (a file or None) takes their output."""
    names = list(GROUPS) if groups is None else list(groups)
    out = log if log is not None else subprocess.DEVNULL
    return [subprocess.Popen([sys.executable, '-m', 'pmsm_bringup.warm', g],
                             stdin=subprocess.DEVNULL, stdout=out, stderr=out,
                             preexec_fn=lambda: os.nice(5))
            for g in names]


def main(argv: list[str] | None = None) -> int:
    names = sys.argv[1:] if argv is None else argv
    unknown = [g for g in names if g not in GROUPS]
    if unknown:
        print(f'pmsm_bringup.warm: unknown group(s) {unknown}; have {list(GROUPS)}',
              file=sys.stderr)
        return 2
    if len(names) != 1:
        procs = start(names or None)
        return max((p.wait() for p in procs), default=0)
    print(f'{names[0]}: {warm(names[0]):.1f} s', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
