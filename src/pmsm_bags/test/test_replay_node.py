"""The replay node in-process: recorded timing with a rate factor, topic selection, remapping,
/clock from the bag, loop; a bad bag is one error line and exit code 2."""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from bagkit import T0, write_run  # noqa: E402


def _replay(ros, **params):
    from pmsm_bags.replay_node import ReplayNode
    from rclpy.parameter import Parameter

    overrides = [Parameter(k, value=v) for k, v in params.items()]
    return ros.add(ReplayNode(context=ros.context, parameter_overrides=overrides))


def test_replay_rate_selection_remap_clock(ros, tmp_path):
    from rclpy.qos import QoSProfile
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    bag = write_run(tmp_path / 'run', n=300)
    sink = ros.node('sink')
    got = {'u': [], 'y': [], 'clock': [], 'ref': []}
    q = QoSProfile(depth=1000)
    sink.create_subscription(Float64, '/replayed/u', lambda m: got['u'].append(
        (time.monotonic(), m.data)), q)
    sink.create_subscription(JointState, '/pmsm/speed', lambda m: got['y'].append(m), q)
    sink.create_subscription(Float64, '/pmsm/speed_reference', got['ref'].append, q)
    sink.create_subscription(Clock, '/clock', lambda m: got['clock'].append(
        m.clock.sec * 10**9 + m.clock.nanosec), q)
    t_created = time.monotonic()
    node = _replay(ros, bag=str(bag), rate=2.0, loop=False, publish_clock=True,
                   topics=['/pmsm/voltage_command', '/pmsm/speed'],
                   remap=['/pmsm/voltage_command:=/replayed/u'], wait_for_subscribers=1)
    assert node.error is None
    assert ros.spin_until(lambda: node.done.is_set() and len(got['u']) == 300, 20), \
        (node.published, len(got['u']))
    # the other topics' last messages may still be on the way (their own writers): waited
    # for, not a fixed time (0.2 s lost /clock's last five on a loaded machine)
    clocks = {m.log_ns - node.messages[0].log_ns for m in node.messages}
    ros.spin_until(lambda: len(got['y']) >= 300 and set(got['clock']) >= clocks, 10)
    ros.spin_for(0.05)
    assert len(got['y']) == 300 and got['ref'] == []       # not selected
    from pmsm_bags.bag import decode

    recorded = [decode('std_msgs/msg/Float64', m.data).data for m in node.messages
                if m.topic == '/pmsm/voltage_command']
    assert [v for _, v in got['u']] == recorded
    # the recorded timing at twice the speed: the last message is never earlier than its
    # schedule (the pass starts after the node is created)
    span = (node.messages[-1].log_ns - node.messages[0].log_ns) * 1e-9 / 2.0
    assert got['u'][-1][0] - t_created >= span
    # /clock carries the bag time (log time from the first message)
    assert set(got['clock']) == clocks
    assert node.messages[0].log_ns >= T0


def test_replay_loops(ros, tmp_path):
    from std_msgs.msg import Float64

    bag = write_run(tmp_path / 'run', n=50)
    got = []
    ros.node('sink').create_subscription(Float64, '/pmsm/speed_reference', got.append, 100)
    node = _replay(ros, bag=str(bag), rate=10.0, loop=True, topics=['/pmsm/speed_reference'],
                   wait_for_subscribers=1)
    assert ros.spin_until(lambda: len(got) >= 3, 20)    # one message per pass
    node.stop()
    assert node.passes >= 3


def test_bad_bag_and_bad_remap(ros, tmp_path):
    node = _replay(ros, bag=str(tmp_path / 'nope'))
    assert node.error is not None and 'no such bag' in node.error
    bag = write_run(tmp_path / 'run', n=10)
    node2 = _replay(ros, bag=str(bag), remap=['/pmsm/speed'])
    assert 'bad remap entry' in node2.error
    node3 = _replay(ros, bag=str(bag), topics=['/nothing'])
    assert 'no topic /nothing' in node3.error


def test_replay_process_bad_bag_exit_2(procs, tmp_path):
    p = procs.start(['replay', '--ros-args', '-p', f'bag:={tmp_path / "nope"}'], name='replay')
    p.popen.wait(30)
    assert p.popen.returncode == 2
    out = p.output()
    assert 'no such bag' in out and 'Traceback' not in out
