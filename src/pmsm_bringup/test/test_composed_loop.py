"""The composed loop (plant and controller nodes in one process, one loop thread) in-process,
on a private context: lockstep equivalence with the separate nodes, and the graph config."""

from __future__ import annotations

import time

import numpy as np
import pytest
from pmsm_bringup.composed_loop_node import ComposedLoop
from pmsm_bringup.graph import graph_nodes, load_graph_config, ros_argv
from pmsm_bringup.graph.supervisor import NodeSpec
from pmsm_common.drive import DRIVE
from pmsm_common.ros_runtime import LOOP_QOS
from pmsm_controller.fstpid_controller_node import FstpidController
from pmsm_daq_bridge.sim_plant_node import SimPlantNode
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

N = 600                      # samples compared
# the probe keeps every sample (a composed lockstep loop runs several times faster than this
# test's executor takes messages)
KEEP = QoSProfile(depth=2 * N, reliability=ReliabilityPolicy.RELIABLE)
REF = 20.0                   # rad/s: a step from rest
# the same settings for both loops: lockstep, paused until the reference is in, stopping
# by itself at sample N, noise on (so the generator's draws are compared too)
PLANT = {'clock': 'lockstep', 'paused': True, 'pause_at': N * DRIVE.ts, 'noise_std': 1e-3,
         'seed': 7}
CONTROLLER = {'stale_timeout': 60.0, 'mode': 'fstpid'}


def _over(d: dict) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in d.items()]


class Trace:
    def __init__(self, node, ns: str) -> None:
        self.speed: list[tuple[int, float]] = []
        self.cmd: list[float] = []
        node.create_subscription(
            JointState, f'{ns}/speed',
            lambda m: self.speed.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
                                         m.velocity[0])), KEEP)
        node.create_subscription(Float64, f'{ns}/voltage_command',
                                 lambda m: self.cmd.append(m.data), KEEP)


def test_lockstep_composed_equals_separate(ros):
    probe = ros.node('probe')
    ref_a = probe.create_publisher(Float64, '/a/speed_reference', LOOP_QOS)
    ref_b = probe.create_publisher(Float64, '/b/speed_reference', LOOP_QOS)
    ta, tb = Trace(probe, '/a'), Trace(probe, '/b')
    # separate: two nodes talking over DDS, as in two processes
    plant_a = ros.add(SimPlantNode(context=ros.context, namespace='/a',
                                   parameter_overrides=_over(PLANT)))
    ctl_a = ros.add(FstpidController(context=ros.context, namespace='/a',
                                     parameter_overrides=_over(CONTROLLER)))
    # composed: the loop thread calls the controller directly
    loop = ComposedLoop(context=ros.context, namespace='/b', plant_overrides=_over(PLANT),
                        controller_overrides=_over(CONTROLLER))
    for n in loop.nodes:
        ros.add(n)
    loop.start()
    try:
        def reference_in() -> bool:
            if ctl_a.ctl.reference == REF and loop.controller.ctl.reference == REF:
                return True
            ref_a.publish(Float64(data=REF))
            ref_b.publish(Float64(data=REF))
            return False

        assert ros.spin_until(reference_in, 20.0)
        for p in (plant_a, loop.plant):
            p.set_parameters([Parameter('paused', value=False)])
        assert ros.spin_until(lambda: plant_a.paused and loop.plant.paused
                              and len(ta.speed) >= N and len(tb.speed) >= N, 60.0), \
            (len(ta.speed), len(tb.speed))
        ros.spin_for(0.2)
    finally:
        loop.plant.stop()
    a, b = np.array(ta.speed[:N]), np.array(tb.speed[:N])
    np.testing.assert_array_equal(a[:, 0], np.arange(N) * int(round(1e9 / DRIVE.rate_hz)))
    np.testing.assert_array_equal(b[:, 0], a[:, 0])
    np.testing.assert_array_equal(b[:, 1], a[:, 1])       # bit for bit
    assert a[-1, 1] == pytest.approx(REF, rel=0.2)         # it did move to the reference
    np.testing.assert_array_equal(np.array(tb.cmd[:N - 1]), np.array(ta.cmd[:N - 1]))
    assert loop.plant.hold_timeouts == 0 and plant_a.hold_timeouts == 0
    assert loop.plant.guard.counters.accepted + loop.plant.guard.counters.clamped >= N - 1


def test_graph_config_composes_plant_and_controller(tmp_path):
    cfg = load_graph_config()
    assert cfg.compose == 'none'
    plain = graph_nodes(cfg, tmp_path / 'a', clock='lockstep')
    nodes = graph_nodes(cfg, tmp_path / 'b', clock='lockstep', compose='loop')
    names = [n.name for n in nodes]
    assert 'sim_plant' not in names and 'fstpid_controller' not in names
    one = next(n for n in nodes if n.nodes)
    assert one.executable == 'pmsm_loop'
    assert one.members == (('sim_plant', 'plant'), ('fstpid_controller', 'controller'))
    # both nodes' files (each keyed by its node), lockstep overrides of both, common once
    by = {n.name: n for n in plain}
    files = [f.name for f in one.params_files]
    want = [f.name for f in by['sim_plant'].params_files] + [
        f.name for f in by['fstpid_controller'].params_files if f.name != 'common.yaml']
    assert files == want
    assert {'sim_plant.overrides.yaml', 'fstpid_controller.overrides.yaml'} <= set(files)
    argv = ros_argv(NodeSpec(name=one.name, command=('pmsm_loop',),
                             params_files=one.params_files, nodes=one.nodes))
    assert not any(a.startswith('__node:=') for a in argv)
    assert '__ns:=/pmsm' in argv
    # the other nodes are untouched
    assert [n for n in names if n != one.name] == [n.name for n in plain if n.name not in
                                                   ('sim_plant', 'fstpid_controller')]
    # on the drive: the bridge and the controller, pmsm_loop --plant daq_bridge
    hw = graph_nodes(cfg, tmp_path / 'c', hardware=True, compose='loop')
    one = next(n for n in hw if n.nodes)
    assert one.executable == 'pmsm_loop' and one.arguments == ('--plant', 'daq_bridge')
    assert one.members == (('daq_bridge', 'plant'), ('fstpid_controller', 'controller'))
    assert not {'daq_bridge', 'fstpid_controller', 'sim_plant'} & {n.name for n in hw}


def test_plant_argument():
    from pmsm_bringup.composed_loop_node import _plant_arg, main

    assert _plant_arg(['pmsm_loop', '--ros-args', '-r', '__ns:=/x']) == (
        'sim_plant', ['pmsm_loop', '--ros-args', '-r', '__ns:=/x'])
    assert _plant_arg(['pmsm_loop', '--plant', 'daq_bridge', '--ros-args', '-p', 'a:=1']) == (
        'daq_bridge', ['pmsm_loop', '--ros-args', '-p', 'a:=1'])
    assert _plant_arg(['pmsm_loop', '--plant=daq_bridge'])[0] == 'daq_bridge'
    # after --ros-args it is not ours
    assert _plant_arg(['pmsm_loop', '--ros-args', '--plant', 'x'])[0] == 'sim_plant'
    assert main(['pmsm_loop', '--plant', 'nope']) == 2


def test_composed_daq_bridge_answers_in_its_loop(ros):
    """The bridge (fake device) and the controller in one process: the controller's command
    for each sample reaches the device at the next period, without a DDS round trip; a
    foreign voltage_command is not applied while the controller commands; mode off hands
    the device back to the topic and its watchdog."""
    probe = ros.node('probe_hw')
    ref = probe.create_publisher(Float64, '/h/speed_reference', LOOP_QOS)
    cmd = probe.create_publisher(Float64, '/h/voltage_command', LOOP_QOS)
    loop = ComposedLoop(plant='daq_bridge', context=ros.context, namespace='/h',
                        plant_overrides=_over({'backend': 'fake', 'rate_hz': 200.0,
                                               'command_timeout': 0.2}),
                        controller_overrides=_over({'mode': 'pid', 'rate_hz': 200.0,
                                                    'kp': 0.02, 'ki': 0.5, 'kd': 0.0}))
    for n in loop.nodes:
        ros.add(n)
    bridge, ctl = loop.plant, loop.controller
    fake = bridge.backend
    loop.start()
    try:
        def reference_in() -> bool:
            if ctl.ctl.reference == REF:
                return True
            ref.publish(Float64(data=REF))
            return False

        assert ros.spin_until(reference_in, 20.0)
        assert ros.spin_until(lambda: ctl.ctl.samples >= 100, 20.0)
        # every write after the first period is the controller's last answer: the law ran in
        # the bridge's loop (the probe publishes nothing yet)
        assert bridge.guard.counters.accepted + bridge.guard.counters.clamped >= 99
        assert max(fake.writes) > 0.0
        # a foreign command is not applied while the controller commands
        for _ in range(20):
            cmd.publish(Float64(data=4.321))
            ros.spin_for(0.01)
        assert 4.321 not in fake.writes
        # mode off: the topic commands the device; silence -> the watchdog's 0 V
        assert ctl.set_parameters([Parameter('mode', value='off')])[0].successful
        assert ros.spin_until(lambda: (cmd.publish(Float64(data=1.25)) or 1.25 in fake.writes),
                              10.0)
        assert ros.spin_until(lambda: bridge.guard.stale and fake.writes[-1] == 0.0, 10.0)
        s = bridge.deadlines.stats(time.monotonic_ns())
        assert s.periods > 0 and s.on_time > 0
    finally:
        bridge.stop()           # the loop thread ends, 0 V written (the fixture ends the nodes)
    assert fake.writes[-1] == 0.0


def test_rt_settings_are_validated_at_start(ros):
    from pmsm_common.params import ParamError

    with pytest.raises(ParamError, match='1..99'):
        SimPlantNode(context=ros.context, namespace='/c',
                     parameter_overrides=_over({'rt.policy': 'fifo'}))
