"""The paper's Tests 1-3 (section VI): reference and load profiles, defined once.

The experiments (``pmsm_bringup.experiments.paper_tests``) run them on the graph and the
tuner (``pmsm_acs_tuner.scenarios``) scores candidates on them, both from these
definitions. No rclpy.

Each test lasts ``T = 3 s``; references are in rad/s of shaft speed, ``speed_per_volt``
(default the drive profile's, ``10 pi``) rad/s per volt of the drive's speed signal, so the
paper's "2 V" is ``r0 = 2 speed_per_volt = 20 pi rad/s`` (600 rpm).

=====  =====================================  ====================================
test   reference [speed-V]                     load torque T_L [N m]
=====  =====================================  ====================================
1      0 -> 2.0 at t = 0                       T_n for the whole test
2      2.0, then 2.5 at t = 1.5 s              T_n, then T_n - dT at t = 1.5 s (falls)
3      2.0, then 1.5 at t = 1.5 s              T_n, then T_n + dT at t = 1.5 s (rises)
=====  =====================================  ====================================

Load steps chosen: the "normal load" ``T_n = 1.0 N m`` is the motor's rated standstill torque
``M_0`` (Table 3: ``K_t = M_0 / I_0 = 1 N m / 1.65 A``), and ``dT = 0.5 N m`` (50 % of it).
Referred to the drive input through the plant's load gain (``g_L = 0.707 V/N m``, see
``pmsm_daq_bridge.plant``), ``T_n`` costs 0.71 V of command, and the steady commands of the
three operating points, ``(r / G0 + g_L T_L)`` with ``G0 = 0.9726``, are 2.76 V, 2.92 V and
2.60 V: well inside the DAC's 0..5 V, so the load steps disturb the loop without saturating it
in steady state, and the transients have room to use the full range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pmsm_common.drive import DRIVE

__all__ = ['DURATION', 'T_STEP', 'NORMAL_LOAD', 'LOAD_STEP', 'TESTS', 'Experiment',
           'make_experiment']

DURATION = 3.0
"""Length of every test [s]."""
T_STEP = 1.5
"""Instant of the second reference step in Tests 2 and 3 [s]."""
NORMAL_LOAD = 1.0
"""Normal load torque T_n [N m] (the motor's rated standstill torque M_0)."""
LOAD_STEP = 0.5
"""Load step dT of Tests 2 and 3 [N m]."""
TESTS = (1, 2, 3)


@dataclass(frozen=True)
class Experiment:
    """One test: piecewise-constant reference and load over ``duration``.

    Attributes
    ----------
    test : int
    segments : tuple of (t_start [s], reference [rad/s], load [N m])
        The first segment starts at 0; the inputs change at each ``t_start``.
    duration : float [s]
    y0 : float [rad/s]
        Value before the measured (last) step.
    """

    test: int
    segments: tuple[tuple[float, float, float], ...]
    duration: float = DURATION
    y0: float = 0.0
    description: str = ''

    @property
    def t_step(self) -> float:
        """Instant of the last reference step [s] (metrics are measured from it)."""
        return self.segments[-1][0]

    @property
    def reference(self) -> float:
        """Final reference [rad/s]."""
        return self.segments[-1][1]

    def reference_at(self, t) -> np.ndarray:
        """Reference in force at times ``t`` [s]."""
        t = np.asarray(t, dtype=float)
        out = np.full(t.shape, self.segments[0][1])
        for t0, r, _ in self.segments[1:]:
            out = np.where(t >= t0, r, out)
        return out

    def to_dict(self) -> dict:
        return {'test': self.test, 'duration': self.duration, 't_step': self.t_step,
                'segments': [list(s) for s in self.segments], 'y0': self.y0,
                'description': self.description}


def make_experiment(test: int, speed_per_volt: float = DRIVE.speed_per_volt,
                    normal_load: float = NORMAL_LOAD, load_step: float = LOAD_STEP,
                    duration: float = DURATION, t_step: float = T_STEP) -> Experiment:
    """The paper's Test 1, 2 or 3 (see the module docstring).

    Raises
    ------
    ValueError
        Unknown test, non-positive scaling or duration, a step outside the test.
    """
    if test not in TESTS:
        raise ValueError(f'unknown test {test!r}: the paper has Tests 1, 2 and 3')
    if not (math.isfinite(speed_per_volt) and speed_per_volt > 0):
        raise ValueError(f'speed_per_volt must be > 0, got {speed_per_volt!r}')
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f'duration must be > 0 [s], got {duration!r}')
    r0 = 2.0 * speed_per_volt
    if test == 1:
        return Experiment(1, ((0.0, r0, normal_load),), duration, 0.0,
                          'step to 2 V of speed signal under normal load')
    if not 0 < t_step < duration:
        raise ValueError(f't_step must lie inside the test (0, {duration}), got {t_step!r}')
    sign = 1.0 if test == 2 else -1.0
    r1 = r0 + sign * 0.5 * speed_per_volt
    l1 = normal_load - sign * load_step
    what = ('reference +0.5 V and load falls' if test == 2
            else 'reference -0.5 V and load rises')
    return Experiment(test, ((0.0, r0, normal_load), (t_step, r1, l1)), duration, r0,
                      f'2 V under normal load; at {t_step} s {what}')
