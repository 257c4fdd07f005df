"""The ROS side of the shared definitions: loop QoS profiles, executor choice, spin, shutdown,
and the declaration of a node's :class:`~pmsm_common.params.ParamSet`.

Every node of the workspace takes its QoS profiles, its parameter declaration and its process
entry from here::

    PARAMS = ParamSet([Param('rate_hz', DRIVE.rate_hz, 'loop rate [Hz]', 1.0, 2e4,
                             read_only=True), executor_param()], check=...)

    class MyNode(Node):
        def __init__(self, **kwargs):
            super().__init__('my_node', **kwargs)
            self.params = declare_parameters(self, PARAMS, self._apply)

    def main(args=None):
        exit_now(run_node(MyNode, 'my_node', args))   # pmsm_common.exits
"""

from __future__ import annotations

import signal
import sys
import threading
import time

import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.executors import (
    ExternalShutdownException,
    MultiThreadedExecutor,
    SingleThreadedExecutor,
)
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from pmsm_common import dds
from pmsm_common.exclusive import Endpoint, ExclusiveTopic, qualify
from pmsm_common.params import Param, ParamError, ParamSet
from pmsm_common.realtime import freeze_heap

__all__ = ['LOOP_QOS', 'PUB_QOS', 'EXECUTORS', 'LOOP_EXECUTORS', 'MULTI_THREADS', 'DDS_PROFILE',
           'use_dds_profile', 'make_executor', 'executor_param', 'spin', 'run_node',
           'descriptor', 'yaml_word', 'declare_parameters', 'PublisherWatch', 'WATCH_PERIOD',
           'ResentCall', 'RESEND_AFTER']

EXECUTORS = ('events', 'single', 'multi')
"""Executors :func:`make_executor` builds: ``events`` (rclpy EventsExecutor: the cheapest at the
loop rate), ``single`` (SingleThreadedExecutor), ``multi`` (MultiThreadedExecutor, for a node
whose callback waits on another node's answer, such as the tuner's ``~/tune``)."""
LOOP_EXECUTORS = ('events', 'single')
"""The executors a loop-rate node may run on (one thread: callbacks never overlap)."""
MULTI_THREADS = 4
"""Threads of the ``multi`` executor."""


def make_executor(name: str, context=None):
    """The executor named ``name`` (one of :data:`EXECUTORS`), on ``context``.

    Raises
    ------
    ValueError
        An unknown name.
    """
    if name == 'events':
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    if name == 'single':
        return SingleThreadedExecutor(context=context)
    if name == 'multi':
        return MultiThreadedExecutor(num_threads=MULTI_THREADS, context=context)
    raise ValueError(f'unknown executor {name!r} (one of {", ".join(EXECUTORS)})')


def executor_param(default: str = 'events', choices: tuple[str, ...] = LOOP_EXECUTORS,
                   why: str = '') -> Param:
    """The read-only parameter ``executor`` every node has (``run_node`` spins on it)."""
    unknown = sorted(set(choices) - set(EXECUTORS))
    if unknown or default not in choices:
        raise ValueError(f'executor choices {choices} / default {default!r}: not in {EXECUTORS}')
    text = 'executor: ' + ' | '.join(choices) + (f' ({why})' if why else '')
    return Param('executor', default, text, read_only=True, choices=tuple(choices))


# QoS of the loop topics (speed, voltage_command, ...), shared by both plant nodes.
LOOP_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
# Publishers of the loop topics keep a longer history than subscribers take: a reliable
# reader that falls behind for a moment (the recorder on a loaded machine, while a lockstep
# loop runs flat out) is served from the writer's history instead of losing samples. The
# loop's own subscriptions stay at depth 10, so a late controller never works off a backlog.
PUB_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)

# Fast DDS profile of every pmsm process: user traffic over UDP only (pmsm_common.dds).
DDS_PROFILE = dds.PROFILE
use_dds_profile = dds.use_profile


_STOP = threading.Event()


def spin(node: Node, executor, stop: threading.Event | None = None, until=None) -> None:
    """Spin ``node`` on ``executor`` with a timeout (the EventsExecutor busy-loops and ignores
    signals without one) until the context shuts down, ``stop`` is set or ``until(node)``."""
    executor.add_node(node)
    while rclpy.ok(context=node.context) and not (stop is not None and stop.is_set()):
        if until is not None and until(node):
            break
        executor.spin_once(timeout_sec=0.1)


def _request_stop(signum, frame):  # noqa: ARG001 - signal handler signature
    _STOP.set()


def run_node(factory, prog: str, args=None, startup_errors: tuple = (), *, serve=None,
             until=None, finish=None) -> int:
    """Create the node with ``factory()``, spin it on its ``executor`` parameter, shut down.

    SIGINT and SIGTERM end the spin (within 0.1 s) with the context still valid, so the node's
    ``destroy_node`` can still put its output to 0 V and say so. Bad parameters give one line
    on stderr and exit code 2 (no traceback); the other ``startup_errors`` (e.g. a missing
    device runtime) exit with code 1.

    Parameters
    ----------
    factory : callable
        ``factory() -> Node`` (with a parameter ``executor``, see :func:`executor_param`).
    prog : str
        Name on the error line.
    serve : callable, optional
        ``serve(node, executor, stop)`` instead of :func:`spin` (a node that also serves a
        second executor from a thread); it returns when ``stop`` is set or rclpy shuts down.
    until : callable, optional
        ``until(node) -> bool``: end the spin early (a replay that has played its bag).
    finish : callable, optional
        ``finish(node) -> int``, after the node left the executor and before ``destroy_node``
        (a recorder completes its bag there); its result is the exit code.
    """
    use_dds_profile()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    _STOP.clear()
    signal.signal(signal.SIGINT, _request_stop)
    signal.signal(signal.SIGTERM, _request_stop)
    node = None
    executor = None
    code = 0
    try:
        node = factory()
        executor = make_executor(node.get_parameter('executor').value, context=node.context)
        freeze_heap()       # start-up's heap out of the full collections (pmsm_common.realtime)
        if serve is not None:
            serve(node, executor, _STOP)
        else:
            spin(node, executor, _STOP, until)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, ParameterException, *startup_errors) as e:
        print(f'{prog}: {e}', file=sys.stderr)
        code = 2 if isinstance(e, (ValueError, ParameterException)) else 1
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        if executor is not None:
            try:
                executor.remove_node(node)
            except Exception:  # noqa: BLE001 - not added (the serve failed early): nothing to do
                pass
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            if finish is not None:
                code = finish(node) or code
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def yaml_word(p: Param, value: bool) -> str | None:
    """The word a YAML bool stands for in string parameter ``p`` (``off`` / ``on``, ``no`` /
    ``yes``: YAML 1.1 and rcl's parameter files read them as false / true), or None when ``p``
    is not a string parameter with such a choice."""
    if not (isinstance(p.default, str) and p.choices):
        return None
    for word in (('on', 'yes', 'true') if value else ('off', 'no', 'false')):
        if word in p.choices:
            return word
    return None


def _as_word(p: Param | None, q: Parameter) -> Parameter:
    """``q`` with its bool value as the word :func:`yaml_word` gives, else ``q``."""
    if p is None or q.type_ != Parameter.Type.BOOL:
        return q
    word = yaml_word(p, q.value)
    return q if word is None else Parameter(q.name, value=word)


def _is_float_param(p: Param) -> bool:
    d = p.default
    if isinstance(d, float):
        return True
    return isinstance(d, (list, tuple)) and bool(d) and all(isinstance(x, float) for x in d)


def _as_float(p: Param | None, q: Parameter) -> Parameter:
    """``q`` with an integer value (``cost.c7:=0``, ``model.num:=[1, 2]``) as the float it
    stands for when ``p`` is a float (array) parameter, else ``q``: rclpy's static typing
    refuses an INTEGER for a DOUBLE."""
    if p is None or not _is_float_param(p):
        return q
    if q.type_ == Parameter.Type.INTEGER:
        return Parameter(q.name, value=float(q.value))
    if q.type_ == Parameter.Type.INTEGER_ARRAY:
        return Parameter(q.name, value=[float(x) for x in q.value])
    return q


def _coerced(p: Param | None, q: Parameter) -> Parameter:
    return _as_float(p, _as_word(p, q))


def descriptor(p: Param) -> ParameterDescriptor:
    """The ROS descriptor of a :class:`~pmsm_common.params.Param` (range, read-only, text)."""
    d = ParameterDescriptor(description=p.description, read_only=p.read_only)
    if p.choices:
        d.additional_constraints = 'one of: ' + ' | '.join(p.choices)
    is_num = isinstance(p.default, (int, float)) and not isinstance(p.default, bool)
    if is_num and (p.lo is not None or p.hi is not None):
        if isinstance(p.default, int):
            d.integer_range = [IntegerRange(
                from_value=int(p.lo if p.lo is not None else -2**63),
                to_value=int(p.hi if p.hi is not None else 2**63 - 1), step=1)]
        else:
            d.floating_point_range = [FloatingPointRange(
                from_value=float(p.lo if p.lo is not None else -float('inf')),
                to_value=float(p.hi if p.hi is not None else float('inf')), step=0.0)]
    return d


def declare_parameters(node: Node, pset: ParamSet, apply=None, log=()) -> dict:
    """Declare every parameter of ``pset`` on ``node``, validated in one place.

    The on-set callback is registered before the declarations, so start-up overrides are
    validated too: each value is coerced and checked (:meth:`ParamSet.validate`), and a refused
    set answers with the reason and changes nothing. After the last declaration the whole-set
    check runs once (a refusal raises :class:`~pmsm_common.params.ParamError`, which
    :func:`run_node` turns into one line and exit code 2).

    ``apply(values, changed)`` runs after each successful set once the node is declared (a
    post-set callback: ``values`` is every parameter's value, ``changed`` the names that
    changed), the place where a node swaps in new gains; it is not called for the
    declarations themselves: the node reads its start values from the returned dict. That
    dict holds the validated (coerced) values and is updated in place on every accepted set.

    Every accepted change of a parameter named in ``log`` (gains, mode: what moves the motor)
    is logged once, old and new values. ROS 2 does not pass the caller of a parameter service
    to the node; the graph's own setters (tuner, identification) log their side, and
    ``/parameter_events`` records the change with this node's name.
    """
    logged = frozenset(log)
    values: dict = {}
    pending: dict = {}      # thread -> the validated values of the set in progress there
    declared = False

    def on_set(params) -> SetParametersResult:
        changes = {p.name: p.value for p in params if p.name in pset}
        me = threading.get_ident()
        try:
            pending[me] = pset.validate(values, changes, whole=declared)
        except ParamError as exc:
            pending.pop(me, None)
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def after_set(params) -> None:
        new = pending.pop(threading.get_ident(), None)
        if new is None:
            return
        changed = [p.name for p in params if p.name in pset]
        moved = [(n, values.get(n), new[n]) for n in changed if n in logged
                 and values.get(n) != new[n]] if declared else []
        values.update(new)
        if moved:
            node.get_logger().info('parameters set: ' + ', '.join(
                f'{n} {old!r} -> {v!r}' for n, old, v in moved))
        if apply is not None and declared and changed:
            apply(values, changed)

    coerced = {p.name: p for p in pset
               if yaml_word(p, True) is not None or yaml_word(p, False) is not None
               or _is_float_param(p)}

    def pre_set(params):
        # a word YAML reads as a bool (`mode: off` in a parameter file, `ros2 param set
        # ... retune off`) becomes that word for a string parameter that has it as a choice;
        # an integer (`cost.c7:=0`) the float it stands for in a float parameter
        return [_coerced(coerced.get(q.name), q) for q in params]

    if coerced:
        node.add_pre_set_parameters_callback(pre_set)
        # the start-up overrides (a parameter file) are declared without the pre-set callback
        # (rclpy's declare_parameters): rclpy keeps them in Node._parameter_overrides
        overrides = getattr(node, '_parameter_overrides', {})
        for name, p in coerced.items():
            if name in overrides:
                overrides[name] = _coerced(p, overrides[name])
    node.add_on_set_parameters_callback(on_set)
    node.add_post_set_parameters_callback(after_set)
    for p in pset:
        node.declare_parameter(p.name, p.default, descriptor(p))
    declared = True
    if pset.check is not None:
        reason = pset.check(values)
        if reason:
            raise ParamError(reason)
    return values


WATCH_PERIOD = 0.05
"""How often a :class:`PublisherWatch` looks at the graph [s] (steady clock)."""

WATCH_FULL_EVERY = 20
"""A :class:`PublisherWatch` with nothing foreign in sight reads the publishers' endpoints at
least every this many periods (1 s), else only when their count changes."""


class PublisherWatch:
    """Who publishes ``topic``: the graph's publishers, read every ``period`` s on the steady
    clock (lockstep and sim time alike), fed to :class:`pmsm_common.exclusive.ExclusiveTopic`.

    ``allowed`` lists the node names that may publish (relative ones in the node's namespace;
    empty strings ignored; none at all: no watch, no timer). ``on_change(conflict, line)`` is
    called when a conflict begins (``conflict`` True), changes, or ends (False), with the line
    to log (``self.check.named``: a foreign node is known by name).

    A publisher's messages reach this node only once discovery has matched it, and the graph
    lists it from the same discovery: the watch sees a newcomer at most ``period`` after its
    first message can arrive.

    Each period it counts the publishers (``count_publishers``, about 12 us); it reads their
    endpoints (``get_publishers_info_by_topic``: 0.2 ms here with three publishers, 0.7 ms
    under load, with the GIL held, beside a 1 kHz loop thread) when the count changed, while
    anything foreign or not yet named is in sight (each period, as long as it lasts), and at
    least every :data:`WATCH_FULL_EVERY` periods. So a newcomer is seen within ``period``; a
    foreign publisher that replaces an allowed one between two periods (the count unchanged)
    within ``WATCH_FULL_EVERY * period``.
    """

    def __init__(self, node: Node, topic: str, allowed, on_change,
                 period: float = WATCH_PERIOD) -> None:
        self._node = node
        self.topic = node.resolve_topic_name(topic)
        self.check = ExclusiveTopic(self.topic, [a for a in allowed if a],
                                    node.get_fully_qualified_name(), node.get_namespace())
        self._on_change = on_change
        self._count: int | None = None
        self._quiet = 0            # polls since the endpoints were last read
        self.reads = 0             # endpoint reads (for tests)
        self.timer = None
        if self.check.enabled:
            self.timer = node.create_timer(period, self.poll,
                                           clock=Clock(clock_type=ClockType.STEADY_TIME))

    @property
    def conflict(self) -> bool:
        return self.check.conflict

    def _own_host(self) -> None:
        # this machine's host id, from the GID of this node's own /rosout publisher
        me = self._node.get_fully_qualified_name()
        for i in self._node.get_publishers_info_by_topic('/rosout'):
            if qualify(i.node_name, i.node_namespace) == me:
                self.check.host_id = Endpoint(me, bytes(i.endpoint_gid)).host_id
                return

    def poll(self) -> None:
        try:
            if self.check.host_id is None:
                self._own_host()
            count = self._node.count_publishers(self.topic)
            self._quiet += 1
            if (count == self._count and not self.check.foreign
                    and self._quiet < WATCH_FULL_EVERY):
                return
            infos = self._node.get_publishers_info_by_topic(self.topic)
        except Exception:  # noqa: BLE001 - a graph read at shutdown is best effort
            return
        self._count, self._quiet = len(infos), 0
        self.reads += 1
        line = self.check.update(
            Endpoint(qualify(i.node_name, i.node_namespace), bytes(i.endpoint_gid))
            for i in infos)
        if line is not None:
            self._on_change(self.check.conflict, line)


RESEND_AFTER = 1.0
"""A :class:`ResentCall` sends its request again after this long without an answer [s]."""


class ResentCall:
    """One call of an idempotent service (the parameter services) that is sent again while
    it stays unanswered.

    A server answers on a reply writer that must first have matched the client's reply
    reader. When a client is new, the client side can see the server (``service_is_ready``)
    before the server has discovered the client: rmw_fastrtps then waits 100 ms for the match
    and drops the answer ("client will not receive response"; rclpy warns "failed to send
    response (timeout)"). The request was served, only its answer is gone: on a loaded machine
    a first call can so wait out its whole timeout. This call sends the same request again
    every ``resend_after`` s until one of its answers comes (the first one that does is the
    result) or the caller gives up (:meth:`cancel`). Only for requests whose repetition is
    harmless: reading parameters, setting them to given values.

    The caller waits its own way: polls :meth:`done` (each poll also resends when due) from a
    spinning loop, a timer or a coroutine, or :meth:`wait` from a thread while an executor
    spins. ``on_answer()``, if given, is called (in the thread that takes the answer) when an
    answer comes.
    """

    def __init__(self, client, request, resend_after: float = RESEND_AFTER,
                 clock=time.monotonic, on_answer=None) -> None:
        self.client, self.request = client, request
        self.resend_after = float(resend_after)
        self._clock = clock
        self._on_answer = on_answer
        self._answered = threading.Event()
        self._futures: list = []
        self._send()

    @property
    def sent(self) -> int:
        """Requests sent so far."""
        return len(self._futures)

    def _send(self) -> None:
        fut = self.client.call_async(self.request)
        fut.add_done_callback(self._answer)
        self._futures.append(fut)
        self._last = self._clock()

    def _answer(self, _fut) -> None:
        self._answered.set()
        if self._on_answer is not None:
            self._on_answer()

    def _first(self):
        return next((f for f in self._futures if f.done()), None)

    def done(self) -> bool:
        """Whether an answer came; else resend when due."""
        if self._first() is not None:
            return True
        if self._clock() - self._last >= self.resend_after:
            self._send()
        return False

    def wait(self, timeout: float) -> bool:
        """Block the calling thread (not the one that spins the client's node) up to
        ``timeout`` s for an answer, resending when due."""
        deadline = self._clock() + timeout
        while not self.done():
            left = deadline - self._clock()
            if left <= 0:
                return False
            self._answered.wait(min(left, max(self._last + self.resend_after - self._clock(),
                                              0.001)))
        return True

    def result(self):
        """The first answer (None before one came); its exception raised if it failed."""
        first = self._first()
        if first is None:
            return None
        self._drop(keep=first)
        return first.result()

    def cancel(self) -> None:
        """Give up: no pending request of this call stays with the client."""
        self._drop(keep=None)

    def _drop(self, keep) -> None:
        for f in self._futures:
            if f is not keep and not f.done():
                self.client.remove_pending_request(f)
