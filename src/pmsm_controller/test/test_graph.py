"""The fstpid_controller executable as a real process: start-up refusals and a live loop."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml
from pmsm_controller.fstpid_controller_node import PARAMS

pytestmark = pytest.mark.graph
CONFIG = Path(__file__).resolve().parents[2] / 'pmsm_bringup' / 'config' / 'fstpid_controller.yaml'


# drive values: the drive profile's, never in a parameter file (test/test_config_defaults.py)
FROM_PROFILE = ('rate_hz', 'u_min', 'u_max', 'i_min', 'i_max')


def test_config_file_matches_the_declared_parameters():
    tree = yaml.safe_load(CONFIG.read_text())['/**/fstpid_controller']['ros__parameters']
    doc = {}
    for k, v in tree.items():          # nested groups (rt:) as their dotted names
        doc.update({f'{k}.{kk}': vv for kk, vv in v.items()} if isinstance(v, dict) else {k: v})
    defaults = PARAMS.defaults()
    assert list(doc) == [k for k in defaults if k not in FROM_PROFILE]
    for k, v in doc.items():
        PARAMS[k].validate(v)
        if k == 'plants':       # the graph names its plants; a bare node checks none
            assert v != defaults[k]
            continue
        assert v == pytest.approx(defaults[k]), k


def test_bad_rules_file_exits_2_with_one_clear_line(procs, tmp_path):
    bad = tmp_path / 'rules.yaml'
    bad.write_text(yaml.safe_dump({'universe': {'kp1': [0, 2], 'ki1': [0, 2], 'kd1': [3, 1]},
                                   'rules': {}}))
    p = procs.start(['fstpid_controller', '--ros-args', '-p', f'rules_file:={bad}'])
    assert p.popen.wait(60) == 2
    out = p.output()
    assert 'Traceback' not in out
    assert re.search(r'universe\.kd1: bad universe', out), out


def test_limit_outside_the_dac_range_exits_2(procs):
    p = procs.start(['fstpid_controller', '--ros-args', '-p', 'u_max:=7.5'])
    assert p.popen.wait(60) == 2
    assert 'Traceback' not in p.output() and 'u_max' in p.output()


def test_unknown_executor_exits_2(procs):
    p = procs.start(['fstpid_controller', '--ros-args', '-p', 'executor:=turbo'])
    assert p.popen.wait(60) == 2
    out = p.output()
    assert 'Traceback' not in out and "executor: unknown 'turbo'" in out, out


def test_process_answers_samples_and_stops_on_sigint(procs, ros):
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                     reliability=ReliabilityPolicy.RELIABLE)
    p = procs.start(['fstpid_controller', '--ros-args', '-r', '__ns:=/gt', '-p', 'kp:=0.1',
                     '-p', 'ki:=0.0'])
    assert p.wait_for('fstpid_controller ready', 60), p.output()
    h = ros.node('feeder', namespace='/gt')
    cmds = []
    h.create_subscription(Float64, 'voltage_command', lambda m: cmds.append(m.data), qos)
    pub = h.create_publisher(JointState, 'speed', qos)
    ref = h.create_publisher(Float64, 'speed_reference', qos)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0
                          and h.count_publishers('voltage_command') > 0, 20)
    ref.publish(Float64(data=10.0))
    ros.spin_for(0.2)
    for k in range(5):
        msg = JointState(name=['motor'], velocity=[4.0])
        msg.header.stamp.nanosec = k * 1_000_000
        pub.publish(msg)
        assert ros.spin_until(lambda n=k: len(cmds) > n, 5)
    assert cmds == pytest.approx([0.6] * 5)
    assert p.stop() == 0


@pytest.mark.parametrize('sig', ['SIGINT', 'SIGTERM'])
def test_stop_signal_while_samples_flow_is_clean(procs, ros, sig):
    """A stop signal in the middle of a running loop: exit 0, no traceback, no FATAL."""
    import signal

    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                     reliability=ReliabilityPolicy.RELIABLE)
    p = procs.start(['fstpid_controller', '--ros-args', '-r', '__ns:=/gs', '-p', 'kp:=0.1'])
    assert p.wait_for('fstpid_controller ready', 60), p.output()
    h = ros.node('feeder', namespace='/gs')
    cmds = []
    h.create_subscription(Float64, 'voltage_command', lambda m: cmds.append(m.data), qos)
    pub = h.create_publisher(JointState, 'speed', qos)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0
                          and h.count_publishers('voltage_command') > 0, 20)
    for k in range(400):
        msg = JointState(name=['motor'], velocity=[1.0])
        msg.header.stamp.nanosec = k * 1_000_000
        pub.publish(msg)
        if k == 200:
            assert cmds, p.output()
            p.signal(getattr(signal, sig))
        ros.spin_for(0.001)
    assert p.popen.wait(20) == 0, p.output()
    out = p.output()
    assert 'Traceback' not in out and 'FATAL' not in out, out[-2000:]


@pytest.mark.parametrize('threads', ['process', 'watchdog'])
def test_rt_threads_take_the_policy(procs, threads):
    # rt.threads process: every thread of the controller (the middleware's receive threads and
    # the executor carry the samples in) runs at the policy; watchdog: the watchdog's alone.
    # Root here may set SCHED_FIFO; where it may not, the refusal is the test's subject.
    import os

    from pmsm_common.realtime import thread_name

    p = procs.start(['fstpid_controller', '--ros-args', '-p', 'rt.policy:=fifo', '-p',
                     'rt.priority:=5', '-p', f'rt.threads:={threads}'])
    assert p.wait_for('fstpid_controller ready', 60), p.output()
    if 'refused' in p.output():
        pytest.skip('SCHED_FIFO refused here: ' + p.output()[-300:])
    pid = p.popen.pid
    tids = [int(t) for t in os.listdir(f'/proc/{pid}/task')]
    fifo = [t for t in tids if os.sched_getscheduler(t) == os.SCHED_FIFO]
    if threads == 'process':
        assert p.wait_for(r'rt.threads process: fifo/5', 10), p.output()
        # all but Fast DDS's asynchronous writer (it busy-retries a lock: realtime.py)
        asyn = [t for t in tids if thread_name(t, pid).startswith('dds.asyn')]
        assert len(asyn) == 1 and 'left as they were: dds.asyn' in p.output(), p.output()
        assert len(tids) > 3 and fifo == [t for t in tids if t not in asyn], (tids, fifo)
        assert os.sched_getscheduler(asyn[0]) == os.SCHED_OTHER
    else:
        assert p.wait_for(r'stale watchdog thread: asked fifo/5', 10), p.output()
        assert 'rt.threads process' not in p.output()
        assert len(fifo) == 1, (tids, fifo)
