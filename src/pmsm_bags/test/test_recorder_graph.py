"""The recorder as a real process: complete bags on SIGINT/SIGTERM, recovery after SIGKILL,
a clear error on an unwritable path while the rest of the graph keeps running."""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from bagkit import TS, read_back  # noqa: E402

pytestmark = pytest.mark.graph


def _graph(ros):
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    ctl = ros.node('fstpid_controller', namespace='/pmsm')
    ctl.declare_parameter('kp', 0.5)
    ctl.declare_parameter('ki', 2.0)
    q = QoSProfile(depth=1000)
    pubs = {'u': ctl.create_publisher(Float64, '/pmsm/voltage_command', q),
            'y': ctl.create_publisher(JointState, '/pmsm/speed', q)}
    return ctl, pubs, Float64, JointState


# the recorder's parameters live with every node's in pmsm_bringup's config/
CONFIG = Path(__file__).resolve().parents[2] / 'pmsm_bringup' / 'config' / 'recorder.yaml'


def _start(procs, bag: Path, *extra: str):
    return procs.start(['recorder', '--ros-args', '-r', '__ns:=/pmsm', '--params-file',
                        str(CONFIG), '-p', f'output:={bag}', *extra], name='recorder')


def _publish(ros, pubs, Float64, JointState, n: int, period: float = 0.001) -> float:
    t_next = time.monotonic()
    for i in range(n):
        pubs['u'].publish(Float64(data=float(i)))
        pubs['y'].publish(JointState(name=['motor'], velocity=[float(i)]))
        t_next += period
        ros.executor.spin_once(timeout_sec=max(0.0, t_next - time.monotonic()))
    return time.time()


def _ready(ros, rec, pubs) -> None:
    # the controller's parameter services answer on this executor: spin while waiting
    assert ros.spin_until(lambda: 'parameters of /pmsm/fstpid_controller' in rec.output(), 20), \
        rec.output()
    assert ros.spin_until(lambda: all(p.get_subscription_count() >= 1
                                      for p in pubs.values()), 10), rec.output()


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_signal_gives_complete_indexed_bag(ros, procs, tmp_path, sig):
    from rclpy.parameter import Parameter

    ctl, pubs, Float64, JointState = _graph(ros)
    bag = tmp_path / 'run'
    rec = _start(procs, bag, '-p', 'flush_interval:=0.2')
    _ready(ros, rec, pubs)
    _publish(ros, pubs, Float64, JointState, 800)
    ctl.set_parameters([Parameter('kp', value=0.75)])
    ros.spin_for(0.3)
    rec.signal(sig)
    assert rec.popen.wait(20) == 0, rec.output()
    counts = read_back(bag)
    assert counts['/pmsm/voltage_command'] == 800
    assert counts['/pmsm/speed'] == 800
    for topic in ('/pmsm/load_torque', '/pmsm/speed_reference', '/clock'):
        assert counts[topic] == 0          # configured, never published: listed empty
    from pmsm_bags.recorded_run import load_run

    run = load_run(str(bag))
    assert run.params[0][1]['kp'] == 0.5 and run.params[0][1]['ki'] == 2.0
    assert any(p.get('kp') == 0.75 for _, p in run.params[1:])
    assert 'bag closed' in rec.output()


def test_a_stop_right_after_the_last_message_keeps_what_was_in_flight(ros, procs, tmp_path):
    """SIGINT the moment the last message is published (no wait on this side, as the
    experiment runner stops its recorder): the recorder takes what is still in flight until
    none came for drain_quiet, so every message is in the bag."""
    ctl, pubs, Float64, JointState = _graph(ros)
    bag = tmp_path / 'at_once'
    rec = _start(procs, bag)
    _ready(ros, rec, pubs)
    # (fewer than the writers' history of 1000: none is overwritten before it is taken)
    _publish(ros, pubs, Float64, JointState, 800, period=0.0)
    rec.signal(signal.SIGINT)
    while rec.popen.poll() is None:     # this side keeps answering the writers' heartbeats
        ros.executor.spin_once(timeout_sec=0.05)
    assert rec.popen.returncode == 0, rec.output()
    counts = read_back(bag)
    assert counts['/pmsm/voltage_command'] == 800, rec.output()
    assert counts['/pmsm/speed'] == 800, rec.output()


def test_the_drain_ends_at_drain_max_while_the_loop_runs(ros, procs, tmp_path):
    """A loop still publishing is never quiet: the recorder stops taking messages after
    drain_max and closes a complete bag while the publisher goes on."""
    ctl, pubs, Float64, JointState = _graph(ros)
    bag = tmp_path / 'running'
    rec = _start(procs, bag, '-p', 'drain_max:=0.3')
    _ready(ros, rec, pubs)
    _publish(ros, pubs, Float64, JointState, 200)
    rec.signal(signal.SIGINT)
    sent = 0
    while rec.popen.poll() is None and sent < 30000:     # at 1 kHz: up to 30 s
        _publish(ros, pubs, Float64, JointState, 10)
        sent += 10
    assert rec.popen.poll() == 0, rec.output()
    assert sent < 30000
    counts = read_back(bag)
    assert 200 <= counts['/pmsm/speed'] < 200 + sent, (counts, sent)
    assert 'bag closed' in rec.output()


def test_the_live_views_twins_are_not_recorded(ros, procs, tmp_path):
    """record_all_pmsm records every other /pmsm topic, but not a loop topic's decimated twin
    for the live view (a reader there would also make the loop publish it)."""
    from pmsm_common.ros_view_tap import tapped

    ctl, pubs, Float64, JointState = _graph(ros)
    pubs['u'] = tapped(ctl, pubs['u'], Float64, 'voltage_command', 1000.0, 100.0)
    other = ctl.create_publisher(Float64, '/pmsm/some_signal', 10)
    bag = tmp_path / 'twins'
    rec = _start(procs, bag)
    _ready(ros, rec, pubs)
    assert ros.spin_until(lambda: other.get_subscription_count() == 1, 10.0), rec.output()
    _publish(ros, pubs, Float64, JointState, 100)
    other.publish(Float64(data=1.0))
    ros.spin_for(0.3)
    assert pubs['u'].tap.pub.get_subscription_count() == 0
    rec.signal(signal.SIGINT)
    assert rec.popen.wait(20) == 0, rec.output()
    counts = read_back(bag)
    assert counts['/pmsm/voltage_command'] == 100 and counts['/pmsm/some_signal'] == 1
    assert '/pmsm/voltage_command/view' not in counts


def test_sigkill_then_bag_recover(ros, procs, tmp_path):
    ctl, pubs, Float64, JointState = _graph(ros)
    bag = tmp_path / 'killed'
    rec = _start(procs, bag, '-p', 'flush_interval:=0.5')
    _ready(ros, rec, pubs)
    t_kill = _publish(ros, pubs, Float64, JointState, 2500)
    rec.signal(signal.SIGKILL)
    rec.popen.wait(10)
    from pmsm_bags.bag import BagError, recover
    from pmsm_bags.recorded_run import load_run

    with pytest.raises(BagError, match='bag-recover'):
        load_run(str(bag))
    assert recover(bag).messages > 0
    counts = read_back(bag)
    assert counts['/pmsm/load_torque'] == 0
    from rosbags.highlevel import AnyReader

    with AnyReader([bag], default_typestore=TS) as r:
        conns = [c for c in r.connections if c.topic == '/pmsm/voltage_command']
        last = max(t for _c, t, _raw in r.messages(connections=conns))
    # at most about one second lost (flush every 0.5 s)
    assert t_kill - last * 1e-9 < 1.0, (t_kill, last * 1e-9)
    assert counts['/pmsm/voltage_command'] >= 2500 - 1000


def test_unwritable_path_exits_1_graph_unaffected(ros, procs, tmp_path):
    (tmp_path / 'file').write_text('not a directory')
    ctl, pubs, Float64, JointState = _graph(ros)
    got = []
    listener = ros.node('listener', namespace='/pmsm')
    listener.create_subscription(Float64, '/pmsm/voltage_command', got.append, 10)
    rec = _start(procs, tmp_path / 'file' / 'bag')
    assert ros.spin_until(lambda: rec.popen.poll() is not None, 20), rec.output()
    assert rec.popen.returncode == 1
    assert 'cannot write bag' in rec.output() and 'Traceback' not in rec.output()
    assert ros.spin_until(lambda: pubs['u'].get_subscription_count() >= 1, 5)
    pubs['u'].publish(Float64(data=1.0))
    assert ros.spin_until(lambda: len(got) == 1, 5)


def test_plant_status_is_recorded_latched_and_periodic(ros, procs, tmp_path):
    from diagnostic_msgs.msg import DiagnosticStatus
    from pmsm_bags.bag import BagReader, decode
    from pmsm_daq_bridge.ros_status import STATUS_QOS

    plant = procs.start(['sim_plant', '--ros-args', '-r', '__ns:=/pmsm', '-p', 'clock:=wall',
                         '-p', 'rate_hz:=100.0', '-p', 'status_period:=0.2'], name='sim_plant')
    assert plant.wait_for('sim_plant: clock=wall', 30), plant.output()
    seen: list[DiagnosticStatus] = []
    ros.node('status_probe').create_subscription(DiagnosticStatus, '/pmsm/sim_plant/status',
                                                 seen.append, STATUS_QOS)
    assert ros.spin_until(lambda: len(seen) >= 1, 20), plant.output()
    bag = tmp_path / 'status'
    rec = _start(procs, bag, '-p', 'flush_interval:=0.2')
    assert rec.wait_for(r'1 publisher\(s\) on /pmsm/sim_plant/status', 30), rec.output()
    # the nodes' health on /diagnostics is a default topic too (1 Hz; the plant's and the
    # recorder's own)
    assert rec.wait_for(r'2 publisher\(s\) on /diagnostics', 30), rec.output()
    n = len(seen)
    assert ros.spin_until(lambda: len(seen) >= n + 8, 20)     # periodic reports go on (1.6 s)
    rec.signal(signal.SIGINT)
    assert rec.popen.wait(20) == 0, rec.output()
    with BagReader(bag) as r:
        assert r.topics['/pmsm/sim_plant/status'].type == 'diagnostic_msgs/msg/DiagnosticStatus'
        msgs = [decode(r.topics[m.topic].type, m.data)
                for m in r.messages(['/pmsm/sim_plant/status'])]
        assert r.topics['/diagnostics'].type == 'diagnostic_msgs/msg/DiagnosticArray'
        health = [decode('diagnostic_msgs/msg/DiagnosticArray', m.data)
                  for m in r.messages(['/diagnostics'])]
    assert len(msgs) >= 2, len(msgs)
    values = {kv.key: kv.value for kv in msgs[-1].values}
    assert msgs[-1].name == '/pmsm/sim_plant' and msgs[-1].message == 'running'
    assert int(values['periods']) > 0 and float(values['period_s']) == 0.01
    assert {'on_time', 'late', 'overruns', 'skipped', 'missed'} <= set(values)
    names = {st.name for a in health for st in a.status}
    assert '/pmsm/sim_plant' in names, names


def test_rt_policy_on_every_thread_of_the_recorder(procs, tmp_path):
    # the receive time is the bag's log time: with rt.policy every thread that carries a
    # message in (the middleware's, the executor's) and the writer take it. Root here may set
    # SCHED_FIFO; where it may not, the refusal is the test's subject.
    import os

    from pmsm_common.realtime import thread_name

    rec = _start(procs, tmp_path / 'bag', '-p', 'rt.policy:=fifo', '-p', 'rt.priority:=4')
    assert rec.wait_for(r'rt.threads process|refused', 30), rec.output()
    if 'refused' in rec.output():
        assert 'SCHED_OTHER' in rec.output() and 'Traceback' not in rec.output()
        pytest.skip('SCHED_FIFO refused here: ' + rec.output()[-300:])
    assert 'recorder: asked fifo/4' in rec.output(), rec.output()
    tids = [int(t) for t in os.listdir(f'/proc/{rec.popen.pid}/task')]
    fifo = [t for t in tids if os.sched_getscheduler(t) == os.SCHED_FIFO]
    # all but Fast DDS's asynchronous writer (it busy-retries a lock: pmsm_common.realtime)
    asyn = [t for t in tids if thread_name(t, rec.popen.pid).startswith('dds.asyn')]
    assert len(asyn) == 1 and 'left as they were: dds.asyn' in rec.output(), rec.output()
    assert len(tids) > 3 and fifo == [t for t in tids if t not in asyn], (tids, fifo)
    assert rec.stop() == 0, rec.output()


def test_bad_rt_settings_refused_at_start(procs, tmp_path):
    rec = _start(procs, tmp_path / 'bag', '-p', 'rt.policy:=other', '-p', 'rt.priority:=5')
    assert rec.popen.wait(30) == 2, rec.output()
    assert 'rt.priority 5: must be 0 with rt.policy other' in rec.output(), rec.output()
    assert 'Traceback' not in rec.output()
    assert not (tmp_path / 'bag').exists()
