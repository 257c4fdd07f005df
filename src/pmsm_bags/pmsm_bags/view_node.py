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

Cost: a topic is subscribed only while a client is subscribed to a channel it feeds (checked
every :data:`SYNC_PERIOD` s), so with no client the view takes no message at all. The
subscriptions use the loop's QoS (``pmsm_common.ros_runtime.LOOP_QOS``; the latched status
topics transient local, depth 1): the loop's publishers serve the view like any other reader,
and a view that falls behind loses samples at its depth of 10, never holding the loop back.

Bad input: a port in use or a host that cannot be bound gives one line and exit code 2.
"""

from __future__ import annotations

import importlib
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import foxglove
from pmsm_common.params import Param, ParamSet
from pmsm_common.ros_runtime import LOOP_QOS, declare_parameters, executor_param, run_node
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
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
    executor_param('events'),
])
"""The node's parameters (config/view.yaml holds their defaults)."""

_NUMBER = {'type': ['number', 'null']}
GAINS_SCHEMA = {'title': 'pmsm.ViewGains', 'type': 'object',
                'properties': {f: dict(_NUMBER) for f in GAIN_FIELDS}}
PROGRESS_SCHEMA = {'title': 'pmsm.AcsProgress', 'type': 'object',
                   'properties': {f: dict(_NUMBER) for f in PROGRESS_FIELDS}}

Handler = Callable[[bytes], None]


@dataclass
class _Source:
    """A ROS topic and the channels it feeds (``outputs``: channel -> handler)."""

    name: str
    type_name: str
    msg_class: type
    outputs: list[tuple[foxglove.Channel, Handler]] = field(default_factory=list)
    active: tuple[Handler, ...] = ()
    sub: object = None


def _message_class(type_name: str) -> type:
    pkg, _, cls = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), cls)


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


class _Listener:
    """Logs the clients' subscriptions (called from the server's threads)."""

    def __init__(self, logger) -> None:
        self.logger = logger

    def on_subscribe(self, client, channel) -> None:
        self.logger.info(f'client {client.id} subscribed to {channel.topic}')

    def on_unsubscribe(self, client, channel) -> None:
        self.logger.info(f'client {client.id} left {channel.topic}')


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
        self.create_timer(SYNC_PERIOD, self._sync)
        self.get_logger().info(
            f'serving ws://{self.host}:{self.port} ({len(self.channels())} channels); in '
            'Foxglove: Open connection -> Foxglove WebSocket')

    # -- channels ----------------------------------------------------------------------------

    def channels(self) -> list[str]:
        """The topics of every channel advertised now."""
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

        def forward(data: bytes, _log=ch.base.log) -> None:
            _log(data, None, None)          # log time: now, taken by the SDK

        s.outputs.append((ch, forward))
        self._served.add(name)

    def _derived(self, channel: str, schema: dict, source: str, type_name: str,
                 handler: Handler) -> foxglove.Channel:
        name = self.resolve_topic_name(channel)
        ch = foxglove.Channel(name, schema=schema, context=self._ctx)
        if source:
            s = self._source(self.resolve_topic_name(source), type_name)
            if s is not None:
                s.outputs.append((ch, handler))
        return ch

    def _discover(self) -> None:
        if not self.serve_all:
            return
        for name, types in self.get_topic_names_and_types():
            if types and name.startswith(self._prefix) and name not in self._served:
                self._serve(name, types[0])

    # -- subscriptions follow the clients ----------------------------------------------------

    def _sync(self) -> None:
        for s in self.sources.values():
            active = tuple(h for ch, h in s.outputs if ch.has_sinks())
            s.active = active
            if active and s.sub is None:
                qos = LATCHED_QOS if s.name in LATCHED_TOPICS else LOOP_QOS

                def cb(data: bytes, _s: _Source = s) -> None:
                    for h in _s.active:
                        h(data)

                s.sub = self.create_subscription(s.msg_class, s.name, cb, qos, raw=True)
                self.get_logger().info(f'subscribed {s.name}')
            elif not active and s.sub is not None:
                self.destroy_subscription(s.sub)
                s.sub = None
                self.get_logger().info(f'unsubscribed {s.name} (no client)')

    # -- derived channels --------------------------------------------------------------------

    def _on_state(self, data: bytes) -> None:
        msg = deserialize_message(data, Float64MultiArray)
        label = msg.layout.dim[0].label if msg.layout.dim else ''
        if label != self._gain_index[0]:
            names = label.split(',')
            idx = [names.index(f) if f in names else -1 for f in GAIN_FIELDS]
            self._gain_index = (label, idx)
            if -1 in idx:
                missing = [f for f, i in zip(GAIN_FIELDS, idx, strict=True) if i < 0]
                self.get_logger().warning(f'controller state without {missing}')
        values = msg.data
        n = len(values)
        out = {f: (_finite(float(values[i])) if 0 <= i < n else None)
               for f, i in zip(GAIN_FIELDS, self._gain_index[1], strict=True)}
        self.gains.log(json.dumps(out).encode())

    def _on_progress(self, data: bytes) -> None:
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
        self.progress.log(json.dumps(out).encode())

    def destroy_node(self) -> None:
        server = getattr(self, 'server', None)
        if server is not None:
            server.stop()
            self.server = None
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Entry point (``ros2 run pmsm_bags view``)."""
    foxglove.set_log_level('WARNING')       # the server's warnings (a slow client) in the log
    raise SystemExit(run_node(ViewNode, 'view', args))


if __name__ == '__main__':
    main()
