"""The paper's experiments (section VI, Tests 1-3), their traces and their metrics (no rclpy).

The tests themselves (:class:`Experiment`, :func:`make_experiment` and the constants) are
defined in :mod:`pmsm_common.paper_tests`, which the tuner's scenarios use too; they are
re-exported here.

(The references, the load steps and why they were chosen are in that module's docstring.)

Metrics (:func:`experiment_metrics`) are measured after the last reference step ``t_s``
(0 for Test 1, 1.5 s for Tests 2 and 3), on the samples ``t >= t_s``, for the step from the
previous reference ``y0`` (0 for Test 1) to the final reference ``r``, with the definitions of
``pmsm_acs_tuner.metrics.step_metrics`` (10-90 % rise time, overshoot relative to the step,
2 % settling band, rectangle-rule IAE, delay time to half the step), except the steady-state
error, which is the mean error over the last 100 ms, ``e_ss = |r - mean(y[t > T - 0.1])|``
[rad/s], so that one noisy sample does not decide it. Times are in seconds from the step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pmsm_common.paper_tests import (
    DURATION,
    LOAD_STEP,
    NORMAL_LOAD,
    T_STEP,
    TESTS,
    Experiment,
    make_experiment,
)

__all__ = [
    'DURATION',
    'T_STEP',
    'NORMAL_LOAD',
    'LOAD_STEP',
    'Experiment',
    'Trace',
    'TESTS',
    'make_experiment',
    'experiment_metrics',
    'read_trace',
    'METRIC_KEYS',
]

METRIC_KEYS = ('rise_time', 'overshoot_percent', 'settling_time', 'steady_state_error', 'iae',
               'delay_time')


@dataclass
class Trace:
    """A recorded run on the plant's sample grid.

    Attributes
    ----------
    t : ndarray [s]
        Sample times (the speed messages' stamps).
    speed : ndarray [rad/s]
    reference : ndarray [rad/s]
        Reference in force when each sample was taken (from the recorded topic; NaN before
        the first one).
    u : ndarray [V]
        The command answering each sample (NaN where none was recorded).
    load : ndarray [N m]
        Load torque in force (NaN where none was recorded).
    state : dict of ndarray
        The controller's ``~/state`` fields, on their own time base ``state['t']``.
    n_commands : int
        How many commands the bag held (-1: unknown).
    """

    t: np.ndarray
    speed: np.ndarray
    reference: np.ndarray
    u: np.ndarray
    load: np.ndarray
    state: dict = field(default_factory=dict)
    n_commands: int = -1

    @property
    def ts(self) -> float:
        """Median sampling period [s]."""
        return float(np.median(np.diff(self.t))) if self.t.size > 1 else math.nan

    def to_npz(self, path: Path) -> None:
        extra = {f'state_{k}': v for k, v in self.state.items()}
        np.savez_compressed(path, t=self.t, speed=self.speed, reference=self.reference,
                            u=self.u, load=self.load, **extra)

    @classmethod
    def from_npz(cls, path: Path) -> Trace:
        with np.load(path) as z:
            state = {k[6:]: z[k] for k in z.files if k.startswith('state_')}
            return cls(z['t'], z['speed'], z['reference'], z['u'], z['load'], state)


def read_trace(bag: Path | str, namespace: str = '/pmsm',
               controller: str = 'fstpid_controller') -> Trace:
    """Rebuild a :class:`Trace` from a recorded bag.

    Each topic's messages keep their order on the (reliable) channel. When the bag holds as
    many ``voltage_command`` as ``speed`` messages (lockstep: each sample is answered by
    exactly one command) the k-th command is the answer to the k-th sample; otherwise each
    command is paired with the latest sample logged before it (the recorder's callbacks of two
    topics may run out of order, so this is approximate). The reference and load in force
    when a sample was logged are attached to it (they change only while the plant is paused).

    Raises
    ------
    pmsm_bags.bag.BagError
        Missing, truncated or damaged bag, or no speed samples in it.
    """
    from pmsm_bags.bag import BagError, BagReader, decode

    ns = namespace.rstrip('/')
    speed_t, speed_v, speed_log, ref, load = [], [], [], [], []
    cmd_v, cmd_log = [], []
    st_rows, st_fields = [], None
    cur_ref = cur_load = math.nan
    topics = {f'{ns}/speed': 'speed', f'{ns}/voltage_command': 'cmd',
              f'{ns}/speed_reference': 'ref', f'{ns}/load_torque': 'load',
              f'{ns}/{controller}/state': 'state'}
    types = {'speed': 'sensor_msgs/msg/JointState', 'cmd': 'std_msgs/msg/Float64',
             'ref': 'std_msgs/msg/Float64', 'load': 'std_msgs/msg/Float64',
             'state': 'std_msgs/msg/Float64MultiArray'}
    with BagReader(bag) as r:
        for m in r.messages(topics=list(topics)):
            kind = topics[m.topic]
            msg = decode(types[kind], m.data)
            if kind == 'speed':
                if not len(msg.velocity):
                    continue
                speed_t.append(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)
                speed_v.append(float(msg.velocity[0]))
                speed_log.append(m.log_ns)
                ref.append(cur_ref)
                load.append(cur_load)
            elif kind == 'cmd':
                cmd_v.append(float(msg.data))
                cmd_log.append(m.log_ns)
            elif kind == 'ref':
                cur_ref = float(msg.data)
            elif kind == 'load':
                cur_load = float(msg.data)
            else:
                if msg.layout.dim:
                    st_fields = msg.layout.dim[0].label.split(',')
                if st_fields and len(msg.data) >= len(st_fields):
                    st_rows.append(np.asarray(msg.data[:len(st_fields)], dtype=float))
    if not speed_t:
        raise BagError(f'{bag}: no {ns}/speed samples in the bag')
    u = np.full(len(speed_t), math.nan)
    if len(cmd_v) == len(speed_t):
        u[:] = cmd_v
    elif cmd_v:
        k = np.searchsorted(np.asarray(speed_log), np.asarray(cmd_log), side='right') - 1
        ok = k >= 0
        u[k[ok]] = np.asarray(cmd_v)[ok]
        # the command in force at each sample: hold the last one (wall clock: a late answer
        # acts one period later)
        idx = np.where(np.isfinite(u), np.arange(u.size), 0)
        np.maximum.accumulate(idx, out=idx)
        u = np.where(np.isfinite(u[idx]), u[idx], u)
    state = {}
    if st_rows and st_fields:
        arr = np.vstack(st_rows)
        state = {f: arr[:, i] for i, f in enumerate(st_fields)}
    tr = Trace(np.asarray(speed_t), np.asarray(speed_v), np.asarray(ref), u,
               np.asarray(load), state)
    tr.n_commands = len(cmd_v)
    return tr


def experiment_metrics(exp: Experiment, t, y, ss_window: float = 0.1) -> dict:
    """Step metrics after the last reference step (see the module docstring).

    Parameters
    ----------
    exp : Experiment
    t : array_like [s]
        Sample times.
    y : array_like [rad/s]
        Measured speed.
    ss_window : float [s]
        Averaging window of the steady-state error at the end of the test.

    Returns
    -------
    dict
        ``rise_time`` [s], ``overshoot_percent`` [%], ``settling_time`` [s] (None if not
        settled), ``steady_state_error`` [rad/s], ``iae`` [rad], ``delay_time`` [s] (to half
        the step; None if never), and ``samples``.
    """
    from pmsm_acs_tuner.metrics import step_metrics

    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.shape != y.shape or t.size < 3:
        raise ValueError('t and y must be 1-D arrays of the same length (>= 3 samples)')
    sel = t >= exp.t_step - 1e-9
    ts_, ys = t[sel], y[sel]
    if ts_.size < 3:
        raise ValueError(f'fewer than 3 samples after the step at {exp.t_step} s')
    ts = float(np.median(np.diff(ts_)))
    m = step_metrics(ys, exp.reference, ts, y0=exp.y0).row(0)
    tail = ys[ts_ > ts_[-1] - ss_window]
    out = {
        'rise_time': m['rise_time'],
        'overshoot_percent': m['overshoot_percent'],
        'settling_time': m['settling_time'],
        'steady_state_error': float(abs(exp.reference - np.mean(tail))),
        'iae': m['iae'],
        'delay_time': m['delay_time'],
        'samples': int(ys.size),
    }
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in out.items()}
