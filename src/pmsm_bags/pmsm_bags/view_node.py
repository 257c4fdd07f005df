"""Node ``view``: the live view of the graph, a Foxglove WebSocket server (foxglove-sdk).

Serves ``ws://<host>:<port>`` (default ``127.0.0.1:8765``: this machine only, on the port the
Foxglove app opens by default; ``host: 0.0.0.0`` serves every interface). Clients speak the
Foxglove WebSocket protocol (subprotocol ``foxglove.sdk.v1``): the Foxglove app (Open
connection -> Foxglove WebSocket) or any other client of it. ``port: 0`` takes a free port;
the start line says which (``serving ws://HOST:PORT``).

Channels, advertised from the start:

* every topic of the graph: the ``topics`` parameter (types in :data:`VIEW_TYPES`), and with
  ``serve_all_pmsm`` every other topic under the node's namespace once it appears on the graph
  (polled every ``discovery_period`` s). Channel = the topic's name, schema = the type's full
  ``ros2msg`` definition (:func:`pmsm_bags.bag.message_definition`, the text a bag's MCAP
  schema holds), message encoding ``cdr``: each message is the CDR bytes as the subscription
  took them (``raw=True``), never deserialized on the way. Log time = receive time.
* ``~/gains`` (JSON, e.g. ``/pmsm/view/gains``): the controller's gains from each message of
  ``controller_state`` (its ``~/state``, a Float64MultiArray whose fields are named in
  ``layout.dim[0].label``): :data:`GAIN_FIELDS`, ``t`` the sample time [s], ``kp_eff`` ... the
  effective gains (eq. 7, Kp Kp1 ...) and ``kp1`` ... the fuzzy tuner's multipliers.
* ``~/acs_progress`` (JSON): the tuner's report after each ACS iteration (``tuner_progress``,
  JSON text in a std_msgs/String): :data:`PROGRESS_FIELDS`.

Cost, what the loop pays for a client: one publish every N samples on its thread, and a
reader of that twin.

* Decimated at the source: a loop topic ``T`` whose nodes publish a twin ``T/view``
  (:mod:`pmsm_common.ros_view_tap`: every N-th message at their ``view_rate_hz``, only while
  read) is read from the twin, so the loop's writers send the view nothing at the loop rate;
  a topic without one (a replayed bag, a foreign publisher, twins off) is read itself. The
  channel keeps the topic's name; a twin is no channel of its own.
* A topic is subscribed only while a client is subscribed to a channel it feeds (checked every
  :data:`SYNC_PERIOD` s), so with no client the view takes no message at all.
* Decimated to what a client can plot: each channel sends at most ``max_rate_hz`` messages a
  second (default 100, a token bucket of :data:`BURST` messages: a topic slower than that,
  bursts included, comes through whole; a 1 kHz one sends its newest sample every
  1/``max_rate_hz`` s). Log time = the middleware's receive time of the message sent.
* Off the loop's path: the view's readers belong to a node of their own (``<name>_reader``,
  no executor, no callbacks, not renamed by ``__node:=``); one sender thread
  (:class:`_Sender`) takes from them every 1/``max_rate_hz`` s, decodes and encodes
  (``~/gains``, ``~/acs_progress``) and hands the bytes to the server. No callback runs per
  loop message: a reader that had more than it could send :data:`CROWDED_TICKS` periods in a
  row keeps its newest message only (one take a period), an empty one is looked at after up
  to :data:`IDLE_TICKS` periods, and with no client the thread wakes every
  :data:`SYNC_PERIOD` s.
* Drop rather than queue: the readers are best effort, keep last :data:`BURST` (the latched
  status topics: transient local, depth 1), so the loop's writers never wait for the view or
  resend to it, and what the view does not take in time is overwritten; a slow client loses
  the oldest frames of its queue in the server (foxglove-sdk's per-client backlog).

Bad input: a port in use or a host that cannot be bound gives one line and exit code 2.
"""

from __future__ import annotations

import importlib
import json
import math
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import foxglove
from pmsm_common.params import Param, ParamSet
from pmsm_common.ros_runtime import declare_parameters, executor_param, run_node
from pmsm_common.ros_view_tap import is_view_topic, view_topic
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64MultiArray, String

from pmsm_bags.bag import KNOWN_TYPES, LATCHED_TOPICS, BagError, message_definition

__all__ = ['PARAMS', 'VIEW_TYPES', 'GAIN_FIELDS', 'PROGRESS_FIELDS', 'ViewNode', 'main']

VIEW_TYPES: dict[str, str] = {
    **{t: ty for t, ty in KNOWN_TYPES.items() if t != '/clock'},
    '/pmsm/sim_plant/applied_load': 'std_msgs/msg/Float64',
    '/pmsm/daq_bridge/applied_voltage': 'std_msgs/msg/Float64',
    '/pmsm/acs_tuner/progress': 'std_msgs/msg/String',
}
"""The graph's topics the view serves from the start, with their types (the recorder's known
topics but ``/clock``, the simulated time of a lockstep plant, a second 1 kHz stream that says
nothing ``speed``'s stamps do not: add it to ``topics`` to serve it)."""
GAIN_FIELDS = ('t', 'kp_eff', 'ki_eff', 'kd_eff', 'kp1', 'ki1', 'kd1')
"""Fields of ``~/gains``: the same names as in the controller's ``~/state``."""
PROGRESS_FIELDS = ('iteration', 'iterations', 'best_cost', 'iteration_best',
                   'iteration_median', 'evaluations', 'seconds')
"""Fields of ``~/acs_progress``: those of the tuner's ``~/progress``."""
SYNC_PERIOD = 0.05
"""How often the subscriptions follow the clients' [s]."""
BURST = 10
"""Messages a channel may send at once after a quiet spell (its token bucket's depth), and its
reader's history."""
IDLE_TICKS = 8
"""A source whose reader was empty is looked at again after 1, 2, 4 ... at most this many
periods (a quiet topic costs the sender little; its messages wait in the reader)."""
CROWDED_TICKS = 10
"""Periods in a row in which a source had more than it could send: from then on its reader
keeps the newest message only (``NEWEST_QOS``): one take a period instead of :data:`BURST`."""
VIEW_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=BURST,
                      reliability=ReliabilityPolicy.BEST_EFFORT)
"""The view's readers of the graph's topics: best effort (the loop's reliable writers never
wait for the view nor resend to it), the newest :data:`BURST` messages kept."""
NEWEST_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.BEST_EFFORT)
"""The reader of a source faster than the view sends (a 1 kHz loop topic)."""
LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)

PARAMS = ParamSet([
    Param('host', '127.0.0.1', 'address to serve on (127.0.0.1: this machine only; 0.0.0.0: '
          'every interface)', read_only=True,
          check=lambda v: None if v.strip() else 'host must not be empty'),
    Param('port', 8765, 'WebSocket port (0: any free port, given in the start line)', 0,
          65535, read_only=True),
    Param('topics', list(VIEW_TYPES), 'topics served from the start (absolute names)',
          read_only=True),
    Param('serve_all_pmsm', True, 'also serve every other topic under the namespace once it '
          'appears', read_only=True),
    Param('discovery_period', 0.5, 'graph poll for new topics [s]', 0.05, 60.0,
          read_only=True),
    Param('controller_state', '/pmsm/fstpid_controller/state', "the controller's ~/state, "
          'source of ~/gains', read_only=True),
    Param('tuner_progress', '/pmsm/acs_tuner/progress', "the tuner's ~/progress, source of "
          '~/acs_progress', read_only=True),
    Param('max_rate_hz', 100.0, 'most messages a second a channel sends (the newest since the '
          'last; the recorder keeps every message)', 1.0, 1000.0, read_only=True),
    executor_param('events'),
])
"""The node's parameters (config/view.yaml holds their defaults)."""

_NUMBER = {'type': ['number', 'null']}
GAINS_SCHEMA = {'title': 'pmsm.ViewGains', 'type': 'object',
                'properties': {f: dict(_NUMBER) for f in GAIN_FIELDS}}
PROGRESS_SCHEMA = {'title': 'pmsm.AcsProgress', 'type': 'object',
                   'properties': {f: dict(_NUMBER) for f in PROGRESS_FIELDS}}

Handler = Callable[[bytes, int], None]
"""A channel's writer: ``(CDR bytes of the message, its receive time [ns])``."""


@dataclass
class _Source:
    """A ROS topic, the channels it feeds (``outputs``: channel -> handler) and its reader
    (``sub``, while a client wants one of them, keeping ``depth`` messages); ``tokens``: what
    it may send now; ``crowded``: periods in a row it had more than that; ``wait``, ``skip``:
    periods between looks at its reader, periods left until the next one."""

    name: str
    type_name: str
    msg_class: type
    outputs: list[tuple[foxglove.Channel, Handler]] = field(default_factory=list)
    topic: str = ''                 # the topic read: ``name`` or its decimated twin
    active: tuple[Handler, ...] = ()
    sub: object = None
    old: object = None              # the reader sub replaces, kept until sub delivers
    handled_ns: int = -1            # newest source stamp taken while old and sub overlap
    depth: int = BURST
    tokens: float = float(BURST)
    crowded: int = 0
    wait: int = 0
    skip: int = 0


def _take(sub, msg_class: type, depth: int) -> list:
    """Up to ``depth`` raw messages ``(data, info)`` a reader holds, oldest first."""
    got = []
    with sub.handle:
        for _ in range(depth):
            m = sub.handle.take_message(msg_class, True)
            if m is None:
                break
            got.append(m)
    return got


def _message_class(type_name: str) -> type:
    pkg, _, cls = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), cls)


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


_U32 = struct.Struct('<I')


def _multi_array(data: bytes) -> tuple[str, tuple[float, ...]]:
    """(label of the first dimension, data) of a std_msgs/Float64MultiArray in CDR, read
    straight from the bytes (plain little-endian CDR, what Fast DDS sends) instead of building
    the message; any other encoding through :func:`rclpy.serialization.deserialize_message`."""
    if data[:2] == b'\x00\x01':              # PLAIN_CDR, little endian; aligned from byte 4
        try:
            def align(p: int, n: int) -> int:
                return 4 + (p - 4 + n - 1) // n * n

            (ndim,), p, label = _U32.unpack_from(data, 4), 8, ''
            for i in range(ndim):
                (ln,) = _U32.unpack_from(data, p)          # length with its NUL
                if i == 0:
                    label = data[p + 4:p + 3 + ln].decode()
                p = align(p + 4 + ln, 4) + 8               # size, stride
            p = align(p, 4) + 4                            # data_offset
            (n,) = _U32.unpack_from(data, p)
            p = align(p + 4, 8)
            if p + 8 * n <= len(data):
                return label, struct.unpack_from(f'<{n}d', data, p)
        except (struct.error, UnicodeDecodeError):
            pass
    msg = deserialize_message(data, Float64MultiArray)
    return (msg.layout.dim[0].label if msg.layout.dim else ''), tuple(msg.data)


def _never(_data) -> None:
    """The readers' callback: never called (no executor spins their node)."""


class _Listener:
    """Logs the clients' subscriptions (called from the server's threads)."""

    def __init__(self, logger) -> None:
        self.logger = logger

    def on_subscribe(self, client, channel) -> None:
        self.logger.info(f'client {client.id} subscribed to {channel.topic}')

    def on_unsubscribe(self, client, channel) -> None:
        self.logger.info(f'client {client.id} left {channel.topic}')


class _Sender(threading.Thread):
    """The view's reader side, on a thread of its own: every ``1 / rate`` s it takes what the
    readers hold and sends the newest of each source within its token bucket (``rate`` tokens
    a second, at most :data:`BURST`); every :data:`SYNC_PERIOD` s the readers follow the
    clients (``view._sync``). A tick that comes late is not made up for: its messages are
    the newest ones then, the others dropped."""

    def __init__(self, view: ViewNode, rate: float) -> None:
        super().__init__(name='view_sender', daemon=True)
        self.view, self.period = view, 1.0 / rate
        self.stop = threading.Event()

    def run(self) -> None:
        view = self.view
        last = next_sync = time.monotonic()
        t_next = last + self.period
        while not self.stop.is_set():
            now = time.monotonic()
            busy = True
            try:
                if now >= next_sync:
                    view._sync()
                    next_sync = now + SYNC_PERIOD
                busy = view._send((now - last) / self.period)
            except Exception as exc:  # noqa: BLE001 - the view stays up, the loop unaffected
                view.get_logger().error(f'sender: {type(exc).__name__}: {exc}',
                                        throttle_duration_sec=5.0)
            last = now
            # no reader (no client): nothing to send until the next look at the clients
            t_next = max(t_next + self.period, now + 0.2 * self.period) if busy else next_sync
            self.stop.wait(max(0.0, t_next - time.monotonic()))


class ViewNode(Node):
    """The live view; see the module docstring. ``**kwargs`` go to :class:`rclpy.node.Node`."""

    def __init__(self, node_name: str = 'view', **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self.params = p = declare_parameters(self, PARAMS)
        self.host, port = str(p['host']).strip(), int(p['port'])
        self._ctx = foxglove.Context()
        try:
            self.server = foxglove.start_server(
                name=f'pmsm {self.get_fully_qualified_name()}', host=self.host, port=port,
                context=self._ctx, server_listener=_Listener(self.get_logger()))
        except RuntimeError as exc:
            why = str(exc).split('Failed to bind port: ', 1)[-1].split(' (os error')[0]
            raise ValueError(f'cannot serve on ws://{self.host}:{port}: {why}') from None
        self.port = int(self.server.port)
        self.sources: dict[str, _Source] = {}
        self._lock = threading.Lock()       # sources and their outputs (discovery, sender)
        self._reading: list[_Source] = []   # the sources with a reader (the sender's)
        self._served: set[str] = set()      # topics with a raw channel
        self._refused: set[str] = set()
        self._gain_index: tuple[str, list[int]] = ('', [])
        ns = self.get_namespace().rstrip('/')
        self._prefix = ns + '/' if ns else '/'
        self.serve_all = bool(p['serve_all_pmsm'])
        for t in p['topics']:
            if t:
                name = self.resolve_topic_name(t)
                self._serve(name, VIEW_TYPES.get(name))
        self.gains = self._derived('~/gains', GAINS_SCHEMA, p['controller_state'],
                                   'std_msgs/msg/Float64MultiArray', self._on_state)
        self.progress = self._derived('~/acs_progress', PROGRESS_SCHEMA, p['tuner_progress'],
                                      'std_msgs/msg/String', self._on_progress)
        self._discover()
        self.create_timer(float(p['discovery_period']), self._discover)
        # the readers: a node no executor spins (its subscriptions are taken by the sender)
        self._reader = Node(f'{self.get_name()}_reader', namespace=self.get_namespace(),
                            context=self.context, use_global_arguments=False,
                            enable_rosout=False, start_parameter_services=False)
        self.max_rate = float(p['max_rate_hz'])
        self._sender = _Sender(self, self.max_rate)
        self._sender.start()
        self.get_logger().info(
            f'serving ws://{self.host}:{self.port} ({len(self.channels())} channels, at most '
            f'{self.max_rate:g} messages/s each); in Foxglove: Open connection -> Foxglove '
            'WebSocket')

    # -- channels ----------------------------------------------------------------------------

    def channels(self) -> list[str]:
        """The topics of every channel advertised now."""
        with self._lock:
            return sorted({ch.topic() for s in self.sources.values() for ch, _ in s.outputs})

    def _source(self, name: str, type_name: str) -> _Source | None:
        s = self.sources.get(name)
        if s is not None:
            return s
        try:
            s = _Source(name, type_name, _message_class(type_name))
        except (ValueError, ImportError, AttributeError):
            if name not in self._refused:
                self._refused.add(name)
                self.get_logger().warning(f'cannot serve {name}: unknown type {type_name}')
            return None
        with self._lock:
            self.sources[name] = s
        return s

    def _serve(self, name: str, type_name: str | None) -> None:
        """Advertise ``name`` as a raw CDR channel (once its type is known)."""
        if type_name is None or name in self._served or name in self._refused:
            return
        s = self._source(name, type_name)
        if s is None:
            return
        try:
            schema = message_definition(type_name)
        except BagError as exc:
            self._refused.add(name)
            self.get_logger().warning(f'cannot serve {name}: {exc}')
            return
        ch = foxglove.Channel(name, message_encoding='cdr', context=self._ctx,
                              schema=foxglove.Schema(name=type_name, encoding='ros2msg',
                                                     data=schema.encode()))

        def forward(data: bytes, log_time: int, _log=ch.base.log) -> None:
            _log(data, log_time, None)

        with self._lock:
            s.outputs.append((ch, forward))
        self._served.add(name)

    def _derived(self, channel: str, schema: dict, source: str, type_name: str,
                 handler: Handler) -> foxglove.Channel:
        name = self.resolve_topic_name(channel)
        ch = foxglove.Channel(name, schema=schema, context=self._ctx)
        if source:
            s = self._source(self.resolve_topic_name(source), type_name)
            if s is not None:
                with self._lock:
                    s.outputs.append((ch, handler))
        return ch

    def _discover(self) -> None:
        if not self.serve_all:
            return
        for name, types in self.get_topic_names_and_types():
            if (types and name.startswith(self._prefix) and name not in self._served
                    and not is_view_topic(name)):       # a twin feeds its topic's channel
                self._serve(name, types[0])

    # -- the sender thread: readers follow the clients, decimated sending -------------------

    def _sources(self) -> list[tuple[_Source, list]]:
        with self._lock:
            return [(s, list(s.outputs)) for s in self.sources.values()]

    def _sync(self) -> None:
        """The readers follow the clients; :attr:`_reading` lists the sources read now."""
        for s, outputs in self._sources():
            active = tuple(h for ch, h in outputs if ch.has_sinks())
            s.active = active
            if active:
                want = self._topic_of(s)
                if s.sub is not None and want != s.topic:
                    self._unsubscribe(s)        # a twin came or went: read the other
                if s.sub is None:
                    latched = s.name in LATCHED_TOPICS
                    s.depth = 1 if latched else BURST
                    s.tokens, s.crowded, s.wait, s.skip = float(BURST), 0, 0, 0
                    s.topic = want
                    s.sub = self._reader.create_subscription(
                        s.msg_class, want, _never, LATCHED_QOS if latched else VIEW_QOS,
                        raw=True)
                    self.get_logger().info(f'subscribed {s.name}' + (
                        f' (its decimated twin {want})' if want != s.name else ''))
            elif s.sub is not None:
                self._unsubscribe(s)
                self.get_logger().info(f'unsubscribed {s.name} (no client)')
        self._reading = [s for s, _ in self._sources() if s.sub is not None and s.active]

    def _topic_of(self, s: _Source) -> str:
        """The topic to read for ``s``: its decimated twin while one has a publisher
        (``pmsm_common.ros_view_tap``: the loop's writers then send the view nothing at the loop
        rate), else the topic itself (a bag replayed, a foreign publisher, twins off)."""
        if s.name in LATCHED_TOPICS:
            return s.name
        twin = view_topic(s.name)
        return twin if self._reader.count_publishers(twin) > 0 else s.name

    def _unsubscribe(self, s: _Source) -> None:
        self._reader.destroy_subscription(s.sub)
        s.sub = None
        if s.old is not None:
            self._reader.destroy_subscription(s.old)
            s.old = None

    def _send(self, ticks: float) -> bool:
        """Each source read: take what its reader holds, send the newest within its tokens
        (``ticks`` periods of tokens added since the last call). False: no source read."""
        for s in self._reading:
            sub, active = s.sub, s.active
            s.tokens = min(float(BURST), s.tokens + ticks)
            if s.skip > 0:
                s.skip -= 1
                continue
            if s.tokens < 1.0:
                # nothing may go out now: the messages stay in the reader (its newest kept)
                # for the next period; taken now they were dropped, and a source's last
                # message with them, for good
                continue
            got = _take(sub, s.msg_class, s.depth)
            if s.old is not None:
                got = self._overlap(s, got)
            n = min(len(got), int(s.tokens))
            s.tokens -= n
            for data, info in got[len(got) - n:]:
                t = int(info['received_timestamp'])
                for h in active:
                    h(data, t)
            s.wait = 0 if got else min(IDLE_TICKS, 2 * s.wait or 1)
            s.skip = s.wait
            s.crowded = s.crowded + 1 if len(got) > n else 0
            if s.crowded >= CROWDED_TICKS and s.depth > 1:
                self._newest_only(s)
        return bool(self._reading)

    def _newest_only(self, s: _Source) -> None:
        """The reader of ``s`` from now on keeps its newest message only. The new reader
        gets nothing until it has matched the topic's writers (under load that takes a
        while): the old one is read beside it until the new one delivers (:meth:`_overlap`),
        so no message falls into the gap; a source's last message published meanwhile was
        lost when the old reader went at once."""
        s.old = s.sub
        s.handled_ns = -1
        s.sub = self._reader.create_subscription(s.msg_class, s.topic, _never, NEWEST_QOS,
                                                 raw=True)
        s.depth = 1
        self.get_logger().info(f'{s.name}: faster than {self.max_rate:g}/s, its newest '
                               'message only')

    def _overlap(self, s: _Source, got: list) -> list:
        """While the old reader of ``s`` is kept: what it holds and what the new one took
        (``got``), each message once (both readers may hold it; by source stamp, in order),
        none taken before. Once the new reader delivers, the old one goes."""
        merged = _take(s.old, s.msg_class, BURST) + got
        if got:
            self._reader.destroy_subscription(s.old)
            s.old = None
        out, seen = [], set()
        for data, info in sorted(merged, key=lambda m: int(m[1]['source_timestamp'])):
            stamp = int(info['source_timestamp'])
            key = (stamp, bytes(data))
            if stamp <= s.handled_ns or key in seen:
                continue
            seen.add(key)
            out.append((data, info))
        if out:
            s.handled_ns = max(s.handled_ns, int(out[-1][1]['source_timestamp']))
        return out


    # -- derived channels --------------------------------------------------------------------

    def _on_state(self, data: bytes, log_time: int) -> None:
        label, values = _multi_array(data)
        if label != self._gain_index[0]:
            names = label.split(',')
            idx = [names.index(f) if f in names else -1 for f in GAIN_FIELDS]
            self._gain_index = (label, idx)
            if -1 in idx:
                missing = [f for f, i in zip(GAIN_FIELDS, idx, strict=True) if i < 0]
                self.get_logger().warning(f'controller state without {missing}')
        n = len(values)
        out = {f: (_finite(float(values[i])) if 0 <= i < n else None)
               for f, i in zip(GAIN_FIELDS, self._gain_index[1], strict=True)}
        self.gains.log(json.dumps(out).encode(), log_time=log_time)

    def _on_progress(self, data: bytes, log_time: int) -> None:
        text = deserialize_message(data, String).data
        try:
            entry = json.loads(text)
        except ValueError:
            self.get_logger().warning('tuner progress that is not JSON: skipped',
                                      throttle_duration_sec=5.0)
            return
        if not isinstance(entry, dict):
            return
        out = {f: entry.get(f) for f in PROGRESS_FIELDS}
        self.progress.log(json.dumps(out).encode(), log_time=log_time)

    def destroy_node(self) -> None:
        sender = getattr(self, '_sender', None)
        if sender is not None:
            sender.stop.set()
            sender.join(5.0)
            self._sender = None
            self._reader.destroy_node()
        server = getattr(self, 'server', None)
        if server is not None:
            server.stop()
            self.server = None
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Entry point (``ros2 run pmsm_bags view``)."""
    foxglove.set_log_level('WARNING')       # the server's warnings (a slow client) in the log
    from pmsm_common.exits import exit_now

    exit_now(run_node(ViewNode, 'view', args))


if __name__ == '__main__':
    main()
