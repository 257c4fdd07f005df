"""PublisherWatch on a real node: the endpoints are read when the publishers' count changes,
while something foreign is in sight, and at least every WATCH_FULL_EVERY periods."""

from __future__ import annotations

from std_msgs.msg import Float64


def test_watch_reads_endpoints_on_a_count_change_and_seldom_else(ros):
    from pmsm_common.ros_runtime import WATCH_FULL_EVERY, PublisherWatch

    lines: list[tuple[bool, str]] = []
    owner = ros.node('watcher', namespace='/w')
    allowed = ros.node('ctl', namespace='/w')
    allowed.create_publisher(Float64, 'cmd', 10)
    watch = PublisherWatch(owner, 'cmd', ['ctl'], lambda c, line: lines.append((c, line)),
                           period=0.01)
    assert ros.spin_until(lambda: watch._count == 1, 5.0)
    # quiet graph: one read per WATCH_FULL_EVERY polls, not one per poll
    r0 = watch.reads
    watch.timer.cancel()
    for _ in range(3 * WATCH_FULL_EVERY):
        watch.poll()
    assert watch.reads - r0 == 3
    watch.timer.reset()
    # a newcomer changes the count: read at the next poll, the conflict said
    rogue = ros.node('rogue', namespace='/w')
    pub = rogue.create_publisher(Float64, 'cmd', 10)
    assert ros.spin_until(lambda: watch.conflict and watch.check.named, 5.0)
    assert lines and lines[-1][0] and '/w/rogue' in lines[-1][1]
    # while it is in sight every poll reads; once it is gone the conflict ends
    r1 = watch.reads
    watch.timer.cancel()
    for _ in range(5):
        watch.poll()
    assert watch.reads - r1 == 5
    watch.timer.reset()
    rogue.destroy_publisher(pub)
    assert ros.spin_until(lambda: not watch.conflict, 5.0)
    assert lines[-1] == (False, 'conflict on /w/cmd gone: only the allowed publishers remain')
