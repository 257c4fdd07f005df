"""The view node in-process: its channels and schemas, subscriptions that follow the clients,
the derived ACS-progress and gains channels, and its refusals (real processes, one line,
exit code 2).

A real Foxglove-protocol client (:mod:`foxglove_kit`, on ``websockets``) talks to it.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from foxglove_kit import FoxgloveClient, schema_types  # noqa: E402

VENV_BIN = Path(sys.executable).parent


@pytest.fixture
def view(ros):
    from pmsm_bags.view_node import ViewNode
    from rclpy.parameter import Parameter

    def make(**over):
        over.setdefault('port', 0)
        node = ros.add(ViewNode(context=ros.context, namespace='pmsm',
                                parameter_overrides=[Parameter(k, value=v)
                                                     for k, v in over.items()]))
        return node, FoxgloveClient(f'ws://127.0.0.1:{node.port}')

    clients = []

    def made(**over):
        node, cli = make(**over)
        clients.append(cli)
        return node, cli

    yield made
    for c in clients:
        c.close()


def test_every_graph_topic_is_a_cdr_channel_with_its_ros2msg_schema(view, ros):
    from pmsm_bags.bag import message_definition
    from pmsm_bags.view_node import VIEW_TYPES

    node, cli = view()
    assert ros.spin_until(lambda: set(VIEW_TYPES) <= cli.topics(), 10.0), cli.topics()
    assert cli.server_info is not None
    for topic, type_name in VIEW_TYPES.items():
        ch = cli.channel(topic)
        assert (ch['encoding'], ch['schemaEncoding'], ch['schemaName']) == \
            ('cdr', 'ros2msg', type_name), ch
        assert ch['schema'] == message_definition(type_name)
        schema_types(ch)        # a generic reader can build every type from the text alone
    for derived in ('/pmsm/view/gains', '/pmsm/view/acs_progress'):
        ch = cli.channel(derived)
        assert ch['encoding'] == 'json' and ch['schemaEncoding'] == 'jsonschema', ch
    assert '/clock' not in cli.topics()


def test_a_topic_is_subscribed_only_while_a_client_wants_it(view, ros):
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    node, cli = view()
    probe = ros.node('probe', namespace='pmsm')
    pub = probe.create_publisher(JointState, 'speed', 10)
    ros.spin_for(0.3)
    assert pub.get_subscription_count() == 0        # no client: the view takes nothing
    sid = cli.subscribe('/pmsm/speed')
    assert ros.spin_until(lambda: pub.get_subscription_count() == 1, 10.0)
    msgs = []

    def publish_until_received() -> bool:
        msg = JointState(name=['motor'], velocity=[float(len(msgs) + 1)])
        pub.publish(msg)
        msgs.append(msg)
        ros.spin_for(0.02)
        return len(cli.received(sid)) >= 3

    assert ros.spin_until(publish_until_received, 10.0)
    got = [deserialize_message(d, JointState) for _, d in cli.received(sid)]
    sent = {m.velocity[0] for m in msgs}
    assert all(g.name == ['motor'] and g.velocity[0] in sent for g in got)
    cli.unsubscribe(sid)
    assert ros.spin_until(lambda: pub.get_subscription_count() == 0, 10.0)


def test_the_message_after_the_switch_to_newest_only_arrives(view, ros):
    """A source faster than the view gets a depth-1 reader; the message published right
    after the switch still reaches the client: the old reader is read until the new one
    delivers, and a period without tokens leaves the messages in the reader (taken then,
    the newest was dropped and nothing came after it)."""
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64

    node, cli = view(max_rate_hz=20.0)
    probe = ros.node('switch_probe', namespace='pmsm')
    pub = probe.create_publisher(Float64, 'voltage_command', 10)
    sid = cli.subscribe('/pmsm/voltage_command')
    assert ros.spin_until(lambda: pub.get_subscription_count() == 1, 10.0)
    source = node.sources['/pmsm/voltage_command']
    k = 0

    def crowded() -> bool:
        nonlocal k
        for _ in range(20):
            k += 1
            pub.publish(Float64(data=float(k)))
        return source.depth == 1

    assert ros.spin_until(crowded, 20.0)
    pub.publish(Float64(data=-1.0))         # the last one: nothing comes after it

    def values() -> list[float]:
        return [deserialize_message(d, Float64).data for _, d in cli.received(sid)]

    assert ros.spin_until(lambda: -1.0 in values(), 10.0), values()[-5:]
    got = values()
    assert len(got) == len(set(got)), 'a message sent twice'
    assert got[-1] == -1.0


def test_a_fast_topic_is_decimated_and_its_newest_sample_arrives(view, ros):
    """At most BURST + max_rate_hz x t messages in t seconds, in order, none twice, the last
    one published among them: a channel sends the newest, drops the ones between."""
    from pmsm_bags.view_node import BURST
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64

    rate, n = 20.0, 500
    node, cli = view(max_rate_hz=rate)
    probe = ros.node('fast_probe', namespace='pmsm')
    pub = probe.create_publisher(Float64, 'voltage_command', 10)
    t0 = time.monotonic()               # before the view's reader exists
    sid = cli.subscribe('/pmsm/voltage_command')
    assert ros.spin_until(lambda: pub.get_subscription_count() == 1, 10.0)
    for k in range(1, n + 1):
        pub.publish(Float64(data=float(k)))
        if k % 10 == 0:
            ros.spin_for(0.005)

    def values() -> list[float]:
        return [deserialize_message(d, Float64).data for _, d in cli.received(sid)]

    assert ros.spin_until(lambda: float(n) in values(), 10.0), values()
    elapsed = time.monotonic() - t0
    got = values()
    assert got == sorted(set(got)) and set(got) <= {float(k) for k in range(1, n + 1)}
    assert len(got) <= BURST + rate * elapsed + 2, (len(got), elapsed)


def test_a_loop_topic_with_a_decimated_twin_is_read_from_the_twin(view, ros):
    """A loop node's tap (pmsm_common.ros_view_tap) publishes every 10th message on
    ``voltage_command/view``: the view reads that, so the full-rate writer has no reader of
    the view's; the channel keeps the topic's name and carries the twin's messages. When the
    twin goes, the view reads the topic itself again."""
    from pmsm_common.ros_view_tap import tapped
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64

    node, cli = view()
    probe = ros.node('tap_probe', namespace='pmsm')
    raw = probe.create_publisher(Float64, 'voltage_command', 10)
    pub = tapped(probe, raw, Float64, 'voltage_command', 1000.0, 100.0)
    assert pub.tap.every == 10
    sid = cli.subscribe('/pmsm/voltage_command')
    assert ros.spin_until(lambda: pub.tap.pub.get_subscription_count() == 1, 10.0)
    assert node.sources['/pmsm/voltage_command'].topic == '/pmsm/voltage_command/view'
    assert raw.get_subscription_count() == 0        # the full-rate writer: no view reader
    assert '/pmsm/voltage_command/view' not in cli.topics()   # no channel of its own
    k = 0

    def publish() -> bool:
        nonlocal k
        for _ in range(10):
            k += 1
            pub.publish(Float64(data=float(k)))
        ros.spin_for(0.01)
        return len(cli.received(sid)) >= 5

    assert ros.spin_until(publish, 10.0)
    got = [deserialize_message(d, Float64).data for _, d in cli.received(sid)]
    assert all(v % 10 == 0 for v in got), got       # every 10th message, the twin's
    probe.destroy_publisher(pub.tap.pub)            # the twin goes: the topic itself
    assert ros.spin_until(lambda: raw.get_subscription_count() == 1, 10.0)
    assert node.sources['/pmsm/voltage_command'].topic == '/pmsm/voltage_command'


def test_acs_progress_is_a_json_channel_of_the_tuner_report(view, ros):
    from std_msgs.msg import String

    node, cli = view()
    probe = ros.node('progress_probe', namespace='pmsm/acs_tuner')
    pub = probe.create_publisher(String, 'progress', 10)
    sid = cli.subscribe('/pmsm/view/acs_progress')
    assert ros.spin_until(lambda: pub.get_subscription_count() == 1, 10.0)
    entries = [{'iteration': k, 'iterations': 3, 'best_cost': 1.0 / k, 'iteration_best': 2.0,
                'iteration_median': 3.0, 'evaluations': 10 * k, 'seconds': 0.1 * k,
                'other': 'dropped'} for k in (1, 2, 3)]
    pub.publish(String(data='not json'))             # skipped with a warning
    for e in entries:
        pub.publish(String(data=json.dumps(e)))
    assert ros.spin_until(lambda: len(cli.received(sid)) >= 3, 10.0)
    got = [json.loads(d) for _, d in cli.received(sid)]
    assert got == [{k: v for k, v in e.items() if k != 'other'} for e in entries]


def test_a_topic_that_appears_later_is_served(view, ros):
    from std_msgs.msg import Float64

    node, cli = view(discovery_period=0.1)
    probe = ros.node('late_probe', namespace='pmsm')
    probe.create_publisher(Float64, 'some_new_signal', 10)
    assert ros.spin_until(lambda: '/pmsm/some_new_signal' in cli.topics(), 10.0)
    assert cli.channel('/pmsm/some_new_signal')['schemaName'] == 'std_msgs/msg/Float64'
    outside = ros.node('outside_probe')
    outside.create_publisher(Float64, '/elsewhere', 10)
    ros.spin_for(0.5)
    assert '/elsewhere' not in cli.topics()


def _run_view(*ros_args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(VENV_BIN / 'view'), '--ros-args', *ros_args],
                          capture_output=True, text=True, timeout=60)


def test_port_in_use_is_one_line_and_exit_2(ros):
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        s.listen()
        port = s.getsockname()[1]
        r = _run_view('-p', f'port:={port}')
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert lines == [f'view: cannot serve on ws://127.0.0.1:{port}: Address already in use'], \
        r.stderr
    assert 'Traceback' not in r.stdout + r.stderr


@pytest.mark.parametrize('args, says', [
    (['-p', 'host:=no.such.host.invalid'], 'cannot serve on ws://no.such.host.invalid'),
    (['-p', 'port:=70000'], 'port'),
    (['-p', "host:=''"], 'host must not be empty'),
])
def test_bad_parameters_are_one_line_and_exit_2(ros, args, says):
    r = _run_view(*args)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith('view: ') and says in lines[0], r.stderr
    assert 'Traceback' not in r.stdout + r.stderr


@pytest.mark.parametrize('labels', [[], ['t'], ['t,kp_eff'], ['abc', 'de'], ['x' * 13, 'y']])
@pytest.mark.parametrize('n', [0, 1, 7])
def test_the_state_read_from_its_bytes_is_the_deserialized_message(labels, n):
    """The gains channel reads the controller's ~/state straight from its CDR bytes: the
    first label and the data as rclpy's deserialization gives them, at every alignment."""
    from pmsm_bags.view_node import _multi_array
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout

    msg = Float64MultiArray(
        layout=MultiArrayLayout(dim=[MultiArrayDimension(label=x, size=3, stride=4)
                                     for x in labels], data_offset=2),
        data=[0.5 * k - 1.0 for k in range(n)] + ([float('nan')] if n else []))
    data = serialize_message(msg)
    assert data[:2] == b'\x00\x01'       # the plain little-endian CDR the fast path reads
    label, values = _multi_array(data)
    assert label == (labels[0] if labels else '')
    assert len(values) == len(msg.data)
    assert all(a == b or (a != a and b != b) for a, b in zip(values, msg.data, strict=True))
