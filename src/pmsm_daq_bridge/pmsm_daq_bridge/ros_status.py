"""``~/status`` of the plant-side nodes: one ``diagnostic_msgs/DiagnosticStatus`` per report.

Both ``sim_plant`` and ``daq_bridge`` publish it (reliable, transient local, depth 1: a late
subscriber gets the last report) every ``status_period`` seconds and at once when the loop's
state changes::

    name         the node's full name, e.g. /pmsm/sim_plant
    message      the loop's state: running | paused | stopped (sim_plant);
                 connected | error: <reason> | stopped (daq_bridge)
    level        ERROR in the error state; WARN when a deadline was missed since the previous
                 report (a late, overrun or skipped period) or the command watchdog holds 0 V;
                 else OK
    values       key/value text: the deadline accounting of the wall-clock loop
                 (pmsm_common.deadline: periods, on_time, missed, late, overruns, skipped,
                 extra, on_time_percent, lateness_max_s, work_max_s, period_s; absent in
                 lockstep), then the node's own counters (samples, commands accepted, ...,
                 speed_subscribers: the subscriptions this node's speed publisher is matched
                 with now, which a run's driver can wait for before it releases the loop;
                 misses: the periods missed since the previous report, each
                 ``window@ms kind lateness/work us`` from the schedule's origin
                 (``schedule_origin_unix_ns``; pmsm_common.deadline.Miss), misses_dropped:
                 those only counted, beyond the log's bound)

The writer keeps one report (depth 1): a reader with a history of one gets the latest, and
loses a report when two arrive before it takes one (a state change publishes at once, right
after a periodic report). The misses are per report, so a reader that collects them subscribes
with :data:`STATUS_LOG_QOS` (a history of 100 reports): each report reaches its history as it
is written.

Numbers are written with ``repr`` precision (``float(value)`` reads them back exactly).
"""

from __future__ import annotations

from collections.abc import Mapping

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from pmsm_common.deadline import DeadlineStats
from pmsm_common.ros_diagnostics import text_value
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

__all__ = ['STATUS_QOS', 'STATUS_LOG_QOS', 'OK', 'WARN', 'ERROR', 'speed_subscribers',
           'status_message', 'status_parts', 'status_values']

STATUS_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
STATUS_LOG_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


def speed_subscribers(publisher) -> int:
    """Subscriptions ``publisher`` is matched with now (0 once it is destroyed at shutdown)."""
    try:
        return int(publisher.get_subscription_count())
    except Exception:  # noqa: BLE001 - a status at shutdown is best effort
        return 0


def status_message(name: str, message: str, level: bytes, stats: DeadlineStats | None,
                   counters: Mapping[str, object], hardware_id: str = '') -> DiagnosticStatus:
    """The ``~/status`` message of a plant-side node (see the module docstring)."""
    values = {**(stats.as_dict() if stats is not None else {}), **counters}
    return DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware_id,
                            values=[KeyValue(key=k, value=text_value(v))
                                    for k, v in values.items()])


def status_values(msg: DiagnosticStatus) -> dict[str, str]:
    """``{key: value}`` of a status message (the text as published)."""
    return {kv.key: kv.value for kv in msg.values}


def status_parts(msg: DiagnosticStatus | None) -> tuple[bytes, str, dict[str, str]]:
    """``(level, message, values)`` of the last ``~/status`` for ``/diagnostics``
    (pmsm_common.ros_diagnostics): the same report, on the topic the ROS tools read."""
    if msg is None:
        return OK, 'starting', {}
    return msg.level, msg.message, status_values(msg)
