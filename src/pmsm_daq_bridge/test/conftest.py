"""Fixtures of the in-process node tests of pmsm_daq_bridge: a probe node on the plant topics."""

from __future__ import annotations

import pytest
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


class Probe:
    """Subscribes to a plant node's outputs and publishes its inputs.

    ``answer``: a function ``(JointState) -> float | None``; when set, every speed sample is
    answered at once with that voltage (the lockstep contract).
    """

    def __init__(self, ros, plant: str, ns: str = '/pmsm', answer=None) -> None:
        self.node = ros.node('probe', namespace=ns)
        self.samples: list[JointState] = []
        self.applied: list[float] = []
        self.loads: list[float] = []
        self.clock: list[int] = []
        self.answer = answer
        n = self.node
        self.pub_cmd = n.create_publisher(Float64, 'voltage_command', QOS)
        self.pub_load = n.create_publisher(Float64, 'load_torque', QOS)
        n.create_subscription(JointState, 'speed', self._on_speed, QOS)
        n.create_subscription(Float64, f'{plant}/applied_voltage',
                              lambda m: self.applied.append(m.data), QOS)
        n.create_subscription(Float64, f'{plant}/applied_load',
                              lambda m: self.loads.append(m.data), QOS)
        n.create_subscription(Clock, '/clock', lambda m: self.clock.append(
            m.clock.sec * 1_000_000_000 + m.clock.nanosec), QOS)
        self.params = AsyncParameterClient(n, f'{ns}/{plant}')

    def _on_speed(self, m: JointState) -> None:
        self.samples.append(m)
        if self.answer is not None:
            u = self.answer(m)
            if u is not None:
                self.command(u)

    def command(self, u: float) -> None:
        self.pub_cmd.publish(Float64(data=float(u)))

    @staticmethod
    def stamp_ns(m: JointState) -> int:
        return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec

    def set_params(self, ros, **values):
        """Set parameters through the node's parameter service; returns the results."""
        assert self.params.wait_for_services(timeout_sec=5.0)
        fut = self.params.set_parameters([Parameter(k, value=v) for k, v in values.items()])
        assert ros.spin_until(fut.done, 5.0)
        return fut.result().results


@pytest.fixture
def probe_factory(ros):
    """``probe_factory(plant_name, answer=None)`` -> a :class:`Probe` on the harness."""
    return lambda plant, **kw: Probe(ros, plant, **kw)
