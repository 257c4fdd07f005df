"""``/diagnostics``: every node's health as ``diagnostic_msgs/DiagnosticArray``, the topic
``rqt_robot_monitor`` and ``diagnostic_aggregator`` read.

One publisher per node on the absolute topic ``/diagnostics`` (outside the graph's namespace,
where the ROS tools look), one :class:`~diagnostic_msgs.msg.DiagnosticStatus` per array, named
after the node's full name, every ``period`` s on the steady clock (lockstep, simulated time
and a paused plant alike) and at once on :meth:`Diagnostics.publish`::

    diag = Diagnostics(node, lambda: (OK, 'running', {'samples': n}))

The status callback returns ``(level, message, values)``: ``level`` one of :data:`OK`,
:data:`WARN`, :data:`ERROR`, :data:`STALE` (an int or the message's byte), ``values`` a
mapping whose values are written as text (floats with ``repr`` precision, booleans as
``true``/``false``). A callback that raises publishes an ERROR naming the exception (a
node's health report must not take the node down).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

__all__ = ['DIAGNOSTICS_TOPIC', 'DIAGNOSTICS_PERIOD', 'DIAGNOSTICS_QOS', 'OK', 'WARN', 'ERROR',
           'STALE', 'Diagnostics', 'diagnostic_values', 'level_of', 'text_value']

DIAGNOSTICS_TOPIC = '/diagnostics'
DIAGNOSTICS_PERIOD = 1.0
"""Default period of a node's ``/diagnostics`` report [s] (1 Hz)."""
DIAGNOSTICS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
OK, WARN, ERROR, STALE = 0, 1, 2, 3
LEVEL_NAMES = {OK: 'OK', WARN: 'WARN', ERROR: 'ERROR', STALE: 'STALE'}

Status = tuple[int, str, Mapping[str, object]]


def text_value(v) -> str:
    """A key-value's text: floats with ``repr`` precision, booleans ``true``/``false``."""
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        return repr(v)
    return str(v)


def level_of(level) -> int:
    """The level as an int (the message field is a byte)."""
    if isinstance(level, (bytes, bytearray)):
        return int(level[0])
    return int(level)


class Diagnostics:
    """A node's ``/diagnostics`` publisher (see the module docstring).

    Parameters
    ----------
    node : rclpy Node
    status : callable
        ``status() -> (level, message, values)``.
    period : float > 0 [s]
        Report period on the steady clock (0: no timer, only :meth:`publish`).
    hardware_id : str
        The status's ``hardware_id`` (the DAQ device of the bridge, '' else).
    """

    def __init__(self, node: Node, status: Callable[[], Status],
                 period: float = DIAGNOSTICS_PERIOD, hardware_id: str = '',
                 callback_group=None) -> None:
        if period < 0:
            raise ValueError(f'diagnostics period {period!r} must be >= 0 s')
        self._node = node
        self._status = status
        self.name = node.get_fully_qualified_name()
        self.hardware_id = str(hardware_id)
        self.published = 0
        self.pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS)
        self.timer = None
        if period > 0:
            self.timer = node.create_timer(period, self.publish,
                                           clock=Clock(clock_type=ClockType.STEADY_TIME),
                                           callback_group=callback_group)

    def status(self) -> DiagnosticStatus:
        """The node's status now (the callback's; an ERROR if it raised)."""
        try:
            level, message, values = self._status()
        except Exception as exc:  # noqa: BLE001 - a health report never takes the node down
            level, message, values = ERROR, f'status failed: {exc!r}', {}
        return DiagnosticStatus(level=bytes([level_of(level)]), name=self.name,
                                message=str(message), hardware_id=self.hardware_id,
                                values=[KeyValue(key=str(k), value=text_value(v))
                                        for k, v in values.items()])

    def publish(self) -> None:
        """Publish one report now (best effort at shutdown)."""
        if not self._node.context.ok():
            return
        msg = DiagnosticArray(status=[self.status()])
        try:
            msg.header.stamp = self._node.get_clock().now().to_msg()
            self.pub.publish(msg)
            self.published += 1
        except Exception:  # noqa: BLE001 - a report at shutdown is best effort
            if self._node.context.ok():
                raise


def diagnostic_values(status: DiagnosticStatus) -> dict[str, str]:
    """``{key: value}`` of a status (the text as published)."""
    return {kv.key: kv.value for kv in status.values}
