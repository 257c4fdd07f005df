"""Per-sample cost of the simulated drive's I/O delay on the float path sim_plant runs.

    .venv/bin/python bench/io_delay_cost.py [--rate HZ]

Prints the cost of one period (command, delay line, state update, measurement) of the LTI and
the physical plant without delay, with the profile-like delay (2 ms, no jitter: the two
precomputed discretizations) and with jitter (+-1 ms: one matrix exponential per switch),
best of 5 runs of 2000 periods each. No ROS, writes nothing (not a ``make bench`` group).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from pmsm_daq_bridge.io_delay import CommandDelay
from pmsm_daq_bridge.physical import PhysicalPlant
from pmsm_daq_bridge.plant import Plant


def per_period_us(plant, delay: bool, n: int = 2000, repeat: int = 5) -> float:
    rng = np.random.default_rng(0)
    best = float('inf')
    for _ in range(repeat):
        line = CommandDelay(plant.io, np.random.default_rng(1)) if delay else None
        x = plant.initial_state(1)[0].tolist()
        u_in = plant.input_scalar(0.0, 0.0)
        t0 = time.perf_counter()
        for k in range(n):
            plant.measure_scalar(x, u_in, rng)
            applied, _ = plant.command_scalar(1.0 + 0.5 * (k % 50 > 25))
            if line is None:
                u_in = plant.input_scalar(applied, 0.0)
                x = plant.advance_scalar(x, u_in)
            else:
                start, sw = line.period(applied)
                x, u_in = plant.advance_delayed_scalar(x, start, sw, 0.0)
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--rate', type=float, default=100.0, help='loop rate [Hz] (default 100)')
    ts = 1.0 / ap.parse_args().rate
    cases = [('none', 0.0, 0.0), ('2 ms', 2e-3, 0.0), ('2 ms +- 1 ms', 2e-3, 1e-3)]
    for name, make in (('lti', lambda d, j: Plant(ts=ts, noise_std=0.01, io_delay=d,
                                                  io_jitter=j)),
                       ('physical', lambda d, j: PhysicalPlant(ts=ts, noise_std=0.01,
                                                               io_delay=d, io_jitter=j))):
        make(0.0, 0.0).simulate(np.ones(3), rng=np.random.default_rng(0))   # compile
        make(2e-3, 1e-3).simulate(np.ones(3), rng=np.random.default_rng(0),
                                  io_rng=np.random.default_rng(0))
        for label, d, j in cases:
            plant = make(d, j)
            us = per_period_us(plant, plant.io.active)
            print(f'{name:9s} period {ts * 1e3:g} ms  io_delay {label:13s} {us:8.2f} us/period')


if __name__ == '__main__':
    main()
