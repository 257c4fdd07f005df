"""Safety limits: ``u_min``, ``u_max`` and ``max_speed`` are read-only at runtime, and no topic,
parameter or service call makes the plant apply a command outside ``[u_min, u_max]``.

The plant (wall clock) and the controller run in-process on a private context; a probe node
reads ``sim_plant/applied_voltage`` (the voltage the plant really applies over each period,
after its clamp and watchdog) and ``speed``, and attacks every input the graph offers.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

sys.path.insert(0, str(Path(__file__).parent))
from stress_kit import (  # noqa: E402
    MAX_SPEED,
    QOS,
    U_MAX,
    U_MIN,
    ParamClient,
    attach_probe,
    speed_msg,
)

LIMITS = {'sim_plant': ('u_min', 'u_max', 'max_speed'), 'fstpid_controller': ('u_min', 'u_max')}
HOSTILE = [math.nan, math.inf, -math.inf, 1e308, -1e308, 5.0 + 1e-9, -1e-9, 1e6, -1e6, 5e-324,
           -0.0, 2.5]


@pytest.fixture
def loop(ros):
    from pmsm_controller.fstpid_controller_node import FstpidController
    from pmsm_daq_bridge.sim_plant_node import SimPlantNode

    plant = ros.add(SimPlantNode(
        context=ros.context, namespace='/pmsm',
        parameter_overrides=[Parameter('rate_hz', value=200.0),
                             Parameter('command_timeout', value=0.1)]))
    ctl = ros.add(FstpidController(
        context=ros.context, namespace='/pmsm',
        parameter_overrides=[Parameter('kp', value=50.0), Parameter('ki', value=100.0),
                             Parameter('rate_hz', value=200.0)]))
    probe = ros.node('probe')
    watch = attach_probe(probe)
    assert ros.spin_until(lambda: len(watch.applied) > 20 and len(watch.commands) > 20, 10.0)
    yield plant, ctl, probe, watch
    plant.stop()


def _spin(ros, seconds: float) -> None:
    ros.spin_for(seconds)


def test_limits_are_read_only_through_every_parameter_service(ros, loop):
    plant, ctl, probe, watch = loop
    for node, names in LIMITS.items():
        pc = ParamClient(probe, f'/pmsm/{node}', ros.spin_until)
        before = pc.get(list(names))
        for name in names:
            for v in (-100.0, 100.0, 0.0, 2.5, math.nan, -math.inf, 7, 'x', True):
                res = pc.set({name: v})[0]
                assert not res.successful and res.reason, (node, name, v)
                res = pc.set_atomically({name: v, 'kp' if node != 'sim_plant' else 'noise_std':
                                         0.0})
                assert not res.successful and res.reason, (node, name, v)
        # ...and in-process, through the node's own rclpy API
        res = (plant if node == 'sim_plant' else ctl).set_parameters_atomically(
            [Parameter(names[0], value=-5.0)])
        assert not res.successful and 'read-only' in res.reason, res
        assert pc.get(list(names)) == before
    assert plant.guard.u_min == U_MIN and plant.guard.u_max == U_MAX
    assert plant.plant.max_speed == pytest.approx(MAX_SPEED)
    assert not watch.applied_outside()


def test_no_topic_makes_the_plant_leave_its_limits(ros, loop):
    from sensor_msgs.msg import JointState

    plant, ctl, probe, watch = loop
    pub_cmd = probe.create_publisher(Float64, '/pmsm/voltage_command', QOS)
    pub_ref = probe.create_publisher(Float64, '/pmsm/speed_reference', QOS)
    pub_load = probe.create_publisher(Float64, '/pmsm/load_torque', QOS)
    pub_speed = probe.create_publisher(JointState, '/pmsm/speed', QOS)
    assert ros.spin_until(lambda: pub_ref.get_subscription_count() > 0
                          and pub_load.get_subscription_count() > 0
                          and pub_cmd.get_subscription_count() > 0, 5.0)
    n0 = len(watch.applied)
    # A: a foreign command stream competing with the controller, at every extreme
    for v in HOSTILE:
        for _ in range(5):
            pub_cmd.publish(Float64(data=v))
        _spin(ros, 0.03)
    assert plant.guard.counters.rejected > 0 and plant.guard.counters.clamped > 0
    # B: references, loads and forged speed samples at every extreme (the controller answers
    # each forged sample too): every command the controller publishes stays in its limits
    _spin(ros, 0.1)
    c0 = len(watch.commands)
    for v in HOSTILE:
        for _ in range(3):
            pub_speed.publish(speed_msg(v, abs(v) if math.isfinite(v) else 0.0))
        pub_ref.publish(Float64(data=v))
        pub_load.publish(Float64(data=v))
        _spin(ros, 0.05)
    for ref in (1e9, -1e9, 0.0, 3000.0):     # saturate the law both ways
        pub_ref.publish(Float64(data=ref))
        _spin(ros, 0.3)
    assert ros.spin_until(lambda: len(watch.commands) - c0 > 100, 20.0), \
        'the controller stopped answering'
    assert not watch.commands_outside(start=c0), watch.commands_outside(start=c0)[:5]
    # C: loads that drive the speed to both ADC rails: the reported speed stays clamped
    s0 = len(watch.speeds)
    for load in (1e3, -1e3):                 # the largest loads the plant accepts [N m]
        s1 = len(watch.speeds)
        pub_load.publish(Float64(data=load))
        _spin(ros, 0.5)
        # at least 60 samples under each load, however long a loaded machine takes for them
        # (this process's one executor also runs the plant's and the controller's callbacks;
        # behind them the probe took 64 samples in the 1 s of a loaded run)
        assert ros.spin_until(lambda s1=s1: len(watch.speeds) - s1 >= 60, 20.0), \
            'the plant stopped publishing speed'
    speeds = [v for _, _, v in watch.speeds[s0:]]
    assert len(speeds) > 100 and all(math.isfinite(v) for v in speeds)
    assert max(abs(v) for v in speeds) <= MAX_SPEED * (1 + 1e-9), max(abs(v) for v in speeds)
    assert max(abs(v) for v in speeds) > 0.9 * MAX_SPEED   # the rail was really reached
    assert ros.spin_until(lambda: len(watch.applied) - n0 > 250, 20.0), \
        'the plant stopped publishing'
    assert not watch.applied_outside(), watch.applied_outside()[:5]


def test_services_and_other_parameters_keep_the_limits(ros, loop):
    plant, ctl, probe, watch = loop
    pubs = ParamClient(probe, '/pmsm/sim_plant', ros.spin_until)
    pctl = ParamClient(probe, '/pmsm/fstpid_controller', ros.spin_until)
    resets = [probe.create_client(Trigger, '/pmsm/sim_plant/reset'),
              probe.create_client(Trigger, '/pmsm/fstpid_controller/reset')]
    pub_ref = probe.create_publisher(Float64, '/pmsm/speed_reference', QOS)
    assert ros.spin_until(lambda: pub_ref.get_subscription_count() > 0, 5.0)
    pub_ref.publish(Float64(data=200.0))
    for values in ({'noise_std': 1.0}, {'load_gain': 100.0}, {'command_timeout': 60.0},
                   {'noise_std': 1e9}, {'load_gain': -1e9}, {'command_timeout': 0.0}):
        res = pubs.set(values)[0]
        assert res.successful or res.reason
    for values in ({'kp': 1e4, 'ki': 1e4, 'kd': 1e4}, {'mode': 'fstpid'},
                   {'anti_windup': 'none'}, {'kp': -1.0}, {'kp': math.inf},
                   {'tracking_tau': 1e-6}, {'d_filter_tau': 0.0}, {'mode': 'pid'}):
        res = pctl.set_atomically(values)
        assert res.successful or res.reason, values
        for cli in resets:
            ros.call(cli, Trigger.Request(), 5.0)
        _spin(ros, 0.15)
    pubs.set({'noise_std': 0.0})
    _spin(ros, 0.3)
    assert not watch.applied_outside(), watch.applied_outside()[:5]
    assert not watch.commands_outside(), watch.commands_outside()[:5]
    assert pubs.get(['u_min', 'u_max', 'max_speed']) == {
        'u_min': U_MIN, 'u_max': U_MAX, 'max_speed': pytest.approx(MAX_SPEED)}
