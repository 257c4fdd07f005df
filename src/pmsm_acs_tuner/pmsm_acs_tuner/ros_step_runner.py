"""The ROS side of a verification step (:mod:`pmsm_acs_tuner.verify`): the references of a
:class:`~pmsm_acs_tuner.verify.StepPlan` on ``speed_reference``, the ``speed`` samples and the
``voltage_command`` answers recorded, a divergence stopped at once.

The subscriptions and the publisher live only while a plan runs, on a node of their own (a
1 kHz ``speed`` reader in
the tuner's process otherwise costs CPU and keeps a lockstep plant's writer waiting on one
reader more; a standing ``speed_reference`` writer would be one more source of the reference
for the recorder and the experiments to tell apart). The reference changes are published
from the speed callback of the sample that ends a hold. That reader may be behind the loop
(a lockstep loop runs as fast as the controller answers, whoever else reads; on the rig, the
host's latency), so the change takes effect where the loop is by then, not at the plan's
sample: the run takes each sample's receive time (the middleware's) and counts the step in
force from the first sample received after it was published (the controller may have taken
it one sample earlier, or, as one run met, much later: the verification finds it on the
commands), holds it a window and a half from there, and the step
back alike (:attr:`~pmsm_acs_tuner.verify.StepRecord.onsets`).
Published from the plan's samples and judged there, a step one lockstep run took 40 samples
late and another 11 failed gains that held on the plant.

Where the step took effect is then read off the controller itself: its ``~/state`` row
published with a new reference carries ``reference_t``, the stamp of the last sample it
answered before that reference, so the step is in force from the first recorded sample
stamped later (:attr:`~pmsm_acs_tuner.verify.StepRecord.onsets_exact`). The receive times only
bound it; a search on the commands about them found the step a sample or more off now and
then (at 100 Hz a verdict that changed from run to run for the same gains).
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
from pmsm_common.ros_runtime import LOOP_QOS, PUB_QOS
from rclpy.executors import ExternalShutdownException, ShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

from .verify import StepPlan, StepRecord

__all__ = ['StepRunner', 'RECORD_QOS']


RECORD_QOS = PUB_QOS
"""The run's readers of ``speed`` and ``voltage_command``: the loop writers' own history
(``PUB_QOS``: 1000, reliable), deep enough that a reader that falls behind a lockstep loop
(which runs as fast as the controller answers, whether this reader keeps up or not) takes
every sample late rather than loses some. With the loop's own depth of 10 such a reader lost
samples and indexed the rest as if none were missing: a step response that jumped 17 rad/s in
one sample."""

MAX_ROOM = 16
"""A run records at most this many times its first room of ``settle + 4 window`` samples
(doubled as needed) before it gives up on steps that did not take effect."""

COMMAND_DRAIN = 0.25
"""How long a run waits after its last sample for the commands answering the samples before it
[s] (five of the reliable writers' 50 ms heartbeats: a command lost on the way and repaired)."""

PRESETTLE_BAND = 0.02
"""The loop is at ``r0`` before a step when the speed stays within this share of
``max(|r0|, |step|)`` of it (the 2 % band of the tests) ..."""
PRESETTLE_HOLD = 10
"""... for this many samples in a row; it gets at most ``100 + 2 settle_samples`` samples
(twice what the model needs to settle from rest, the plan's settle hold), and a speed off
``r0`` by more than the abort limit ends it at once."""


class StepRunner:
    """Runs a plan through ``node``'s topics (relative names, the node's namespace).

    Parameters
    ----------
    node : rclpy Node
    max_speed : float > 0 [rad/s]
        A sample beyond it aborts the run.
    sample_timeout : float > 0 [s]
        No sample for this long aborts the run.
    controller : str or None
        The controller node whose ``~/state`` says from which sample on each reference held
        (None: the onsets are estimated from the receive times alone).
    """

    def __init__(self, node, max_speed: float, sample_timeout: float = 2.0,
                 controller: str | None = None) -> None:
        self.node = node
        self.max_speed = float(max_speed)
        self.sample_timeout = float(sample_timeout)
        self.controller = controller
        self._state_cols: tuple[str, int, int] | None = None
        self._lock = threading.Lock()
        self._done = threading.Event()
        self._rec: StepRecord | None = None
        self._plan: StepPlan | None = None
        self._limit = math.inf
        self._pre: dict | None = None
        self._msg = Float64()
        self._last = time.monotonic()
        self._steps: dict = {}
        self._room = 0

    # -- callbacks ---------------------------------------------------------------------
    def _on_speed(self, msg: JointState, info) -> None:
        # info: the middleware's message info (its received_timestamp [ns], system clock)
        with self._lock:
            pre = self._pre
            if pre is not None:
                self._presettle(pre, msg)
                return
            rec, plan = self._rec, self._plan
            if rec is None or self._done.is_set():
                return
            self._last = time.monotonic()
            k = rec.samples
            if k >= rec.y.size:
                if rec.y.size >= MAX_ROOM * self._room:
                    rec.aborted = rec.aborted or self._too_late(plan)
                    self._done.set()
                    return
                rec.grow()      # the reader far behind the loop: the steps came late
            y = float(msg.velocity[0]) if len(msg.velocity) else math.nan
            rec.y[k] = y
            rec.t[k] = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            if len(msg.effort):
                rec.effort[k] = float(msg.effort[0])
            st = self._steps
            try:
                recv = int(info['received_timestamp'])
            except (KeyError, TypeError, ValueError):
                recv = 0
            if recv <= 0:
                recv = time.time_ns()       # no receive time: when it was taken
            for t_key, k_key in (('t_up', 'k_up'), ('t_dn', 'k_dn')):
                if st[t_key] is not None and st[k_key] is None and recv > st[t_key]:
                    st[k_key] = k
            s, w = plan.settle_samples, plan.window_samples
            r = plan.r1 if st['k_up'] is not None and st['k_dn'] is None else plan.r0
            rec.r[k] = r
            rec.samples = k + 1
            if not math.isfinite(y) or abs(y) > self.max_speed:
                rec.aborted = (f'speed {y:.4g} rad/s beyond max_speed {self.max_speed:.4g}'
                               if math.isfinite(y) else 'a non-finite speed sample')
            elif k >= s and abs(y - r) > self._limit:
                rec.aborted = (f'diverging: |speed - reference| = {abs(y - r):.3g} rad/s, '
                               f'beyond {self._limit:.3g} rad/s, {k - s} samples after the step')
            if rec.aborted:
                self._done.set()
                return
            # the next reference, published after the last sample of a hold: the plan's
            # settle hold, then a window and a half from where the step took effect (room
            # for a change the controller took later than the samples say)
            if k + 1 == s and st['t_up'] is None:
                self._publish(plan.r1)
                st['t_up'] = time.time_ns()
            elif (st['k_up'] is not None and st['t_dn'] is None
                  and k + 1 >= st['k_up'] + w + w // 2):
                self._publish(plan.r0)
                st['t_dn'] = time.time_ns()
            if st['k_dn'] is not None and k + 1 >= st['k_dn'] + w + w // 2:
                rec.onsets = (st['k_up'], st['k_dn'])
                self._done.set()

    def _too_late(self, plan: StepPlan) -> str:
        st = self._steps
        return (f'the steps did not take effect in time to be judged: {self._room * MAX_ROOM} '
                f'samples recorded (the plan: {plan.settle_samples} + 2 x '
                f'{plan.window_samples}), the step in force from sample {st["k_up"]}, the step '
                f'back from {st["k_dn"]}')

    def _presettle(self, pre: dict, msg: JointState) -> None:
        """Before the plan's first sample (under the lock): the loop, with the new gains and
        ``r0`` in force, is to stay within ``pre['tol']`` of ``r0`` for ``pre['hold']``
        samples in a row. The plant comes from wherever the last phase left it (a held
        command, another operating point), while the prediction starts settled at ``r0``: a
        step taken before the loop got there is judged against the wrong start."""
        self._last = time.monotonic()
        if pre['done'].is_set():
            return      # decided: the samples until the run takes over change nothing
        y = float(msg.velocity[0]) if len(msg.velocity) else math.nan
        pre['seen'] += 1
        pre['last'] = y
        if pre['seen'] == 1 and math.isfinite(y):
            pre['e0'] = abs(y - pre['r0'])      # the approach starts this far off
        pre['run'] = pre['run'] + 1 if math.isfinite(y) and abs(y - pre['r0']) <= pre['tol'] \
            else 0
        if pre['run'] >= pre['hold'] or pre['seen'] >= pre['max'] or not math.isfinite(y) \
                or abs(y) > self.max_speed or abs(y - pre['r0']) > pre['e0'] + pre['limit']:
            pre['done'].set()

    def _on_state(self, msg: Float64MultiArray) -> None:
        """The controller's row: with a reference the run published, the stamp from which on
        it held (the first row showing the step, then the first showing the step back)."""
        if not msg.layout.dim:
            return
        label = msg.layout.dim[0].label
        cols = self._state_cols
        if cols is None or cols[0] != label:
            names = label.split(',')
            if 'reference' not in names or 'reference_t' not in names:
                return
            cols = self._state_cols = (label, names.index('reference'),
                                       names.index('reference_t'))
        if len(msg.data) <= max(cols[1], cols[2]):
            return
        ref, ref_t = float(msg.data[cols[1]]), float(msg.data[cols[2]])
        with self._lock:
            st, plan = self._steps, self._plan
            if plan is None or not st or not math.isfinite(ref_t):
                return
            if st['t_up'] is not None and st['rt_up'] is None and ref == float(plan.r1):
                st['rt_up'] = ref_t
            elif (st['t_dn'] is not None and st['rt_up'] is not None and st['rt_dn'] is None
                  and ref == float(plan.r0)):
                st['rt_dn'] = ref_t

    def _exact_onsets(self, rec: StepRecord) -> None:
        """Each step from the first sample stamped after the controller's ``reference_t`` for
        it, when the controller said both (module docstring)."""
        st = self._steps
        if rec.onsets is None or st.get('rt_up') is None or st.get('rt_dn') is None:
            return
        t = rec.t[:rec.samples]
        k_up = int(np.searchsorted(t, st['rt_up'], side='right'))
        k_dn = int(np.searchsorted(t, st['rt_dn'], side='right'))
        if 0 < k_up < k_dn < rec.samples and np.all(np.diff(t) > 0):
            rec.onsets = (k_up, k_dn)
            rec.onsets_exact = True

    def _on_command(self, msg: Float64) -> None:
        with self._lock:
            rec = self._rec
            if rec is None:
                return
            # after the last sample the commands that answer the samples before it still
            # count: they may come in behind it (another subscription of this executor)
            room = rec.samples if self._done.is_set() else rec.y.size
            if len(rec.u) < room:
                rec.u.append(float(msg.data))

    def _publish(self, r: float) -> None:
        self._msg.data = float(r)
        self._pub.publish(self._msg)

    # -- a run -------------------------------------------------------------------------
    def _wait(self, cond, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return True
            time.sleep(0.01)
        return cond()

    def _await(self, event: threading.Event, timeout: float, should_stop,
               late: str) -> str | None:
        """Wait for ``event`` (set by the speed callback); the reason to abort, or None:
        no sample for ``sample_timeout``, ``late`` after ``timeout`` s, or stopped."""
        deadline = time.monotonic() + timeout
        while not event.wait(0.05):
            now = time.monotonic()
            if now - self._last > self.sample_timeout:
                return f'no speed sample for {self.sample_timeout:g} s'
            if now > deadline:
                return late
            if should_stop is not None and should_stop():
                return 'stopped'
        return None

    def run(self, plan: StepPlan, abort_limit: float, timeout: float = 60.0,
            should_stop=None) -> StepRecord:
        """Run ``plan``; a step error beyond ``abort_limit`` [rad/s] aborts at once. The
        reference is left at ``plan.r0``.

        The topics live on a child node ``<node>_verify`` made for the run and spun by an
        executor of its own in a thread of its own; after the run that thread is joined
        first, then the node destroyed, so no executor holds its entities while they go
        (destroying a subscription under a spinning executor raises in that executor)."""
        # room for each step's window and a half, and as much again (more as it comes)
        n = plan.settle_samples + 4 * plan.window_samples
        self._room = n
        parent = self.node
        name = f'{parent.get_name()}_verify'
        node = Node(name, context=parent.context, namespace=parent.get_namespace(),
                    cli_args=['--ros-args', '-r', f'__node:={name}'],
                    start_parameter_services=False)
        self._pub = node.create_publisher(Float64, 'speed_reference', LOOP_QOS)
        sub_y = node.create_subscription(JointState, 'speed', self._on_speed, RECORD_QOS)
        node.create_subscription(Float64, 'voltage_command', self._on_command, RECORD_QOS)
        if self.controller:
            node.create_subscription(Float64MultiArray, f'{self.controller}/state',
                                     self._on_state, RECORD_QOS)
        ex = SingleThreadedExecutor(context=parent.context)
        ex.add_node(node)
        spinning = threading.Event()
        spinning.set()

        def spin() -> None:
            try:
                while spinning.is_set() and parent.context.ok():
                    ex.spin_once(timeout_sec=0.05)
            except (ExternalShutdownException, ShutdownException):
                pass

        th = threading.Thread(target=spin, name='verify_step', daemon=True)
        th.start()
        rec = StepRecord(n)
        try:
            matched = self._wait(lambda: self._pub.get_subscription_count() > 0
                                 and sub_y.get_publisher_count() > 0, 10.0)
            if not matched:
                rec.aborted = ('no controller subscribes to speed_reference, or no plant '
                               'publishes speed')
                return rec
            self._publish(plan.r0)
            # the loop at r0 before the plan's first sample (PRESETTLE_* in samples: a
            # lockstep plant's samples come as fast as the loop answers them)
            pre = {'r0': float(plan.r0), 'tol': PRESETTLE_BAND * max(abs(plan.r0),
                                                                     abs(plan.step)),
                   'hold': PRESETTLE_HOLD, 'max': 100 + 2 * plan.settle_samples,
                   'limit': float(abort_limit), 'e0': 0.0,
                   'seen': 0, 'run': 0, 'last': math.nan, 'done': threading.Event()}
            with self._lock:
                self._pre = pre
                self._last = time.monotonic()
            rec.aborted = self._await(pre['done'], timeout, should_stop,
                                      f'the loop did not reach r0 within {timeout:g} s')
            with self._lock:
                self._pre = None
            if rec.aborted:
                return rec
            if pre['run'] < pre['hold']:
                off = abs(pre['last'] - plan.r0)
                rec.aborted = (f'diverging before the step: |speed - r0| = {off:.3g} rad/s, '
                               f'beyond {pre["e0"] + abort_limit:.3g} rad/s (its start '
                               f'{pre["e0"]:.3g} + {abort_limit:.3g})'
                               if off > pre['e0'] + abort_limit else
                               f'not settled at r0 = {plan.r0:.4g} rad/s before the step: '
                               f'{pre["seen"]} samples with the new gains, the last '
                               f'{pre["last"]:.4g} rad/s (band +-{pre["tol"]:.3g} rad/s for '
                               f'{pre["hold"]} samples)')
                return rec
            self._done.clear()
            with self._lock:
                self._steps = {'t_up': None, 't_dn': None, 'k_up': None, 'k_dn': None,
                               'rt_up': None, 'rt_dn': None}
                self._limit = float(abort_limit)
                self._plan = plan
                self._rec = rec
                self._last = time.monotonic()
            # the callback's own reason (diverging, beyond max_speed) stands
            why = self._await(self._done, timeout, should_stop,
                              f'the step took longer than {timeout:g} s')
            if why:
                rec.aborted = why
            elif not rec.aborted:
                # the commands of every sample but the last (whose answer may come after
                # the run), and the controller's word on the step back, for at most
                # COMMAND_DRAIN
                st = self._steps
                self._wait(lambda: len(rec.u) >= rec.samples - 1 and (
                    not self.controller or st['rt_dn'] is not None), COMMAND_DRAIN)
                with self._lock:
                    self._exact_onsets(rec)
        finally:
            with self._lock:
                self._rec = None
                self._plan = None
            # r0 has been in force since the last hold began (or the run stopped early:
            # once more before the writer goes)
            if rec.aborted:
                self._publish(plan.r0)
                time.sleep(0.05)
            spinning.clear()
            th.join(timeout=5.0)
            ex.shutdown(timeout_sec=1.0)
            node.destroy_node()
        return rec
