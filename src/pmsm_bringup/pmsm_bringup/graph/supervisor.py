"""Process launcher and supervisor of the node graph (no rclpy).

Every node of the graph runs in a process of its own, started as::

    <executable> --ros-args -r __ns:=/pmsm -r __node:=<name>
                 --params-file <common.yaml> --params-file config/<node>.yaml
                 [--params-file <name>.overrides.yaml]

(the layering of the parameter files is :func:`pmsm_bringup.graph.config.graph_nodes`, shared
with the ROS 2 launch files).

Each child is the leader of a new process group (``setsid``) and asks the kernel to send it
``SIGTERM`` when the launcher dies (``prctl(PR_SET_PDEATHSIG)``), so that no node outlives the
launcher, even when the launcher is killed with ``SIGKILL``. Stopping is graceful first and
forced last::

    SIGINT to every group -> wait `grace` [s] -> SIGTERM -> wait `term_grace` [s] -> SIGKILL

and every child is reaped. Standard output and error of each node go to ``<log_dir>/<name>.log``
(the last lines are quoted when a node dies).

The graph itself is described by ``config/graph.yaml`` (which nodes, which executables, the
parameters common to every node, the readiness checks); see
:func:`pmsm_bringup.graph.config.load_graph_config`.
"""

from __future__ import annotations

import ctypes
import os
import select
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from .config import NAMESPACE, GraphConfig, GraphError, graph_nodes

__all__ = [
    'NodeSpec',
    'NodeDied',
    'Supervisor',
    'TerminationRequested',
    'node_specs',
    'raise_on_termination',
    'resolve_executable',
    'ros_argv',
]

PR_SET_PDEATHSIG = 1


class NodeDied(GraphError):
    """A node process exited while the graph was meant to be running."""

    def __init__(self, name: str, returncode: int, tail: str = '') -> None:
        self.name = name
        self.returncode = returncode
        self.tail = tail
        how = (f'killed by signal {-returncode}' if returncode < 0
               else f'exited with code {returncode}')
        msg = f'node {name} {how}'
        if tail:
            msg += f'; last output:\n{tail}'
        super().__init__(msg)


@dataclass(frozen=True)
class NodeSpec:
    """One node process of the graph.

    Parameters
    ----------
    name : str
        Node name (``__node:=``) and the process label.
    command : sequence of str
        Executable and leading arguments (before ``--ros-args``).
    params_files : sequence of Path
        YAML parameter files, in order (later files override earlier ones).
    parameters : dict
        ``-p name:=value`` overrides, applied after the files.
    role : str
        Free label (``plant``, ``controller``, ``recorder``, ...).
    nice : int, optional
        Scheduling niceness of the process (-20..19; a negative one needs CAP_SYS_NICE and
        is dropped silently without it).
    nodes : tuple of (name, role)
        A composed process: its nodes, which keep their own names (no ``__node:=``); empty
        for a process of one node.
    """

    name: str
    command: tuple[str, ...]
    params_files: tuple[Path, ...] = ()
    parameters: dict = field(default_factory=dict)
    role: str = ''
    nice: int | None = None
    nodes: tuple[tuple[str, str], ...] = ()

    @property
    def members(self) -> tuple[tuple[str, str], ...]:
        """(node name, role) of every node of the process."""
        return self.nodes or ((self.name, self.role),)


def _yaml_value(v) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return '[' + ','.join(_yaml_value(x) for x in v) + ']'
    return str(v)


def ros_argv(spec: NodeSpec, namespace: str = NAMESPACE) -> list[str]:
    """Full argv of a node process (see the module docstring)."""
    argv = [*spec.command, '--ros-args', '-r', f'__ns:={namespace}']
    if not spec.nodes:
        argv += ['-r', f'__node:={spec.name}']
    for f in spec.params_files:
        argv += ['--params-file', str(f)]
    for k, v in spec.parameters.items():
        argv += ['-p', f'{k}:={_yaml_value(v)}']
    return argv


def resolve_executable(name: str) -> str:
    """Path of a console script: the running interpreter's bin/ first, then ``PATH``."""
    cand = Path(sys.executable).parent / name
    if cand.is_file() and os.access(cand, os.X_OK):
        return str(cand)
    found = shutil.which(name)
    if not found:
        raise GraphError(f'executable {name!r} not found (is the workspace set up? make setup)')
    return found


def node_specs(cfg: GraphConfig, work_dir: Path, clock: str = 'lockstep',
               hardware: bool = False, record: Path | None = None,
               overrides: dict | None = None, view: bool = False,
               compose: str | None = None, watch: bool = False) -> list[NodeSpec]:
    """The node processes of one graph run: :func:`pmsm_bringup.graph.config.graph_nodes`
    (the nodes and their layered parameter files) with each executable resolved.

    Parameters are those of :func:`~pmsm_bringup.graph.config.graph_nodes`.
    """
    out = []
    for n in graph_nodes(cfg, work_dir, clock=clock, hardware=hardware, record=record,
                         overrides=overrides, view=view, compose=compose, watch=watch):
        command = n.executable if isinstance(n.executable, tuple) else \
            (resolve_executable(n.executable),)
        command = (*command, *n.arguments)
        out.append(NodeSpec(name=n.name, command=command, params_files=n.params_files,
                            role=n.role, nice=n.nice, nodes=n.nodes))
    return out


def _pdeathsig_preexec(parent: int, nice: int | None = None) -> Callable[[], None]:
    libc = ctypes.CDLL(None, use_errno=True)
    libc.signal.argtypes = [ctypes.c_int, ctypes.c_void_p]
    libc.signal.restype = ctypes.c_void_p

    def pre() -> None:
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        # A launcher started in the background of a script has SIGINT ignored, and an
        # ignored signal stays ignored across exec: give the node SIGINT's default back
        # (SIG_DFL = 0), so that the SIGINT of stop() reaches it.
        libc.signal(signal.SIGINT, 0)
        if os.getppid() != parent:  # the launcher died between fork and prctl
            os._exit(1)
        if nice is not None:
            try:
                os.setpriority(os.PRIO_PROCESS, 0, nice)
            except OSError:
                pass

    return pre


class _Child:
    def __init__(self, spec: NodeSpec, popen: subprocess.Popen, log: Path,
                 offset: int = 0) -> None:
        self.spec = spec
        self.popen = popen
        self.log = log
        self.offset = offset  # where this instance's output starts in the (appended) log

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def output(self) -> str:
        """What this instance has written so far."""
        try:
            with open(self.log, 'rb') as fh:
                fh.seek(self.offset)
                return fh.read().decode(errors='replace')
        except OSError:
            return ''

    def tail(self, lines: int = 8) -> str:
        return '\n'.join(self.output().rstrip().splitlines()[-lines:])


class Supervisor:
    """Start, watch and stop the node processes of a graph.

    Parameters
    ----------
    log_dir : Path
        One ``<name>.log`` per node.
    namespace : str
    grace : float [s]
        Time between SIGINT and SIGTERM when stopping.
    term_grace : float [s]
        Time between SIGTERM and SIGKILL.
    env : dict, optional
        Extra environment of the children.
    """

    def __init__(self, log_dir: Path, namespace: str = NAMESPACE, grace: float = 5.0,
                 term_grace: float = 2.0, env: dict | None = None) -> None:
        self.log_dir = Path(log_dir)
        self.namespace = namespace
        self.grace = grace
        self.term_grace = term_grace
        self.env = dict(os.environ, PYTHONUNBUFFERED='1', **(env or {}))
        self.children: dict[str, _Child] = {}
        self._stopping: set[str] = set()

    # -- starting -------------------------------------------------------------------------
    def start(self, spec: NodeSpec) -> int:
        """Start one node process; returns its pid."""
        if spec.name in self.children and self.children[spec.name].alive():
            raise GraphError(f'node {spec.name} is already running')
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = self.log_dir / f'{spec.name}.log'
        argv = ros_argv(spec, self.namespace)
        offset = log.stat().st_size if log.exists() else 0
        with open(log, 'ab') as fh:
            try:
                popen = subprocess.Popen(
                    argv, stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT,
                    env=self.env, start_new_session=True,
                    preexec_fn=_pdeathsig_preexec(os.getpid(), spec.nice))
            except OSError as exc:
                raise GraphError(f'cannot start node {spec.name} ({argv[0]}): '
                                 f'{exc.strerror}') from exc
        self.children[spec.name] = _Child(spec, popen, log, offset)
        self._stopping.discard(spec.name)
        return popen.pid

    def start_all(self, specs: Iterable[NodeSpec]) -> None:
        for s in specs:
            self.start(s)

    # -- watching -------------------------------------------------------------------------
    def pids(self) -> dict[str, int]:
        return {n: c.pid for n, c in self.children.items()}

    def alive(self, name: str) -> bool:
        c = self.children.get(name)
        return c is not None and c.alive()

    def dead(self) -> list[tuple[str, int]]:
        """Nodes that exited without being asked to: ``[(name, returncode)]``."""
        return [(n, c.popen.returncode) for n, c in self.children.items()
                if n not in self._stopping and not c.alive()]

    def check(self) -> None:
        """Raise :class:`NodeDied` for the first node that exited unasked."""
        for name, rc in self.dead():
            raise NodeDied(name, rc, self.children[name].tail())

    def tail(self, name: str, lines: int = 8) -> str:
        c = self.children.get(name)
        return c.tail(lines) if c else ''

    def output(self, name: str) -> str:
        """The output of the running (or last) instance of ``name``."""
        c = self.children.get(name)
        return c.output() if c else ''

    def wait_any(self, timeout: float | None = None) -> None:
        """Block until a node dies (raises :class:`NodeDied`) or ``timeout`` [s] passes.

        Waits on a pidfd per child (readable when the child exits), so the wait is an event
        wait, interrupted by signals such as Ctrl-C.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        fds = {}
        try:
            for name, c in self.children.items():
                if name not in self._stopping and c.alive():
                    try:
                        fds[os.pidfd_open(c.pid)] = name
                    except OSError:
                        pass
            while True:
                self.check()
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return
                select.select(list(fds), [], [], 1.0 if left is None else min(left, 1.0))
        finally:
            for fd in fds:
                os.close(fd)

    # -- stopping -------------------------------------------------------------------------
    def _signal(self, child: _Child, sig: int) -> None:
        try:
            os.killpg(child.pid, sig)
        except ProcessLookupError:
            pass
        except PermissionError:
            if child.alive():
                child.popen.send_signal(sig)

    def _wait(self, children: Sequence[_Child], timeout: float) -> list[_Child]:
        deadline = time.monotonic() + timeout
        left = [c for c in children if c.alive()]
        while left and time.monotonic() < deadline:
            try:
                left[0].popen.wait(timeout=min(0.05, max(0.0, deadline - time.monotonic())))
            except subprocess.TimeoutExpired:
                pass
            left = [c for c in left if c.alive()]
        return left

    def stop(self, names: Iterable[str] | None = None, grace: float | None = None) -> dict:
        """Stop nodes (all by default): SIGINT, SIGTERM, SIGKILL; reap. Returns exit codes."""
        grace = self.grace if grace is None else grace
        chosen = [self.children[n] for n in (names or list(self.children))
                  if n in self.children]
        self._stopping.update(c.spec.name for c in chosen)
        for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, self.term_grace),
                          (signal.SIGKILL, 5.0)):
            live = [c for c in chosen if c.alive()]
            if not live:
                break
            for c in live:
                self._signal(c, sig)
            self._wait(live, wait)
        for c in chosen:
            if not c.alive():  # whatever else is left in its process group
                self._signal(c, signal.SIGKILL)
            try:
                c.popen.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                pass
        return {c.spec.name: c.popen.returncode for c in chosen}

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


class TerminationRequested(Exception):  # noqa: N818 - the name says what happened
    """SIGTERM or SIGHUP reached the launcher."""


def raise_on_termination() -> None:
    """Turn SIGTERM and SIGHUP into :class:`TerminationRequested` and SIGINT into
    KeyboardInterrupt (main thread only).

    SIGINT is installed explicitly: a process started in the background of a shell script
    inherits it as ignored, and Python then installs no handler of its own."""

    def handler(signum, frame):
        raise TerminationRequested(signal.Signals(signum).name)

    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGHUP, handler)
