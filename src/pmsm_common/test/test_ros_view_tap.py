"""The loop topics' decimated twins (pmsm_common.ros_view_tap) on a real node: every N-th
message, only while the twin has a subscriber; a rate of 0 leaves the publisher alone."""

from __future__ import annotations

import pytest
from std_msgs.msg import Float64


def test_every_nth_message_goes_to_the_twin_only_while_it_is_read(ros):
    from pmsm_common.ros_view_tap import TAP_QOS, TappedPublisher, tapped

    node = ros.node('tap_owner', namespace='/t')
    pub = tapped(node, node.create_publisher(Float64, 'u', 10), Float64, 'u', 1000.0, 200.0)
    assert isinstance(pub, TappedPublisher) and pub.tap.every == 5
    assert pub.topic_name == '/t/u' and pub.tap.pub.topic_name == '/t/u/view'
    for k in range(50):                      # nobody reads the twin: nothing sent
        pub.publish(Float64(data=float(k)))
    assert pub.tap.sent == 0
    got = []
    reader = ros.node('tap_reader', namespace='/t')
    reader.create_subscription(Float64, 'u/view', lambda m: got.append(m.data), TAP_QOS)
    assert ros.spin_until(lambda: pub.tap.pub.get_subscription_count() == 1, 10.0)
    k = 0

    def publish() -> bool:
        nonlocal k
        for _ in range(5):
            k += 1
            pub.publish(Float64(data=float(k)))
        ros.spin_for(0.005)
        return len(got) >= 10

    assert ros.spin_until(publish, 10.0)
    assert all(v % 5 == 0 for v in got), got     # (the 50 before left the count at 0)
    assert pub.tap.sent >= len(got)


def test_a_rate_of_zero_or_above_the_loop_rate(ros):
    from pmsm_common.ros_view_tap import ViewTap, tapped

    node = ros.node('tap_zero', namespace='/t')
    raw = node.create_publisher(Float64, 'v', 10)
    assert tapped(node, raw, Float64, 'v', 1000.0, 0.0) is raw
    assert tapped(node, raw, Float64, 'v', 100.0, 200.0).tap.every == 1
    with pytest.raises(ValueError):
        ViewTap(node, Float64, 'w', 0)
