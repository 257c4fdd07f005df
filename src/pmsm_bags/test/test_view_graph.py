"""The view against the running loop, through real processes: sim_plant (wall clock, the
profile's rate) and fstpid_controller as ``pmsm launch`` starts them, the view beside them,
a Foxglove-protocol client (:mod:`foxglove_kit`) and an rclpy subscriber in this process.

The client subscribes to the speed channel and decodes the CDR samples twice (rclpy's
``deserialize_message``, and a type store built from the channel's schema text alone, as a
generic reader does); every sample must equal the one the rclpy subscriber received with the
same stamp. The gains channel must carry the controller's ``~/state`` values.
"""

from __future__ import annotations

import json
import math
import re
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from foxglove_kit import FoxgloveClient, schema_types  # noqa: E402

pytestmark = pytest.mark.graph

CONFIG = Path(__file__).resolve().parents[2] / 'pmsm_bringup' / 'config'
SAMPLES = 1000


def _ros(node: str, *extra: str) -> list[str]:
    return [node, '--ros-args', '-r', '__ns:=/pmsm', '-r', f'__node:={node}',
            '--params-file', str(CONFIG / f'{node}.yaml'), *extra]


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def test_view_serves_the_samples_a_rclpy_subscriber_receives(procs, ros):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64, Float64MultiArray

    plant = procs.start(_ros('sim_plant', '-p', 'clock:=wall'))
    ctl = procs.start(_ros('fstpid_controller'))
    view = procs.start(_ros('view', '-p', 'port:=0'))
    m = view.wait_for(r'serving ws://127\.0\.0\.1:(\d+)', 60)
    assert m, view.output()
    assert ctl.wait_for('fstpid_controller ready', 60), ctl.output()

    probe = ros.node('view_probe', namespace='pmsm')
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    seen: dict[int, JointState] = {}
    states: dict[float, list[float]] = {}
    probe.create_subscription(JointState, 'speed', lambda s: seen.__setitem__(_stamp(s), s),
                              qos)
    probe.create_subscription(Float64MultiArray, 'fstpid_controller/state',
                              lambda s: states.__setitem__(s.data[0], list(s.data)), qos)
    ref = probe.create_publisher(Float64, 'speed_reference', 10)
    assert ros.spin_until(lambda: ref.get_subscription_count() >= 1 and len(seen) > 0, 30.0)
    ref.publish(Float64(data=40.0))

    with FoxgloveClient(f'ws://127.0.0.1:{m.group(1)}') as cli:
        ch = cli.channel('/pmsm/speed')
        assert ch and ch['schemaName'] == 'sensor_msgs/msg/JointState', cli.topics()
        store = schema_types(ch)
        sid = cli.subscribe('/pmsm/speed')
        gid = cli.subscribe('/pmsm/view/gains')
        assert ros.spin_until(lambda: len(cli.received(sid)) >= SAMPLES
                              and len(cli.received(gid)) >= 10, 60.0), view.output()
        ros.spin_for(0.3)     # the rclpy subscriber takes the samples still in flight
        frames = cli.received(sid)
        gains = [json.loads(d) for _, d in cli.received(gid)]

    assert plant.popen.poll() is None and ctl.popen.poll() is None and \
        view.popen.poll() is None, view.output()
    decoded = [deserialize_message(d, JointState) for _, d in frames]
    stamps = [_stamp(s) for s in decoded]
    assert stamps == sorted(set(stamps)), 'samples out of order or repeated'
    common = [s for s in decoded if _stamp(s) in seen]
    assert len(common) >= SAMPLES * 0.9, (len(common), len(decoded), len(seen))
    for s in common:
        r = seen[_stamp(s)]
        assert (s.name, list(s.velocity), list(s.position), list(s.effort)) == \
            (r.name, list(r.velocity), list(r.position), list(r.effort))
    assert any(s.velocity[0] > 0.0 for s in common), 'the loop never moved'
    # the schema text alone decodes the same values
    for (_, data), s in zip(frames[:50], decoded[:50], strict=True):
        g = store.deserialize_cdr(data, 'sensor_msgs/msg/JointState')
        assert (list(g.name), g.velocity.tolist(), g.header.stamp.nanosec) == \
            (s.name, list(s.velocity), s.header.stamp.nanosec)
    # ~/gains holds the controller's ~/state values, field by field
    from pmsm_controller.fstpid_controller_node import STATE_FIELDS

    matched = 0
    for g in gains:
        row = states.get(g['t'])
        if row is None:
            continue
        matched += 1
        for f in ('kp_eff', 'ki_eff', 'kd_eff', 'kp1', 'ki1', 'kd1'):
            want = row[STATE_FIELDS.index(f)]
            assert g[f] == want or (g[f] is None and not math.isfinite(want)), (f, g, want)
    assert matched >= 5, (len(gains), len(states))
    for p in (view, ctl, plant):
        assert p.stop(20) == 0, p.output()
    assert not re.search(r'Traceback', view.output()), view.output()
