"""Node ``recorder``: record topics into a rosbag2 directory with MCAP storage.

Subscriptions are raw (``raw=True``): the CDR bytes go to disk without being deserialized.
The callbacks only time-stamp the bytes (log time = receive time; publish time = the
publisher's source timestamp from the message info with ``executor: single``, the receive
time with ``executor: events``) and queue them; a writer thread
(:class:`~pmsm_bags.threaded_writer.ThreadedBagWriter`) writes them, closing a chunk at least
every ``flush_interval`` seconds.

Topics: the ``topics`` parameter (default: every pmsm topic of DESIGN.md, ``/diagnostics``,
``/clock`` and ``/parameter_events``). A configured topic is subscribed as soon as its type is
known from the graph (polled every ``discovery_period`` s); with ``record_all_pmsm`` every
other topic under ``/pmsm`` that appears is recorded too. A configured topic that never
appears is listed in ``metadata.yaml`` with zero messages and its type from
:data:`~pmsm_bags.bag.KNOWN_TYPES`.

Controller parameters: ``/parameter_events`` is recorded raw (all nodes); in addition, when
the node ``controller`` appears, its full parameter set is fetched once with the standard
parameter services and written as one ``rcl_interfaces/msg/ParameterEvent`` (``node`` = the
controller, ``new_parameters`` = all of them) so a bag always holds the gains in force from
its start even if the controller started before the recorder.

Matching: the recorder logs ``N publisher(s) on TOPIC`` when the number of publishers of a
recorded topic changes (experiments wait for it before starting a run: DDS discovery on a
loaded machine can take seconds). With ``executor: single`` this comes from the
subscription's matched event, and the middleware's message-lost events are counted; with the
EventsExecutor (which can deadlock in QoS event handlers in this rclpy) it comes from the
graph, polled every ``discovery_period``.

Real-time: ``rt.policy``, ``rt.priority`` and ``rt.cpu_affinity`` go on every thread of the
process at start (the middleware's receive threads, the executor that time-stamps, the
writer), ``rt.lock_memory`` locks the process's memory (doc/realtime.md). The log time is
taken when a message comes in: behind a SCHED_FIFO loop a recorder at SCHED_OTHER stamps late
what reached it on time. Give it a priority below the loop's, so it never takes the loop's
CPU.

Faults: a write error (unwritable path, full disk) is logged as one line, the node stops and
the process exits with code 1; nothing else in the graph is touched. SIGINT/SIGTERM close
the bag (summary, indexes, metadata.yaml) and exit 0, after taking what is still in flight:
messages are taken until none came for ``drain_quiet`` s (at most ``drain_max`` s).
"""

from __future__ import annotations

import shutil
import sys
import threading
import time
from pathlib import Path

import rclpy
from pmsm_common.params import Param, ParamSet
from pmsm_common.realtime import (
    RtRequest,
    apply_logged,
    apply_process_logged,
    rt_check,
    rt_params,
)
from pmsm_common.ros_diagnostics import ERROR, OK, WARN, Diagnostics
from pmsm_common.ros_runtime import (
    ResentCall,
    declare_parameters,
    executor_param,
    run_node,
    spin,
)
from pmsm_common.ros_view_tap import is_view_topic
from rcl_interfaces.msg import ParameterEvent
from rcl_interfaces.srv import GetParameters, ListParameters
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message

from pmsm_bags.bag import KNOWN_TYPES, LATCHED_TOPICS, BagError, qos_profile, trim_cdr
from pmsm_bags.threaded_writer import ThreadedBagWriter

DEFAULT_TOPICS = list(KNOWN_TYPES)
DISK_LOW_BYTES = 100_000_000
"""Below this much free disk the recorder's ``/diagnostics`` says WARN [bytes]."""
QUICK_POLL = (0.05, 3.0)
"""The graph poll at start [s]: every 0.05 s for the first 3 s, then ``discovery_period``."""

PARAMS = ParamSet([
    Param('topics', DEFAULT_TOPICS, 'topics to record (absolute names); the known ones are '
          'subscribed at once, others when they appear', read_only=True),
    Param('output', '', 'bag directory; empty: bags/run_<UTC time>', read_only=True),
    Param('record_all_pmsm', True, 'also record every other /pmsm topic that appears',
          read_only=True),
    Param('flush_interval', 0.5, 'chunks are closed at least this often [s]', read_only=True),
    Param('discovery_period', 0.5, 'graph poll for new topics and for the controller [s]',
          read_only=True),
    Param('queue_depth', 1000, 'subscription queue depth', read_only=True),
    Param('drain_quiet', 0.2, 'on SIGINT/SIGTERM the recorder keeps taking messages until none '
          'came for this long [s] (what was in flight reaches the bag)', 0.0, 10.0,
          read_only=True),
    Param('drain_max', 0.5, 'and for at most this long [s] (a loop still running)', 0.0,
          60.0, read_only=True),
    Param('gil_switch_interval', 0.0002, "Python's GIL switch interval in this process [s]: "
          'the longest a message callback waits while the writer thread closes a chunk',
          1e-5, 0.1, read_only=True),
    Param('controller', '/pmsm/fstpid_controller', 'node whose full parameter set is written '
          'once into /parameter_events when it appears', read_only=True),
    executor_param('events', why='events: fast, publish time = receive time; single: '
                   'publish times recorded, about 3x the CPU'),
    # every thread of the process: the receive time is taken on the way in, so a recorder
    # at SCHED_OTHER behind a SCHED_FIFO loop stamps late what reached it on time
    *rt_params("recorder's threads"),
], check=rt_check)
"""The node's parameters."""


def _qos_dict(info) -> dict:
    q = info.qos_profile
    return qos_profile(
        reliability='best_effort' if q.reliability == ReliabilityPolicy.BEST_EFFORT
        else 'reliable',
        durability='transient_local' if q.durability == DurabilityPolicy.TRANSIENT_LOCAL
        else 'volatile',
        history='keep_all' if q.history == HistoryPolicy.KEEP_ALL else 'keep_last',
        depth=q.depth)


class RecorderNode(Node):
    """Record topics to ``output`` (a bag directory); see the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__('recorder', **kwargs)
        self.params = p = declare_parameters(self, PARAMS)
        self.topics = [self.resolve_topic_name(t) for t in p['topics'] if t]
        out = p['output'] or f'bags/run_{time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())}'
        self.output = Path(out)
        self.record_all = bool(p['record_all_pmsm'])
        self.depth = int(p['queue_depth'])
        self.controller = str(p['controller'])
        self.executor_kind = str(p['executor'])
        self.failed = False
        self.exit_code = 0
        self._subs: dict[str, object] = {}
        self.matched: dict[str, int] = {}    # topic -> publishers matched now
        self.lost: dict[str, int] = {}       # topic -> messages reported lost by the middleware
        self._snapshot_state = 'wait'
        self._list_cli = self._get_cli = None
        self._snapshot_call = None
        self._losses_reported = 0
        self.diagnostics = Diagnostics(self, self._health)
        try:
            self.writer = ThreadedBagWriter(self.output, float(p['flush_interval']))
        except (BagError, ValueError) as exc:
            self.writer = None
            self._stop(str(exc))
            return
        # The writer thread closes a chunk every flush_interval: mcap's message indexes are
        # written entry by entry in Python, about 3 ms with the GIL held at 1 kHz. At the
        # default switch interval (5 ms) the message callbacks waited that long and stamped
        # late what had come in on time (97 % of the late commands of a 120 s soak were
        # within 3 ms of a chunk's close); at 0.2 ms they wait at most about that.
        sys.setswitchinterval(float(p['gil_switch_interval']))
        self._warm_up()
        for t in self.topics:
            if t in KNOWN_TYPES:
                # subscribed at once (reliable), so the first messages of a publisher that
                # starts later are not lost to the discovery poll
                self._subscribe(t, KNOWN_TYPES[t], known=True)
        self._discover()
        period = float(p['discovery_period'])
        self.create_timer(period, self._discover)
        if period > QUICK_POLL[0]:
            # a run waits for the recorder's "N publisher(s)" lines: at start the graph is
            # polled every QUICK_POLL[0] s for QUICK_POLL[1] s (peers are seen within about
            # 0.3 s with the workspace's 250 ms announcements; one 0.5 s poll cost each run
            # up to 0.5 s)
            self._quick_end = time.monotonic() + QUICK_POLL[1]
            self._quick = self.create_timer(QUICK_POLL[0], self._discover_quick)
        self.create_timer(0.2, self._check_writer)
        self.get_logger().info(f'recording to {self.output} ({len(self.topics)} topics '
                               f'configured)')
        # last, when the writer thread and the middleware's threads exist: the policy on
        # every thread of the process (threads started later inherit it), memory here
        req = RtRequest.from_values(p)
        if not req.default:
            apply_logged(req, self.get_logger(), 'recorder')
            apply_process_logged(req, self.get_logger(), exclude=(threading.get_native_id(),))

    @staticmethod
    def _warm_up() -> None:
        """Pay the first-use cost of the controller's parameter snapshot at start, not while a
        run's messages come in: rclpy's typesupport of ParameterEvent (about 40 ms here) and
        the rosbags deserializer :func:`~pmsm_bags.bag.trim_cdr` builds for it (about
        170 ms), both with the GIL held. Paid in the callback, that stalled every message
        callback for about 0.2 s once the controller appeared (the soak's run starts then)."""
        trim_cdr('rcl_interfaces/msg/ParameterEvent', serialize_message(ParameterEvent()))

    # -- discovery -------------------------------------------------------------------------

    def _discover_quick(self) -> None:
        if time.monotonic() >= self._quick_end:
            self._quick.cancel()
            return
        self._discover()

    def _wanted(self, name: str) -> bool:
        # the live view's decimated twins (pmsm_common.ros_view_tap) repeat their topics: never
        # recorded unless named (and a reader here would make them publish)
        return name in self.topics or (self.record_all and name.startswith('/pmsm/')
                                       and not is_view_topic(name))

    def _discover(self) -> None:
        if self.failed:
            return
        for name, types in self.get_topic_names_and_types():
            if name in self._subs or not self._wanted(name) or not types:
                continue
            self._subscribe(name, types[0])
        if self.executor_kind == 'events':
            # no matched events with the EventsExecutor: report publishers seen on the graph
            for name, sub in self._subs.items():
                if sub is not None:
                    n = self.count_publishers(name)
                    if n != self.matched.get(name, 0):
                        self.matched[name] = n
                        self.get_logger().info(f'{n} publisher(s) on {name}')
        if self._snapshot_state != 'done' and self.controller:
            self._maybe_snapshot()

    def _subscribe(self, name: str, type_name: str, known: bool = False) -> None:
        try:
            pkg, _, cls = type_name.split('/')
            msg_type = getattr(__import__(f'{pkg}.msg', fromlist=[cls]), cls)
        except (ValueError, ImportError, AttributeError):
            self.get_logger().warning(f'cannot record {name}: unknown type {type_name}')
            self._subs[name] = None
            return
        infos = [] if known else self.get_publishers_info_by_topic(name)
        latched = known and name in LATCHED_TOPICS
        qos_list = [_qos_dict(i) for i in infos] or [
            qos_profile(durability='transient_local', depth=1) if latched else qos_profile()]
        best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
                          for i in infos)
        transient = latched or infos and all(
            i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
        qos = QoSProfile(
            depth=self.depth,
            reliability=ReliabilityPolicy.BEST_EFFORT if best_effort
            else ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if transient
            else DurabilityPolicy.VOLATILE)
        # a known topic gets its channel when its first message is written
        self.writer.add_topic(name, type_name, qos_list, with_channel=not known)
        put = self.writer.put
        if self.executor_kind == 'single':
            def cb(data: bytes, info: dict, _name: str = name) -> None:
                put(_name, data, time.time_ns(), info.get('source_timestamp'))
        else:
            # this rclpy's EventsExecutor fails on message-info callbacks: no publish time
            def cb(data: bytes, _name: str = name) -> None:
                put(_name, data, time.time_ns())

        def matched(info, _name: str = name) -> None:
            # (current_count_change reads 0 in this rmw: compare with the last count)
            if info.current_count != self.matched.get(_name, 0):
                self.matched[_name] = info.current_count
                self.get_logger().info(f'{info.current_count} publisher(s) on {_name} '
                                       '(matched)')

        def lost(info, _name: str = name) -> None:
            self.lost[_name] = self.lost.get(_name, 0) + info.total_count_change
            self.get_logger().warning(f'{_name}: {info.total_count_change} message(s) lost '
                                      'before the recorder took them',
                                      throttle_duration_sec=1.0)

        # QoS event handlers only with the SingleThreadedExecutor: this rclpy's EventsExecutor
        # can deadlock in the event handler's take_data (seen when publishers go away)
        kw = {}
        if self.executor_kind == 'single':
            kw['event_callbacks'] = SubscriptionEventCallbacks(matched=matched,
                                                               message_lost=lost)
        self._subs[name] = self.create_subscription(msg_type, name, cb, qos, raw=True, **kw)
        if not known:
            self.get_logger().info(f'recording {name} [{type_name}]')

    # -- controller parameter snapshot -----------------------------------------------------

    def _maybe_snapshot(self) -> None:
        """Poll the snapshot (each discovery period, and when an answer comes): list the
        controller's parameters, then get them. Each request is resent while unanswered (a
        client made when the controller appears can lose its first answer)."""
        ns, _, name = self.controller.rpartition('/')
        present = (name, ns or '/') in self.get_node_names_and_namespaces()
        if self._snapshot_call is None:
            if not present:
                return
            if self._list_cli is None:
                self._list_cli = self.create_client(ListParameters,
                                                    f'{self.controller}/list_parameters')
                self._get_cli = self.create_client(GetParameters,
                                                   f'{self.controller}/get_parameters')
            if not (self._list_cli.service_is_ready() and self._get_cli.service_is_ready()):
                return
            self._snapshot_state = 'list'
            self._snapshot_call = ResentCall(self._list_cli, ListParameters.Request(),
                                             on_answer=self._maybe_snapshot)
            return
        call = self._snapshot_call
        if not call.done():
            if not present:               # gone in the middle: start again when it is back
                call.cancel()
                self._snapshot_call, self._snapshot_state = None, 'wait'
            return
        self._snapshot_call = None
        try:
            res = call.result()
            if self._snapshot_state == 'list':
                names = list(res.result.names)
            else:
                values = list(res.values)
        except Exception:  # noqa: BLE001 - the controller went away; again on the next poll
            self._snapshot_state = 'wait'
            return
        if self._snapshot_state == 'list':
            self._snapshot_state = 'get'
            self._snapshot_call = ResentCall(self._get_cli, GetParameters.Request(names=names),
                                             on_answer=self._maybe_snapshot)
            return
        self._write_snapshot(list(call.request.names), values)

    def _write_snapshot(self, names: list[str], values: list) -> None:
        from rcl_interfaces.msg import Parameter

        ev = ParameterEvent(node=self.controller)
        ev.stamp = self.get_clock().now().to_msg()
        ev.new_parameters = [Parameter(name=n, value=v)
                             for n, v in zip(names, values, strict=False)]
        self.writer.add_topic('/parameter_events', 'rcl_interfaces/msg/ParameterEvent')
        data = trim_cdr('rcl_interfaces/msg/ParameterEvent', serialize_message(ev))
        self.writer.put('/parameter_events', data, time.time_ns())
        self._snapshot_state = 'done'
        self.get_logger().info(f'recorded the {len(names)} parameters of {self.controller}')

    # -- health ----------------------------------------------------------------------------

    def _health(self) -> tuple[int, str, dict]:
        """``/diagnostics``: ERROR once the bag cannot be written, WARN when messages were
        dropped or reported lost since the previous report or the disk is nearly full."""
        w = self.writer
        written, dropped = (w.written, w.dropped) if w is not None else (0, 0)
        lost = sum(self.lost.values())
        try:
            free = shutil.disk_usage(self.output if self.output.exists()
                                     else self.output.parent).free
        except OSError:
            free = -1
        losses = dropped + lost
        values = {'output': str(self.output), 'messages_written': written,
                  'messages_dropped': dropped, 'messages_lost': lost,
                  'backlog': w.backlog() if w is not None else 0,
                  'topics': len(self._subs), 'disk_free_bytes': free}
        if self.failed or w is None:
            return ERROR, (w.error if w is not None and w.error else 'not recording'), values
        level, what = OK, 'recording'
        if losses > self._losses_reported:
            level, what = WARN, f'{losses - self._losses_reported} messages dropped or lost'
        elif 0 <= free < DISK_LOW_BYTES:
            level, what = WARN, f'disk nearly full: {free / 1e6:.0f} MB free'
        self._losses_reported = losses
        return level, what, values

    # -- faults ----------------------------------------------------------------------------

    def _check_writer(self) -> None:
        if self.writer is not None and self.writer.failed.is_set() and not self.failed:
            self._stop(self.writer.error or 'bag write failed')

    def _stop(self, reason: str) -> None:
        self.failed = True
        self.exit_code = 1
        self.get_logger().error(reason)
        for sub in self._subs.values():
            if sub is not None:
                self.destroy_subscription(sub)
        self._subs.clear()

    def close(self) -> bool:
        """Close the bag; returns False if it could not be completed."""
        if self.writer is None:
            return False
        ok = self.writer.close()
        if not ok and self.writer.error:
            self.get_logger().error(self.writer.error)
        if ok:
            lost = sum(self.lost.values())
            self.get_logger().info(
                f'bag closed: {self.output} ({self.writer.written} messages, '
                f'{self.writer.dropped} dropped, {lost} reported lost by the middleware)')
        return ok


def _serve(node: RecorderNode, executor, stop) -> None:
    """Spin until SIGINT/SIGTERM (or a write failure), then drain: keep taking messages until
    none came for ``drain_quiet`` s, at most ``drain_max`` s. A run that has ended (a paused
    lockstep plant) is quiet at once, so what was in flight (a sample a reliable writer is
    still repairing) is in the bag without a fixed wait; a loop still running ends at
    ``drain_max``."""
    spin(node, executor, stop, until=lambda n: n.failed)
    if node.failed or node.writer is None or not rclpy.ok(context=node.context):
        return
    quiet = float(node.get_parameter('drain_quiet').value)
    end = time.monotonic() + float(node.get_parameter('drain_max').value)
    seen, last = node.writer.queued, time.monotonic()
    while not node.failed and rclpy.ok(context=node.context):
        now = time.monotonic()
        if now >= end or now - last >= quiet:
            break
        executor.spin_once(timeout_sec=min(0.02, quiet))
        if node.writer.queued != seen:
            seen, last = node.writer.queued, time.monotonic()


def _finish(node: RecorderNode) -> int:
    """Complete the bag after the node left the executor (no message is taken any more)."""
    return 1 if not node.close() or node.failed else 0


def main(args: list[str] | None = None) -> None:
    import faulthandler
    import signal

    faulthandler.register(signal.SIGUSR1)   # `kill -USR1 PID` prints every thread's stack
    from pmsm_common.exits import exit_now

    exit_now(run_node(RecorderNode, 'recorder', args, serve=_serve, finish=_finish))


if __name__ == '__main__':
    main()
