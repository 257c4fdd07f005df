"""Minimal in-test stand-ins: a lockstep plant (Table 1 model through pmsm_identification.lti),
a controller with a ``mode`` parameter and a tuner with the ``model.*`` parameters."""

from __future__ import annotations

import collections

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from pmsm_identification import lti, synthetic

QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                 reliability=ReliabilityPolicy.RELIABLE)


class FakePlant(Node):
    """Lockstep plant: publishes sample k, applies the command answering it, publishes k+1.

    If no answer comes within ``hold`` [s] it applies the last command and goes on. Counts
    commands per sample (``extra`` counts second answers to one sample). ``delay`` [samples]:
    the command answering sample k acts from sample k + delay on (an I/O delay). ``effort``:
    a function of the command in force giving the torque [N m] the samples carry (None: no
    effort, as the LTI sim_plant).
    """

    def __init__(self, num=None, den=None, ts=1e-3, noise=0.0, hold=1.0, seed=0, delay=0,
                 effort=None, **kw):
        super().__init__('fake_plant', **kw)
        self.effort = effort
        self.queue = collections.deque([0.0] * delay)
        if num is None:
            num, den = synthetic.table1_tf()
        self.model = lti.discretize(num, den, ts)
        self.ts = ts
        self.noise = noise
        self.rng = np.random.default_rng(seed)
        self.x = self.model.initial_state(1)
        self.k = 0
        self.u = 0.0
        self.answered = True
        self.extra = 0
        self.commands: list[float] = []
        self.speeds: list[float] = []
        self.hold = hold
        self.pub = self.create_publisher(JointState, 'speed', QOS)
        self.create_subscription(Float64, 'voltage_command', self._on_cmd, QOS)
        self._last = None
        self.create_timer(0.02, self._poll)

    def _publish(self):
        y = float((self.x @ self.model.cd)[0]) + self.noise * self.rng.standard_normal()
        msg = JointState()
        msg.name = ['motor']
        t = self.k * self.ts
        msg.header.stamp.sec = int(t)
        msg.header.stamp.nanosec = int(round((t - int(t)) * 1e9))
        msg.velocity = [y]
        if self.effort is not None:
            msg.effort = [float(self.effort(self.u))]
        self.speeds.append(y)
        self.answered = False
        self._last = self.get_clock().now()
        self.pub.publish(msg)

    def _advance(self):
        _, self.x = self.model.step(self.x, np.array([self.u]))
        self.k += 1
        self._publish()

    def _on_cmd(self, msg):
        self.commands.append(msg.data)
        if self.answered:
            self.extra += 1
            return
        self.answered = True
        self.queue.append(float(msg.data))
        self.u = self.queue.popleft()
        self._advance()

    def _poll(self):
        if self._last is None:
            if self.pub.get_subscription_count() > 0:
                self._publish()
            return
        if not self.answered and (self.get_clock().now() - self._last).nanoseconds > \
                self.hold * 1e9:
            self.answered = True
            self._advance()


class FakeController(Node):
    def __init__(self, **kw):
        super().__init__('fstpid_controller', **kw)
        self.modes: list[str] = []
        self.add_on_set_parameters_callback(self._on_set)
        self.declare_parameter('mode', 'pid')

    def _on_set(self, params):
        for p in params:
            if p.name == 'mode':
                self.modes.append(p.value)
        return SetParametersResult(successful=True)


class FakeTuner(Node):
    """The tuner's model parameters: the model, its delay and period, the measurement."""

    def __init__(self, **kw):
        super().__init__('acs_tuner', **kw)
        self.declare_parameter('model.num', [1.0])
        self.declare_parameter('model.den', [1.0, 1.0])
        self.declare_parameter('model.delay', -1.0)
        self.declare_parameter('model.ts', 0.0)
        for k in ('model.frf.w', 'model.frf.re', 'model.frf.im', 'model.frf.coherence',
                  'model.band', 'model.error_bound'):
            self.declare_parameter(k, [0.0])
