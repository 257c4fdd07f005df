"""The acs_tuner node verifies tuned gains on the plant before they stay: a real controller
node, a lockstep plant node whose drive is (or is not) the tuner's model, in-process."""

from __future__ import annotations

import collections
import json
import threading

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from pmsm_acs_tuner.acs_tuner_node import AcsTunerNode  # noqa: E402
from pmsm_common.drive import DRIVE  # noqa: E402
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from pmsm_identification import lti  # noqa: E402

NUM, DEN = DRIVE.model_rad()      # Table 1 [rad/s per V]
QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
TUNE = {'model.num': NUM, 'model.den': DEN, 'acs.ants': 10, 'acs.iterations': 8,
        'acs.seed': 0, 'scenarios.set': 'none', 'loop.horizon': 0.4,
        'verify.plant_node': ''}


class LockstepPlant(Node):
    """Publishes sample k, applies the command answering it (``delay`` samples late), then
    publishes k + 1: the drive ``num/den`` at rest at 0 V. A sample published while the
    controller does not answer (``answering()`` false: mode off) is held with the last
    command at once, as a drive on the wall clock runs on; one published while it answers
    waits for the answer, at most ``HOLD_S`` (as sim_plant's hold_timeout), so a loaded machine
    slows the run down without changing it."""

    HOLD_S = 5.0

    def __init__(self, context, num=NUM, den=DEN, delay=0, answering=lambda: True):
        super().__init__('plant', context=context)
        self.model = lti.discretize(num, den, DRIVE.ts)
        self.x = self.model.initial_state(1)
        self.queue = collections.deque([0.0] * delay)
        self.k = 0
        self.pub = self.create_publisher(JointState, 'speed', QoSProfile(depth=1000))
        self.create_subscription(Float64, 'voltage_command', self._on_cmd, QOS)
        self.lock = threading.Lock()
        self.answering = answering
        self.create_timer(0.002, self._kick)
        self.waiting = False
        self.sent = 0.0
        self.sent_answered = False     # whether the controller answered when it was sent
        self.u = 0.0

    def _publish(self):
        import time

        self.sent = time.monotonic()
        self.sent_answered = self.answering()
        msg = JointState()
        t = self.k * DRIVE.ts
        msg.header.stamp.sec = int(t)
        msg.header.stamp.nanosec = int(round((t - int(t)) * 1e9))
        msg.velocity = [float((self.x @ self.model.cd)[0])]
        self.waiting = True
        self.pub.publish(msg)

    def _kick(self):
        import time

        with self.lock:
            if not self.waiting and self.pub.get_subscription_count() > 0:
                self._publish()
            elif self.waiting and (not self.sent_answered
                                   or time.monotonic() - self.sent > self.HOLD_S):
                self._advance(self.u)

    def _advance(self, u):
        self.u = u
        self.queue.append(u)
        _, self.x = self.model.step(self.x, np.array([self.queue.popleft()]))
        self.k += 1
        self._publish()

    def _on_cmd(self, msg):
        with self.lock:
            if self.waiting:
                self._advance(float(np.clip(msg.data, DRIVE.u_min, DRIVE.u_max)))


@pytest.fixture
def graph(ros):
    """The real controller (mode off, slow configured gains), a lockstep plant, the tuner on
    its own multi-threaded executor."""
    from pmsm_controller.fstpid_controller_node import FstpidController

    made = []

    def make(delay=0, **params):
        ctrl = FstpidController(context=ros.context, parameter_overrides=[
            Parameter('mode', value='off'), Parameter('kp', value=0.006),
            Parameter('ki', value=1.0), Parameter('kd', value=1.8e-4),
            Parameter('lockstep', value=True),
            # this plant takes any command as the answer to its sample: no stale 0 V on a
            # loaded machine (sim_plant tells the controller's commands apart)
            Parameter('stale_timeout', value=5.0)])
        plant = LockstepPlant(ros.context, delay=delay,
                              answering=lambda: ctrl.get_parameter('mode').value != 'off')
        tuner = AcsTunerNode(context=ros.context, parameter_overrides=[
            Parameter(k, value=v) for k, v in {**TUNE, **params}.items()])
        # the loop's nodes on one thread, as they run (a loop executor: the controller
        # makes and destroys its tracking subscription in its parameter callback, which under
        # a multi-threaded executor races the wait set of the executor's other thread); the
        # tuner on a multi-threaded one of its own (its ~/tune waits on the controller)
        loop = SingleThreadedExecutor(context=ros.context)
        for n in (ctrl, plant):
            loop.add_node(n)
        ex = MultiThreadedExecutor(num_threads=4, context=ros.context)
        ex.add_node(tuner)
        for e, nodes in ((loop, (ctrl, plant)), (ex, (tuner,))):
            stop = threading.Event()

            def spin(e=e, stop=stop):
                while not stop.is_set() and ros.context.ok():
                    e.spin_once(timeout_sec=0.05)

            th = threading.Thread(target=spin, daemon=True)
            th.start()
            made.append((e, stop, th, nodes))
        return ctrl, plant, tuner

    yield make
    for ex, stop, th, nodes in made:
        stop.set()
        th.join(5.0)
        ex.shutdown(timeout_sec=1.0)
        for n in nodes:
            n.destroy_node()


def _tune(ros):
    me = ros.node('tester')
    cli = me.create_client(Trigger, '/acs_tuner/tune')
    res = ros.call(cli, Trigger.Request(), timeout=120.0)
    assert res is not None, 'no answer from ~/tune'
    return res.success, json.loads(res.message)


def test_gains_that_hold_on_the_drive_are_verified_and_stay(ros, graph, tmp_path,
                                                            monkeypatch):
    monkeypatch.setenv('ROS_HOME', str(tmp_path))
    ctrl, plant, _ = graph()
    ok, out = _tune(ros)
    ver = out['verification']
    assert ok and ver['verdict'] == 'verified', ver['reason']
    got = {k: ctrl.get_parameter(k).value for k in ('kp', 'ki', 'kd', 'setpoint_weight')}
    assert got == out['gains'] == out['applied_gains']
    assert ctrl.get_parameter('mode').value == 'off'        # the mode it had
    att = ver['attempts'][0]
    assert att['up']['passed'] and att['down']['passed']
    assert att['onsets'] == 'controller'      # from its reference_t, not estimated
    tr = att['trace']
    assert len(tr['y']) == len(tr['y_pred']) == len(tr['r']) > 100
    # the command answering the last sample may come after the run has ended
    assert len(tr['y']) - 1 <= len(tr['u']) <= len(tr['y'])
    assert ver['plan']['r1'] > ver['plan']['r0'] == pytest.approx(2 * DRIVE.speed_per_volt)
    rec = json.loads((tmp_path / 'pmsm' / 'last_tune.json').read_text())
    assert rec['gains'] == out['gains']


def test_a_drive_the_model_does_not_describe_keeps_the_previous_gains(ros, graph, tmp_path,
                                                                      monkeypatch):
    """The drive has 12 ms of delay the model lacks: the tuned gains diverge on it; with no
    back-off allowed the previous gains come back and the answer says why."""
    monkeypatch.setenv('ROS_HOME', str(tmp_path))
    ctrl, plant, _ = graph(delay=12, **{'verify.backoff': [0.0]})
    ok, out = _tune(ros)
    ver = out['verification']
    assert not ok and not out['applied']
    assert ver['verdict'] == 'rolled_back', ver['reason']
    assert 'previous gains are back' in out['reason']
    assert any(w in out['reason'] for w in ('diverging', 'outside the band', 'oscillation',
                                            'limit cycle', 'saturating',
                                            'not settled at r0'))
    got = {k: ctrl.get_parameter(k).value for k in ('kp', 'ki', 'kd')}
    assert got == {'kp': 0.006, 'ki': 1.0, 'kd': 1.8e-4}
    assert ctrl.get_parameter('mode').value == 'off'
    assert not (tmp_path / 'pmsm' / 'last_tune.json').exists()


def test_a_step_reader_behind_the_lockstep_loop_still_judges_the_step_it_made(
        ros, graph, tmp_path, monkeypatch):
    """The tuner's step reader stalls for 0.1 s just before it publishes the step (a pause of
    its process): a lockstep loop does not wait for it, so the step takes effect many samples
    after the plan's, where judged at the plan's samples gains that hold would fail. The run
    counts each step from the first sample received after it was published: verified, and
    the answer says how late."""
    import time

    from pmsm_acs_tuner import ros_step_runner

    on_time = ros_step_runner.StepRunner._on_speed

    def stalled(self, msg, info):
        rec, plan = self._rec, self._plan
        if rec is not None and plan is not None and rec.samples == plan.settle_samples - 1:
            time.sleep(0.1)
        on_time(self, msg, info)

    monkeypatch.setattr(ros_step_runner.StepRunner, '_on_speed', stalled)
    monkeypatch.setenv('ROS_HOME', str(tmp_path))
    graph()
    ok, out = _tune(ros)
    ver = out['verification']
    assert ok and ver['verdict'] == 'verified', ver['reason']
    att = ver['attempts'][0]
    assert att['up']['shift_samples'] > 2, att['up']   # the step came late, judged there
    assert att['onsets'] == 'controller'
