"""Node ``replay``: publish a bag's topics with their recorded timing.

Message ``i`` recorded at log time ``T_i`` [ns] is published at wall time
``w_0 + (T_i - T_0) / rate`` where ``w_0`` is the start of the pass and ``rate`` the rate
factor (2 = twice as fast). With ``loop`` the bag is played again from the start (the clock,
if published, restarts too). The CDR bytes are published as they were recorded (no
deserialization).

Parameters: ``bag`` (directory or .mcap), ``rate`` (> 0), ``loop``, ``topics`` (empty = all
recorded topics), ``remap`` (``['/from:=/to', ...]``), ``publish_clock`` (publish
``rosgraph_msgs/Clock`` = the recorded log time of each message minus the first one; a
recorded ``/clock`` is not replayed then), ``exit_when_done``, ``wait_for_subscribers`` (start
when each topic has that many subscribers, at most 10 s). With ``loop`` a new pass starts one
mean message interval (divided by ``rate``) after the last message of the previous one.
A bad bag is one error line and exit code 2.
"""

from __future__ import annotations

import threading
import time

from pmsm_common.params import Param, ParamSet
from pmsm_common.ros_runtime import declare_parameters, executor_param, run_node
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from pmsm_bags.bag import BagError
from pmsm_bags.recorded_run import load_messages

PARAMS = ParamSet([
    Param('bag', '', 'bag directory or .mcap file', read_only=True),
    Param('rate', 1.0, 'rate factor of the recorded timing (2 = twice as fast)', 1e-3, 1e3,
          read_only=True),
    Param('loop', False, 'play the bag again from the start when it ends', read_only=True),
    Param('topics', [''], 'topics to play (empty: every recorded topic)', read_only=True),
    Param('remap', [''], "renamed topics, ['/from:=/to', ...]", read_only=True),
    Param('publish_clock', False, 'publish /clock = the recorded log time minus the first '
          'one (a recorded /clock is not replayed then)', read_only=True),
    Param('exit_when_done', True, 'end the process when the bag has been played',
          read_only=True),
    Param('wait_for_subscribers', 0, 'start when every topic has this many subscribers (at '
          'most 10 s)', read_only=True),
    executor_param('single'),
])
"""The node's parameters."""


class ReplayNode(Node):
    """Publish a bag; see the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__('replay', **kwargs)
        self.params = p = declare_parameters(self, PARAMS)
        self.rate = float(p['rate'])
        self.loop = bool(p['loop'])
        self.publish_clock = bool(p['publish_clock'])
        self.exit_when_done = bool(p['exit_when_done'])
        self.wait_subs = int(p['wait_for_subscribers'])
        self.done = threading.Event()
        self.error: str | None = None
        self.published = 0
        self.passes = 0
        remap = {}
        for item in p['remap']:
            if item:
                src, sep, dst = item.partition(':=')
                if not sep or not src or not dst:
                    self.error = f'bad remap entry {item!r} (expected /from:=/to)'
                    self.done.set()
                    return
                remap[src] = dst
        selected = [t for t in p['topics'] if t]
        try:
            types, self.messages = load_messages(p['bag'], selected or None)
        except BagError as exc:
            self.error = str(exc)
            self.done.set()
            return
        if self.publish_clock:
            self.messages = [m for m in self.messages if m.topic != '/clock']
        self._pubs = {}
        for topic, type_name in types.items():
            pkg, _, cls = type_name.split('/')
            msg_type = getattr(__import__(f'{pkg}.msg', fromlist=[cls]), cls)
            self._pubs[topic] = self.create_publisher(msg_type, remap.get(topic, topic),
                                                      QoSProfile(depth=10))
        self._clock_pub = None
        if self.publish_clock:
            self._clock_pub = self.create_publisher(
                Clock, '/clock', QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._play, name='replay', daemon=True)
        self._thread.start()
        self.get_logger().info(f'replaying {len(self.messages)} messages on '
                               f'{len(self._pubs)} topics at rate {self.rate:g}')

    def _play(self) -> None:
        msgs = self.messages
        deadline = time.monotonic() + 10.0
        while self.wait_subs > 0 and time.monotonic() < deadline and not all(
                p.get_subscription_count() >= self.wait_subs for p in self._pubs.values()):
            if self._stop.wait(0.01):
                return
        span = (msgs[-1].log_ns - msgs[0].log_ns) * 1e-9 if msgs else 0.0
        # a looped pass starts one mean message interval after the previous one ended
        gap = span / (len(msgs) - 1) if len(msgs) > 1 else 1.0
        while not self._stop.is_set():
            if not msgs:
                break
            t0 = msgs[0].log_ns
            w0 = time.monotonic()
            for m in msgs:
                due = w0 + (m.log_ns - t0) * 1e-9 / self.rate
                delay = due - time.monotonic()
                if delay > 0 and self._stop.wait(delay):
                    return
                if self._clock_pub is not None:
                    c = Clock()
                    c.clock.sec, c.clock.nanosec = divmod(m.log_ns - t0, 1_000_000_000)
                    self._clock_pub.publish(c)
                self._pubs[m.topic].publish(m.data)
                self.published += 1
            self.passes += 1
            if not self.loop or self._stop.wait(gap / self.rate):
                break
        self.done.set()

    def stop(self) -> None:
        if hasattr(self, '_stop'):
            self._stop.set()
            self._thread.join(2.0)


    def destroy_node(self) -> None:
        self.stop()
        super().destroy_node()


def _finish(node: ReplayNode) -> int:
    if node.error:
        node.get_logger().error(node.error)
        return 2
    node.get_logger().info(f'replay finished: {node.published} messages')
    return 0


def main(args: list[str] | None = None) -> None:
    from pmsm_common.exits import exit_now

    exit_now(run_node(
        ReplayNode, 'replay', args, finish=_finish,
        until=lambda n: n.error is not None or (n.exit_when_done and n.done.is_set())))


if __name__ == '__main__':
    main()
