"""The pmsm process's own small ROS node: readiness checks, service calls, parameter sets.

:class:`GraphClient` holds a private rclpy context and a single-threaded executor; every wait
spins that executor with a timeout (``spin_once(timeout_sec=...)``, never
``spin_until_future_complete``) and calls a ``guard`` between spins, so that a node process
dying mid-wait ends the wait at once (the supervisor's ``check`` raises).

:class:`ExperimentDriver` runs one experiment on the graph by the deterministic lockstep
protocol::

    plant paused -> set controller mode and gains -> reset plant and controller
    -> (the caller starts its recorder here)
    -> publish load and reference, wait for the plant's ~/applied_load to show the load and
       the controller's ~/state to show the reference
    -> pause_at = t_step (or the end) -> resume -> wait until the plant pauses itself
    -> publish the new load and reference, wait for both again -> pause_at = end -> resume
    -> wait until paused.

Each input is waited for on the node that takes it: the load and the resume reach the plant
on different endpoints (a topic, the parameter service), so without the echo a late load
could apply some samples after the resume (a plant without ``~/applied_load``, the drive,
takes no load torque).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable

import rclpy
from pmsm_common.ros_runtime import LOOP_QOS, RESEND_AFTER, ResentCall
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import GetParameters, SetParameters, SetParametersAtomically
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Float64, Float64MultiArray, String
from std_srvs.srv import Trigger

from .config import GraphError

__all__ = ['GraphClient', 'ExperimentDriver', 'ProgressLog', 'parameter_value']


def parameter_value(msg) -> object:
    """Python value of an ``rcl_interfaces/ParameterValue``."""
    t = msg.type
    return {
        ParameterType.PARAMETER_BOOL: lambda: msg.bool_value,
        ParameterType.PARAMETER_INTEGER: lambda: msg.integer_value,
        ParameterType.PARAMETER_DOUBLE: lambda: msg.double_value,
        ParameterType.PARAMETER_STRING: lambda: msg.string_value,
        ParameterType.PARAMETER_DOUBLE_ARRAY: lambda: list(msg.double_array_value),
        ParameterType.PARAMETER_INTEGER_ARRAY: lambda: list(msg.integer_array_value),
        ParameterType.PARAMETER_STRING_ARRAY: lambda: list(msg.string_array_value),
        ParameterType.PARAMETER_BOOL_ARRAY: lambda: list(msg.bool_array_value),
    }.get(t, lambda: None)()


def _coerce(value, ptype: int):
    """Match a Python value to a declared parameter type (ints given for doubles)."""
    if ptype == ParameterType.PARAMETER_DOUBLE and isinstance(value, int) \
            and not isinstance(value, bool):
        return float(value)
    if ptype == ParameterType.PARAMETER_DOUBLE_ARRAY and isinstance(value, (list, tuple)):
        return [float(v) for v in value]
    return value


class GraphClient:
    """A helper node ``pmsm_cli_<pid>`` in the graph's namespace.

    Parameters
    ----------
    namespace : str
    guard : callable, optional
        Called between spins while waiting; raise from it to abort a wait (the supervisor's
        ``check`` raises :class:`~pmsm_bringup.graph.NodeDied`).
    """

    def __init__(self, namespace: str = '/pmsm', guard: Callable[[], None] | None = None,
                 args: list[str] | None = None) -> None:
        import os

        self.namespace = namespace.rstrip('/') or '/'
        self.guard = guard or (lambda: None)
        self.context = Context()
        rclpy.init(context=self.context, args=args or [],
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = Node(f'pmsm_cli_{os.getpid()}', namespace=self.namespace,
                         context=self.context, start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._clients: dict = {}
        self._pubs: dict = {}

    # -- basics ---------------------------------------------------------------------------
    def full(self, name: str) -> str:
        return name if name.startswith('/') else f'{self.namespace}/{name}'

    def spin(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.guard()
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, deadline - time.monotonic())))

    def spin_until(self, predicate: Callable[[], bool], timeout: float, what: str) -> None:
        """Spin until ``predicate()``; raise :class:`GraphError` naming ``what`` on timeout."""
        deadline = time.monotonic() + timeout
        while not predicate():
            self.guard()
            if time.monotonic() > deadline:
                raise GraphError(f'timed out after {timeout:.0f} s waiting for {what}')
            self.executor.spin_once(timeout_sec=0.02)

    def close(self) -> None:
        try:
            self.executor.remove_node(self.node)
            self.node.destroy_node()
            self.executor.shutdown(timeout_sec=1.0)
        finally:
            rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> GraphClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- readiness ------------------------------------------------------------------------
    def missing(self, nodes: list[str], services: list[str]) -> list[str]:
        """Which of the given nodes (names in the namespace) and services are absent."""
        have_nodes = {(ns.rstrip('/') or '/', n)
                      for n, ns in self.node.get_node_names_and_namespaces()}
        have_srv = {n for n, _ in self.node.get_service_names_and_types()}
        out = [f'node {self.full(n)}' for n in nodes if (self.namespace, n) not in have_nodes]
        out += [f'service {self.full(s)}' for s in services if self.full(s) not in have_srv]
        return out

    def wait_ready(self, nodes: list[str], services: list[str], timeout: float) -> float:
        """Wait until every node and service is present; returns the seconds it took."""
        t0 = time.monotonic()
        last: list[str] = []

        def ok() -> bool:
            nonlocal last
            last = self.missing(nodes, services)
            return not last

        try:
            self.spin_until(ok, timeout, 'the graph')
        except GraphError as exc:
            raise GraphError(f'{exc}; still missing: {", ".join(last)}') from None
        return time.monotonic() - t0

    # -- services -------------------------------------------------------------------------
    def _client(self, srv_type, name: str):
        key = (srv_type, self.full(name))
        if key not in self._clients:
            self._clients[key] = self.node.create_client(srv_type, self.full(name))
        return self._clients[key]

    def call(self, srv_type, name: str, request, timeout: float = 10.0,
             resend: bool = False):
        """Call a service; raises :class:`GraphError` when it is absent or does not answer.

        ``resend``: an idempotent request (the parameter services), sent again while
        unanswered (:class:`pmsm_common.ros_runtime.ResentCall`)."""
        cli = self._client(srv_type, name)
        self.spin_until(cli.service_is_ready, min(timeout, 10.0), f'service {self.full(name)}')
        call = ResentCall(cli, request, RESEND_AFTER if resend else math.inf)
        try:
            self.spin_until(call.done, timeout, f'the answer of {self.full(name)}')
        except GraphError:
            call.cancel()
            raise
        try:
            return call.result()
        except Exception as exc:  # noqa: BLE001 - the future's failure, said as a graph error
            raise GraphError(f'{self.full(name)} failed: {exc}') from None

    def trigger(self, name: str, timeout: float = 10.0) -> tuple[bool, str]:
        """Call a std_srvs/Trigger service: ``(success, message)``."""
        r = self.call(Trigger, name, Trigger.Request(), timeout)
        return bool(r.success), str(r.message)

    # -- parameters -----------------------------------------------------------------------
    def get_parameters(self, node: str, names: list[str], timeout: float = 5.0) -> dict:
        """Current values (None where undeclared)."""
        req = GetParameters.Request(names=list(names))
        r = self.call(GetParameters, f'{node}/get_parameters', req, timeout, resend=True)
        return {n: parameter_value(v) for n, v in zip(names, r.values, strict=False)}

    def _types(self, node: str, names: list[str], timeout: float) -> dict:
        req = GetParameters.Request(names=list(names))
        r = self.call(GetParameters, f'{node}/get_parameters', req, timeout, resend=True)
        return {n: v.type for n, v in zip(names, r.values, strict=False)}

    def _msgs(self, node: str, values: dict, timeout: float) -> list[ParameterMsg]:
        types = self._types(node, list(values), timeout)
        out = []
        for k, v in values.items():
            out.append(Parameter(k, value=_coerce(v, types.get(k, 0))).to_parameter_msg())
        return out

    def set_parameters(self, node: str, values: dict, atomically: bool = True,
                       timeout: float = 5.0) -> None:
        """Set parameters of ``node``; raises :class:`GraphError` with the node's reason."""
        if not values:
            return
        msgs = self._msgs(node, values, timeout)
        if atomically:
            r = self.call(SetParametersAtomically, f'{node}/set_parameters_atomically',
                          SetParametersAtomically.Request(parameters=msgs), timeout,
                          resend=True)
            results = [r.result]
        else:
            r = self.call(SetParameters, f'{node}/set_parameters',
                          SetParameters.Request(parameters=msgs), timeout, resend=True)
            results = list(r.results)
        for res in results:
            if not res.successful:
                raise GraphError(f'{self.full(node)} refused {sorted(values)}: '
                                 f'{res.reason or "no reason given"}')

    # -- topics ---------------------------------------------------------------------------
    def publisher(self, topic: str):
        """The std_msgs/Float64 publisher of a loop topic (reliable, depth 10), made once."""
        if topic not in self._pubs:
            self._pubs[topic] = self.node.create_publisher(Float64, topic, LOOP_QOS)
        return self._pubs[topic]

    def publish(self, topic: str, value: float) -> None:
        """Publish one std_msgs/Float64 on a loop topic."""
        self.publisher(topic).publish(Float64(data=float(value)))

    def wait_subscribers(self, topic: str, count: int = 1, timeout: float = 10.0,
                         new: tuple[str, set] | None = None) -> None:
        """Wait until this node's writer of ``topic`` has matched every subscription of it the
        graph lists, at least ``count``; with ``new = (node, gids)`` also until that node has
        a subscription not among ``gids`` (:meth:`subscription_gids` before it started).

        A subscriber listed but not matched yet (a recorder started for a run) would not get
        what is published now: a reference published to a new recorder before the match is
        not in its bag, and the run does not replay."""
        pub = self.publisher(topic)
        full = self.full(topic)

        def matched() -> bool:
            if new is not None and not self.subscription_gids(topic, new[0]) - new[1]:
                return False
            return pub.get_subscription_count() >= max(count, self.node.count_subscribers(full))

        self.spin_until(matched, timeout, f'the subscribers of {full} to be matched'
                        + (f' (a new one of {new[0]} among them)' if new else ''))

    @property
    def published(self) -> list[str]:
        """The loop topics this node publishes (made by :meth:`publisher`)."""
        return list(self._pubs)

    def subscribers_of(self, topic: str) -> set[str]:
        """Names of the nodes subscribed to ``topic``."""
        return {i.node_name for i in self.node.get_subscriptions_info_by_topic(self.full(topic))}

    def subscription_gids(self, topic: str, node: str) -> set[tuple]:
        """Endpoint gids of ``node``'s subscriptions to ``topic`` (tells a restarted node's
        new subscription from the stale graph entry of its previous instance)."""
        return {tuple(i.endpoint_gid)
                for i in self.node.get_subscriptions_info_by_topic(self.full(topic))
                if i.node_name == node}

    def wait_node_gone(self, node: str, timeout: float = 5.0) -> bool:
        """Wait until ``node`` (in the namespace) has left the graph; False on timeout."""
        def gone() -> bool:
            return (node, self.namespace) not in {
                (n, ns.rstrip('/') or '/') for n, ns in self.node.get_node_names_and_namespaces()}

        try:
            self.spin_until(gone, timeout, f'{node} to leave the graph')
        except GraphError:
            return False
        return True


class ExperimentDriver:
    """Run one experiment on a lockstep (or wall-clock) graph; see the module docstring.

    Parameters
    ----------
    client : GraphClient
    plant, controller : str
        Node names.
    timeout : float [s]
        Longest time for one phase (wall clock).
    """

    def __init__(self, client: GraphClient, plant: str = 'sim_plant',
                 controller: str = 'fstpid_controller', timeout: float = 60.0) -> None:
        self.c = client
        self.plant = plant
        self.controller = controller
        self.timeout = timeout
        self.state_fields: list[str] = []
        self.last_state: dict | None = None
        self.applied_load: float | None = None
        self.c.node.create_subscription(Float64MultiArray, f'{controller}/state',
                                        self._on_state, LOOP_QOS)
        self._load_echo = self.c.node.create_subscription(
            Float64, f'{plant}/applied_load', self._on_load, LOOP_QOS)

    def _on_load(self, msg: Float64) -> None:
        self.applied_load = float(msg.data)

    def _on_state(self, msg: Float64MultiArray) -> None:
        if msg.layout.dim:
            self.state_fields = msg.layout.dim[0].label.split(',')
        if self.state_fields and len(msg.data) >= len(self.state_fields):
            self.last_state = dict(zip(self.state_fields, msg.data, strict=False))

    # -- plant ----------------------------------------------------------------------------
    def paused(self) -> bool:
        return bool(self.c.get_parameters(self.plant, ['paused'])['paused'])

    def pause(self) -> None:
        self.c.set_parameters(self.plant, {'paused': True})

    def wait_paused(self, timeout: float | None = None) -> None:
        timeout = timeout or self.timeout
        deadline = time.monotonic() + timeout
        while not self.paused():
            if time.monotonic() > deadline:
                raise GraphError(f'{self.plant} did not pause within {timeout:.0f} s')
            self.c.spin(0.02)

    def reset(self) -> None:
        for node in (self.plant, self.controller):
            ok, msg = self.c.trigger(f'{node}/reset')
            if not ok:
                raise GraphError(f'{node}/reset failed: {msg}')

    def send_inputs(self, reference: float, load: float | None) -> None:
        """Publish load torque and reference; wait until the plant's ~/applied_load shows
        the load (a plant that has that topic) and ~/state shows the reference."""
        if load is not None:
            self.c.wait_subscribers('load_torque', 1, 10.0)
            echo = self.c.node.count_publishers(self.c.full(f'{self.plant}/applied_load')) > 0
            if echo:
                self.c.spin_until(lambda: self._load_echo.get_publisher_count() > 0, 10.0,
                                  f'{self.plant}/applied_load to be matched')
                self.applied_load = None
            self.c.publish('load_torque', load)
            if echo:
                self.c.spin_until(
                    lambda: self.applied_load is not None and math.isclose(
                        self.applied_load, load, rel_tol=1e-12, abs_tol=1e-12), 10.0,
                    f'{self.plant}/applied_load to show {load:g} N m')
        self.c.wait_subscribers('speed_reference', 1, 10.0)
        self.last_state = None
        self.c.publish('speed_reference', reference)

        def shown() -> bool:
            s = self.last_state
            return s is not None and math.isclose(s.get('reference', math.nan), reference,
                                                  rel_tol=1e-12, abs_tol=1e-12)

        self.c.spin_until(shown, 10.0, f'{self.controller}/state to show the reference')

    def prepare(self, controller_params: dict) -> None:
        """Pause the plant, set the controller's parameters, reset plant and controller.

        The parameters are set before the reset and before a recorder starts, so that the
        law starts from its reset state under them and the recorder's parameter snapshot
        already holds them (no parameter event inside the recorded run).
        """
        self.pause()
        self.wait_paused(10.0)
        self.c.set_parameters(self.plant, {'pause_at': -1.0})
        self.c.set_parameters(self.controller, controller_params)
        self.reset()

    def drive(self, segments: list[tuple[float, float, float | None]], duration: float,
              progress: Callable[[str], None] | None = None) -> None:
        """Run the prepared experiment.

        Parameters
        ----------
        segments : list of (t_start [s], reference [rad/s], load [N m] or None)
            Piecewise-constant inputs; the first starts at 0.
        duration : float [s]
        """
        say = progress or (lambda s: None)
        for i, (t0, ref, load) in enumerate(segments):
            if i > 0:
                say(f'pause at {t0:.3f} s: reference {ref:.4g} rad/s, load {load}')
            self.send_inputs(ref, load)
            t_end = segments[i + 1][0] if i + 1 < len(segments) else duration
            # one request: a copy resent after the plant has paused itself at t_end (its
            # answer late on a loaded machine) resumes it only to pause it again at once; a
            # lone paused=False resent then ran the test on past its step
            self.c.set_parameters(self.plant, {'pause_at': float(t_end), 'paused': False})
            self.wait_paused()
        self.c.set_parameters(self.plant, {'pause_at': -1.0})

    def run(self, segments: list[tuple[float, float, float | None]], duration: float,
            controller_params: dict, progress: Callable[[str], None] | None = None) -> None:
        """:meth:`prepare` then :meth:`drive`."""
        self.prepare(controller_params)
        self.drive(segments, duration, progress)


class ProgressLog:
    """Collect the JSON entries of a ``std_msgs/String`` topic (the tuner's ``~/progress``: the
    ACS convergence history) on a :class:`GraphClient`'s node."""

    def __init__(self, client: GraphClient, topic: str) -> None:
        self.entries: list[dict] = []
        self.sub = client.node.create_subscription(String, topic, self._on, 100)

    def _on(self, msg: String) -> None:
        try:
            self.entries.append(json.loads(msg.data))
        except ValueError:
            pass

    def take(self) -> list[dict]:
        """The entries received since the last call."""
        out, self.entries = self.entries, []
        return out
