"""Compile the numba kernels once into their on-disk cache (run by scripts/setup.sh).

Every node and command that runs the control law loads the compiled kernels from the
workspace's numba cache (:mod:`pmsm_common.jit`: keyed on the hash of the kernels' sources)
instead of compiling them at start; on a fresh checkout compiling takes tens of seconds, which
would otherwise fall on the first node start or the first tune. Cache folders of earlier
versions of the kernel modules are removed afterwards.
"""

from __future__ import annotations

import sys
import time

import numpy as np


def main() -> int:
    t0 = time.perf_counter()
    from pmsm_acs_tuner.acs import AcsParams
    from pmsm_acs_tuner.tuner import TuneError, Tuner
    from pmsm_common.drive import DRIVE
    from pmsm_controller.rules import load_rules
    from pmsm_daq_bridge.physical import PhysicalPlant, simulate_motor

    from pmsm_controller import controllers, law

    tables = load_rules()
    phys = PhysicalPlant()
    phys.advance_scalar([0.0] * phys.nx, phys.input_scalar(1.0, 0.0))
    phys.advance_scalar(phys.scalar_state(), phys.input_scalar(1.0, 0.0))
    phys.simulate(np.ones((1, 3)))
    simulate_motor(phys.drive, np.zeros((2, 2)))
    for mode in controllers.names():
        params = law.pack_params(kp=np.array([0.1]), ki=np.array([5.0]), kd=np.array([5e-4]))
        opts = law.pack_options(mode=mode, batch=1)
        state = law.init_state(1)
        r, y = np.full((1, 4), 60.0), np.zeros((1, 4))
        law.step(params, opts, tables, r[:, 0], y[:, 0], np.full(1, 1e-3), state)
        law.run_trace(params, opts, tables, r, y, np.full(4, 1e-3), state)
        h, xs, res = law.make_scratch()
        terms = np.empty((1, law.NT))
        law.step_one(params[0], opts[0], tables.in_mf, tables.out_mf, tables.rules, 1.0, 0.0,
                     1e-3, state[0], terms[0], h, xs, res)
        law.step_kernel(params, opts, tables.in_mf, tables.out_mf, tables.rules, r[:, 0],
                        y[:, 0], np.full(1, 1e-3), state, terms)
        for threads in (0, 1):
            try:        # two candidates: whether one passes does not matter, only compiling
                Tuner(*DRIVE.model_rad(), target=mode, threads=threads,
                      acs=AcsParams(ants=2, iterations=1)).tune()
            except TuneError:
                pass
    from pmsm_common import jit

    compiled = sum(sum(k.stats.cache_misses.values()) for k in jit.kernels())
    loaded = sum(sum(k.stats.cache_hits.values()) for k in jit.kernels())
    removed = jit.prune()
    print(f'numba kernels: {compiled} compiled, {loaded} loaded from {jit.cache_root()} in '
          f'{time.perf_counter() - t0:.1f} s'
          + (f' ({len(removed)} stale cache folders removed)' if removed else ''),
          file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
