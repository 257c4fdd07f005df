"""Decimated twins of the loop's topics, for the live view (``pmsm_bags.view_node``).

A loop topic ``T`` published at the loop rate (``speed``, ``voltage_command``,
``~/applied_voltage``; ``~/state`` is published every ``state_decimation`` samples already)
gets a twin ``T/view`` from the same node: every ``N``-th message,
``N = round(loop rate / view_rate_hz)``, best effort, keep last 1, and only while something
subscribes to the twin. The view reads the twin where there is one, so a client costs the
loop no reader of its 1 kHz topics: the writers send each sample to the loop's own readers
only, and the view's process is woken ``view_rate_hz`` times a second per channel, not at the
loop rate. Without a subscriber the tap costs one counter step per message and a
subscription count every ``N``-th.

``view_rate_hz`` is a parameter of the nodes that publish the loop (sim_plant, daq_bridge,
fstpid_controller, identification); 0 switches the twins off, and the view then reads the topics
themselves (as it does for a topic without a twin: a bag replayed, a foreign publisher).
"""

from __future__ import annotations

from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from .params import Param

__all__ = ['VIEW_SUFFIX', 'VIEW_RATE_HZ', 'TAP_QOS', 'view_topic', 'is_view_topic', 'ViewTap',
           'TappedPublisher', 'tapped', 'tapped_publisher', 'view_rate_param']

VIEW_SUFFIX = '/view'
"""A twin's name: its topic's name and this."""
VIEW_RATE_HZ = 100.0
"""The twins' default rate [Hz] (what a client can plot)."""
TAP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.BEST_EFFORT)
"""A twin's writer: best effort, the newest message only (the view drops rather than
queues)."""


def view_topic(name: str) -> str:
    """The twin of topic ``name`` (absolute or relative)."""
    return name.rstrip('/') + VIEW_SUFFIX


def is_view_topic(name: str) -> bool:
    """Whether ``name`` is a twin (the recorder and the view's discovery leave them out)."""
    return name.endswith(VIEW_SUFFIX)


class ViewTap:
    """The writer of one twin: call it with each message published on the topic.

    Parameters
    ----------
    node : rclpy.node.Node
    msg_type : type
        The topic's message type.
    topic : str
        The topic (as the node names it: ``speed``, ``~/state``).
    every : int >= 1
        Every this many messages one goes to the twin (while it has a subscriber).
    """

    def __init__(self, node, msg_type: type, topic: str, every: int) -> None:
        if every < 1:
            raise ValueError(f'every must be >= 1, got {every!r}')
        self.every = int(every)
        self.pub = node.create_publisher(msg_type, view_topic(topic), TAP_QOS)
        self._k = 0
        self.sent = 0

    def __call__(self, msg) -> None:
        self._k += 1
        if self._k < self.every:
            return
        self._k = 0
        if self.pub.get_subscription_count():
            self.pub.publish(msg)
            self.sent += 1


class TappedPublisher:
    """A publisher whose every message also feeds a :class:`ViewTap`; anything else is the
    publisher's own (``get_subscription_count``, ``topic_name`` ...)."""

    def __init__(self, pub, tap: ViewTap) -> None:
        self._pub, self.tap = pub, tap

    def publish(self, msg) -> None:
        self._pub.publish(msg)
        self.tap(msg)

    def __getattr__(self, name: str):
        return getattr(self._pub, name)


def tapped(node, pub, msg_type: type, topic: str, loop_rate_hz: float,
           view_rate_hz: float):
    """``pub`` with a twin at ``view_rate_hz`` (at most the loop rate), or ``pub`` itself when
    ``view_rate_hz`` is 0."""
    if not view_rate_hz > 0.0:
        return pub
    every = max(1, round(float(loop_rate_hz) / float(view_rate_hz)))
    return TappedPublisher(pub, ViewTap(node, msg_type, topic, every))


def tapped_publisher(node, msg_type: type, topic: str, qos, loop_rate_hz: float,
                     view_rate_hz: float):
    """``node.create_publisher(msg_type, topic, qos)`` with its twin (:func:`tapped`)."""
    return tapped(node, node.create_publisher(msg_type, topic, qos), msg_type, topic,
                  loop_rate_hz, view_rate_hz)


def view_rate_param() -> Param:
    """The ``view_rate_hz`` parameter of a node that publishes the loop."""
    return Param('view_rate_hz', VIEW_RATE_HZ, "rate of the loop topics' decimated twins "
                 '<topic>/view for the live view [Hz] (published only while subscribed; 0: '
                 'none)', 0.0, 1000.0, read_only=True)
