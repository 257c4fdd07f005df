"""Real-time settings of a loop thread: scheduling policy and priority, locked memory, CPU
affinity (Linux; no rclpy).

A loop thread calls :func:`apply_realtime` once, from itself, when it starts (as ros2_control's
controller_manager does with its ``thread_priority`` and ``lock_memory``)::

    req = RtRequest.from_values(params)       # rt.policy, rt.priority, rt.lock_memory, ...
    report = apply_realtime(req)              # policy and affinity of the calling thread
    for line in report.refusals: log.warn(line)

* ``policy``: ``other`` (SCHED_OTHER, the default: nothing is changed), ``fifo``
  (SCHED_FIFO) or ``rr`` (SCHED_RR), with ``priority`` 1..99 (``os.sched_setscheduler`` on
  the calling thread: on Linux pid 0 is the thread, not the process).
* ``lock_memory``: ``mlockall(MCL_CURRENT | MCL_FUTURE)`` for the whole process (no page fault
  in the loop once it runs).
* ``cpu_affinity``: the CPUs the thread may run on (``os.sched_setaffinity``); empty = any.

Each setting is tried on its own; one that the system refuses (``EPERM`` without
``CAP_SYS_NICE`` or an ``rtprio`` limit, ``ENOMEM``/``EPERM`` beyond the ``memlock`` limit,
``EINVAL`` for a CPU the machine does not have) leaves that setting as it was and gives one
line in :attr:`RtReport.refusals`; the loop runs on. doc/realtime.md says what a user needs.
"""

from __future__ import annotations

import ctypes
import errno
import gc
import os
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from pmsm_common.params import Param

__all__ = ['POLICIES', 'RtRequest', 'RtReport', 'apply_realtime', 'apply_logged', 'freeze_heap',
           'rt_params', 'mlockall', 'current_policy', 'describe', 'log_realtime', 'rt_check',
           'apply_to_threads', 'process_threads', 'rt_threads_param', 'apply_process_logged',
           'apply_threads_logged', 'rt_status', 'SPARED_THREADS', 'thread_name',
           'spared_threads']

POLICIES = ('other', 'fifo', 'rr')
_SCHED = {'other': os.SCHED_OTHER, 'fifo': os.SCHED_FIFO, 'rr': os.SCHED_RR}
_NAMES = {v: k for k, v in _SCHED.items()}
MCL_CURRENT = 1
MCL_FUTURE = 2
DOC = 'doc/realtime.md'


def rt_params(thread: str = 'loop thread') -> list[Param]:
    """The real-time parameters of a node's ``thread`` (read-only: applied once, at start)."""
    return [
        Param('rt.policy', 'other', f'{thread} scheduling: other (SCHED_OTHER) | fifo '
              '(SCHED_FIFO) | rr (SCHED_RR); refused without CAP_SYS_NICE or an rtprio limit',
              read_only=True, choices=POLICIES),
        Param('rt.priority', 0, f'{thread} priority for fifo/rr (1..99; 0 with other)', 0, 99,
              read_only=True),
        Param('rt.lock_memory', False, 'mlockall(MCL_CURRENT | MCL_FUTURE) at start (needs a '
              'memlock limit above the process size)', read_only=True),
        Param('rt.cpu_affinity', [-1], f'CPUs the {thread} may run on; [-1] = any',
              read_only=True),
    ]


@dataclass(frozen=True)
class RtRequest:
    """What the loop thread asks for (see the module docstring).

    Raises
    ------
    ValueError
        An unknown policy, a priority out of range for the policy, a negative CPU.
    """

    policy: str = 'other'
    priority: int = 0
    lock_memory: bool = False
    cpu_affinity: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise ValueError(f'rt.policy {self.policy!r}: one of {", ".join(POLICIES)}')
        if self.policy == 'other':
            if self.priority != 0:
                raise ValueError(f'rt.priority {self.priority}: must be 0 with rt.policy other')
        elif not 1 <= self.priority <= 99:
            raise ValueError(f'rt.priority {self.priority}: must be in 1..99 with rt.policy '
                             f'{self.policy}')
        bad = [c for c in self.cpu_affinity if c < 0]
        if bad:
            raise ValueError(f'rt.cpu_affinity: CPU numbers must be >= 0, got {bad[0]}')

    @classmethod
    def from_values(cls, values: Mapping) -> RtRequest:
        """From a node's parameter values (``rt.*``; ``rt.cpu_affinity`` ``[-1]`` = any)."""
        cpus = tuple(int(c) for c in values.get('rt.cpu_affinity', ()) or ())
        if cpus == (-1,):
            cpus = ()
        return cls(policy=str(values.get('rt.policy', 'other')),
                   priority=int(values.get('rt.priority', 0)),
                   lock_memory=bool(values.get('rt.lock_memory', False)),
                   cpu_affinity=cpus)

    @property
    def default(self) -> bool:
        """Nothing asked: the thread runs as created."""
        return self.policy == 'other' and not self.lock_memory and not self.cpu_affinity


@dataclass(frozen=True)
class RtReport:
    """What the thread got: its policy and priority, locked memory, CPUs, and the refusals."""

    policy: str
    priority: int
    memory_locked: bool
    cpus: tuple[int, ...]
    refusals: tuple[str, ...] = field(default=())

    @property
    def ok(self) -> bool:
        return not self.refusals

    def as_dict(self) -> dict:
        """Keys for ``~/status``: ``rt_policy``, ``rt_priority``, ``rt_memory_locked``,
        ``rt_cpus`` (comma-separated), ``rt_refused`` ('' when every setting was applied)."""
        return {'rt_policy': self.policy, 'rt_priority': self.priority,
                'rt_memory_locked': self.memory_locked,
                'rt_cpus': ','.join(str(c) for c in self.cpus),
                'rt_refused': '; '.join(self.refusals)}


def freeze_heap() -> int:
    """Collect once, then move every object alive to the collector's permanent generation
    (:func:`gc.freeze`); returns how many objects were frozen.

    A node process holds a large heap after start-up (rclpy, numpy, numba, the fuzzy tables);
    a full (generation 2) collection walks all of it with the GIL held, 48-63 ms in the
    composed loop's process here, i.e. dozens of missed 1 ms periods. After the freeze, full
    collections walk only what was allocated since. Called once, when the node is built and
    before its loop runs (pmsm_common.ros_runtime.run_node).
    """
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


def _errtext(exc: OSError) -> str:
    code = exc.errno
    name = errno.errorcode.get(code, str(code)) if code is not None else '?'
    return f'{name}: {os.strerror(code) if code is not None else exc}'


def mlockall(flags: int = MCL_CURRENT | MCL_FUTURE) -> None:
    """``mlockall(flags)`` through libc; raises OSError with the errno on failure."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(ctypes.c_int(flags)) != 0:
        code = ctypes.get_errno()
        raise OSError(code, os.strerror(code))


def current_policy() -> tuple[str, int]:
    """(policy name, priority) of the calling thread."""
    pol = os.sched_getscheduler(0)
    return _NAMES.get(pol, str(pol)), os.sched_getparam(0).sched_priority


def apply_realtime(req: RtRequest, *,
                   setscheduler: Callable = os.sched_setscheduler,
                   setaffinity: Callable = os.sched_setaffinity,
                   lock: Callable[[], None] = mlockall,
                   getaffinity: Callable = os.sched_getaffinity) -> RtReport:
    """Apply ``req`` to the calling thread (policy, affinity) and process (memory).

    The keyword arguments are the system calls (replaceable in tests). Never raises for a
    refusal: each refused setting adds a line to :attr:`RtReport.refusals`.
    """
    refusals: list[str] = []
    if req.policy != 'other':
        try:
            setscheduler(0, _SCHED[req.policy], os.sched_param(req.priority))
        except OSError as exc:
            hint = (' (needs CAP_SYS_NICE or an rtprio limit >= the priority in '
                    f'/etc/security/limits.conf, see {DOC})'
                    if exc.errno == errno.EPERM else f' (see {DOC})')
            refusals.append(f'rt.policy {req.policy} priority {req.priority} refused '
                            f'({_errtext(exc)}){hint}; the loop runs at SCHED_OTHER')
    locked = False
    if req.lock_memory:
        try:
            lock()
            locked = True
        except OSError as exc:
            refusals.append(f'rt.lock_memory refused ({_errtext(exc)}): raise the memlock limit '
                            f'(ulimit -l, /etc/security/limits.conf, see {DOC}); memory is '
                            'not locked')
    if req.cpu_affinity:
        try:
            setaffinity(0, set(req.cpu_affinity))
        except OSError as exc:
            refusals.append(f'rt.cpu_affinity {list(req.cpu_affinity)} refused '
                            f'({_errtext(exc)}; this machine has CPUs '
                            f'{sorted(getaffinity(0))}); the thread may run on any CPU')
    try:
        policy, prio = current_policy()
    except OSError:
        policy, prio = 'other', 0
    try:
        cpus = tuple(sorted(getaffinity(0)))
    except OSError:
        cpus = ()
    return RtReport(policy=policy, priority=prio, memory_locked=locked, cpus=cpus,
                    refusals=tuple(refusals))


SPARED_THREADS = ('dds.asyn',)
"""Name prefixes of the threads ``rt.threads process`` leaves as they are (SCHED_OTHER).

``dds.asyn.*`` is Fast DDS's asynchronous writer thread (the samples of asynchronous
writers, the reliable writers' repairs of lost samples). When a writer's lock is busy it
gives up and retries at once, without waiting (FlowControllerImpl's run loop: ``try_lock``,
``break``, round again). At SCHED_OTHER the lock's holder runs meanwhile; at SCHED_FIFO the
thread spins and keeps its CPU from every thread of the same or a lower priority, the lock's
holder among them. On 2 cores two such processes spin for good: seen in the fault study
after about 70 peers had been killed and replaced (two ``dds.asyn.0.0`` threads at
SCHED_FIFO 70 with 1330 and 1600 s of CPU, the machine starved). Nothing of the loop waits
on that thread."""


def thread_name(tid: int, pid: int | str = 'self') -> str:
    """The kernel's name of thread ``tid`` of process ``pid`` ('' when it has ended)."""
    try:
        with open(f'/proc/{pid}/task/{tid}/comm') as f:
            return f.read().strip()
    except OSError:
        return ''


def _split_threads(spare: tuple[str, ...]) -> tuple[list[int], list[str]]:
    """This process's thread ids now, but those whose name starts with one of ``spare``;
    and the names of those (each thread's name read once)."""
    tids = sorted(int(t) for t in os.listdir('/proc/self/task') if t.isdigit())
    kept, spared = [], []
    for tid in tids:
        name = thread_name(tid)
        if name.startswith(spare):
            spared.append(name)
        else:
            kept.append(tid)
    return kept, sorted(spared)


def process_threads(spare: tuple[str, ...] = SPARED_THREADS) -> list[int]:
    """The thread ids of this process now (``/proc/self/task``), without those whose name
    starts with one of ``spare`` (:data:`SPARED_THREADS`)."""
    return _split_threads(spare)[0]


def spared_threads(spare: tuple[str, ...] = SPARED_THREADS) -> list[str]:
    """The names of this process's threads that :func:`process_threads` leaves out."""
    return _split_threads(spare)[1]


def apply_to_threads(req: RtRequest, tids: list[int] | None = None, *,
                     setscheduler: Callable = os.sched_setscheduler,
                     setaffinity: Callable = os.sched_setaffinity) -> tuple[int, list[str]]:
    """The policy, priority and CPUs of ``req`` on threads ``tids`` (default: every thread
    of this process now but the :data:`SPARED_THREADS`: the middleware's receive threads,
    the executor's; threads created
    later by one of them inherit the policy). Memory is the caller's (:func:`apply_realtime`).

    Returns (threads that took every setting, one line per refused setting). A thread that
    ended meanwhile is skipped."""
    if tids is None:
        tids = process_threads()
    done, refusals = 0, []
    for tid in tids:
        ok = True
        try:
            if req.policy != 'other':
                setscheduler(tid, _SCHED[req.policy], os.sched_param(req.priority))
            if req.cpu_affinity:
                setaffinity(tid, set(req.cpu_affinity))
        except ProcessLookupError:
            continue
        except OSError as exc:
            ok = False
            refusals.append(f'thread {tid}: rt settings refused ({_errtext(exc)}; see {DOC})')
        done += ok
    return done, refusals


def rt_threads_param(own: str, thread: str) -> Param:
    """``rt.threads``: ``process`` (the default) puts the rt policy, priority and CPUs on
    every thread of the process at start but the :data:`SPARED_THREADS`; ``own``
    (``'loop'``, ``'watchdog'``) on the node's ``thread`` only."""
    return Param('rt.threads', 'process', "which threads take rt.policy, rt.priority and "
                 "rt.cpu_affinity: 'process' every thread of the process at start (the "
                 "middleware's receive threads and the executor carry each message in; at "
                 "SCHED_OTHER they wait behind every other process) but Fast DDS's "
                 f"asynchronous writer ({DOC}), '{own}' the {thread} only",
                 read_only=True, choices=('process', own))


def apply_process_logged(req: RtRequest, logger, exclude: tuple[int, ...] = ()) -> int | None:
    """:func:`apply_to_threads` on every thread of this process but the
    :data:`SPARED_THREADS` and the thread ids ``exclude`` (a thread that applied the request
    itself, its refusals already said), logged on ``logger``: one warning per kind of refusal
    (with how many threads it hit), one info line of what was applied. Returns how many
    threads took every setting (None: nothing asked)."""
    if req.policy == 'other' and not req.cpu_affinity:
        return None
    kept, spared = _split_threads(SPARED_THREADS)
    tids = [t for t in kept if t not in exclude]
    n, refusals = apply_to_threads(req, tids)
    kinds: dict[str, int] = {}
    for line in refusals:
        kind = re.sub(r'^thread \d+: ', '', line)
        kinds[kind] = kinds.get(kind, 0) + 1
    for kind, count in kinds.items():
        logger.warn(f'{kind} on {count} of {len(tids)} threads')
    left = (f'; left as they were: {", ".join(spared)} (the middleware\'s asynchronous '
            f'writer, which busy-retries a lock: {DOC})') if spared else ''
    logger.info(f'rt.threads process: {req.policy}/{req.priority}, cpus='
                f'{list(req.cpu_affinity) or "any"} on {n} threads of the process{left}')
    return n


def apply_threads_logged(req: RtRequest, logger, threads: str) -> int | None:
    """The ``rt.threads`` parameter of a plant-side node at start: with ``process``,
    :func:`apply_process_logged` (the executor and the middleware's threads that take the
    commands in, and the command watchdog's clock with them, at the loop's settings; threads
    started later from one of them inherit them, doc/realtime.md); with ``loop``, nothing
    here (the loop thread applies its own). Returns the threads set (None: none)."""
    return apply_process_logged(req, logger) if threads == 'process' else None


def rt_status(report: RtReport | None, threads: int | None) -> dict:
    """The ``rt_*`` keys of a node's ``~/status``: :meth:`RtReport.as_dict` of its loop
    thread (none before it has run) and ``rt_threads`` (the threads ``rt.threads process``
    set, when it did)."""
    out = report.as_dict() if report is not None else {}
    if threads is not None:
        out['rt_threads'] = threads
    return out


def describe(req: RtRequest, report: RtReport, what: str = 'real-time settings') -> str:
    """One line: what was asked and what the thread (``what``) runs with."""
    asked = f'{req.policy}' + (f'/{req.priority}' if req.policy != 'other' else '')
    return (f'{what}: asked {asked}, lock_memory={req.lock_memory}, '
            f'cpus={list(req.cpu_affinity) or "any"}; running {report.policy}/{report.priority}'
            f', memory locked={report.memory_locked}, cpus={list(report.cpus)}')


def log_realtime(logger, req: RtRequest, report: RtReport,
                 what: str = 'real-time settings') -> None:
    """Each refusal of ``report`` as a warning on ``logger`` (an rclpy logger or anything with
    ``warn`` and ``info``), and, when anything was asked, what the thread got as one line."""
    for line in report.refusals:
        logger.warn(line)
    if not req.default:
        logger.info(describe(req, report, what))


def apply_logged(req: RtRequest, logger, what: str = 'real-time settings') -> RtReport:
    """:func:`apply_realtime` to the calling thread, then :func:`log_realtime`."""
    report = apply_realtime(req)
    log_realtime(logger, req, report, what)
    return report



def rt_check(values: Mapping) -> str | None:
    """The whole-set check of the ``rt.*`` parameters: None, or why they are refused."""
    try:
        RtRequest.from_values(values)
    except ValueError as exc:
        return str(exc)
    return None
