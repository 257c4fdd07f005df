"""Workspace-wide test fixtures.

* ``ros``: a private rclpy context and executor for node tests run in-process.
* ``procs``: start real processes (graph tests), reaped at teardown.
* A run of the whole suite (:data:`WARM_FROM` tests or more) compiles every numba kernel group
  in background processes while the first tests run (``pmsm_bringup.warm``): a test that
  reaches a kernel first waits for its compilation and loads it (pmsm_common.jit).

Any test that creates ROS entities must run inside the private network namespace made by
``scripts/isolated`` (``make test`` does that); outside it the fixtures refuse to start.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent
VENV_BIN = Path(sys.executable).parent


WARM_FROM = 200
_WARMING: list = []


def _worker_domain() -> None:
    """Under pytest-xdist (``-n N``) every worker gets a ROS domain of its own, the session's
    domain plus its index: the graphs of tests run side by side never see each other (every
    process a test starts inherits it), as the graphs of tests run one after the other never
    do."""
    worker = os.environ.get('PYTEST_XDIST_WORKER', '')
    if worker.startswith('gw'):
        base = int(os.environ.get('ROS_DOMAIN_ID', '1'))
        os.environ['ROS_DOMAIN_ID'] = str((base + int(worker[2:])) % 101 + 1)


_worker_domain()


def pytest_collection_finish(session):
    worker = os.environ.get('PYTEST_XDIST_WORKER', 'gw0')
    if len(session.items) >= WARM_FROM and not _WARMING and worker == 'gw0' \
            and not session.config.option.collectonly:
        from pmsm_bringup.warm import start

        _WARMING.extend(start())


def pytest_sessionfinish(session, exitstatus):
    for p in _WARMING:
        if p.poll() is None:
            p.terminate()
        p.wait()


@pytest.fixture(scope='session', autouse=True)
def _private_ros_home(tmp_path_factory):
    """Tests never write into the user's ROS home (~/.ros): the last tune, the identified
    model, node logs go to a folder of the test session (processes inherit it)."""
    old = os.environ.get('ROS_HOME')
    os.environ['ROS_HOME'] = str(tmp_path_factory.mktemp('ros_home'))
    yield
    if old is None:
        os.environ.pop('ROS_HOME', None)
    else:
        os.environ['ROS_HOME'] = old


def _require_netns() -> None:
    if os.environ.get('PMSM_IN_NETNS') != '1':
        pytest.exit('ROS tests must run inside scripts/isolated (use `make test`)', returncode=3)


class RosHarness:
    """A private context with a single-threaded executor for in-process node tests."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes = []

    def add(self, node):
        """Add a node (created with ``context=harness.context``) to the executor."""
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def node(self, name: str, **kwargs):
        """A plain helper node in this context."""
        from rclpy.node import Node

        return self.add(Node(name, context=self.context, **kwargs))

    def spin_until(self, predicate, timeout: float = 5.0) -> bool:
        """Spin until ``predicate()`` is true or ``timeout`` [s] passes; returns the predicate."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return bool(predicate())

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def call(self, client, request, timeout: float = 10.0):
        """Call a service and wait for the answer (None on timeout)."""
        if not client.wait_for_service(timeout_sec=timeout):
            return None
        fut = client.call_async(request)
        self.spin_until(fut.done, timeout)
        return fut.result() if fut.done() else None

    def close(self) -> None:
        for n in self.nodes:
            try:
                self.executor.remove_node(n)
                n.destroy_node()
            except Exception:  # noqa: BLE001 - teardown must not mask the test result
                pass
        self.executor.shutdown(timeout_sec=1.0)
        self.rclpy.try_shutdown(context=self.context)


@pytest.fixture
def ros():
    _require_netns()
    h = RosHarness()
    try:
        yield h
    finally:
        h.close()


class Proc:
    def __init__(self, popen: subprocess.Popen, log: Path) -> None:
        self.popen = popen
        self.log = log

    def output(self) -> str:
        return self.log.read_text(errors='replace') if self.log.exists() else ''

    def wait_for(self, pattern: str, timeout: float = 20.0) -> re.Match | None:
        """Wait until ``pattern`` appears in the output (or the process exits)."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = rx.search(self.output())
            if m:
                return m
            if self.popen.poll() is not None:
                return rx.search(self.output())
            time.sleep(0.05)
        return None

    def signal(self, sig: int) -> None:
        if self.popen.poll() is None:
            os.killpg(self.popen.pid, sig)

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT, then SIGKILL after ``timeout``; returns the exit code."""
        if self.popen.poll() is None:
            self.signal(signal.SIGINT)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.signal(signal.SIGKILL)
                self.popen.wait(5)
        return self.popen.returncode


class Procs:
    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.items: list[Proc] = []

    def start(self, cmd: list[str], name: str | None = None, env: dict | None = None,
              cwd: Path | None = None) -> Proc:
        """Start ``cmd`` (a console script name is looked up in the venv's bin/); an ``env``
        value None removes that variable."""
        exe = VENV_BIN / cmd[0]
        argv = [str(exe), *cmd[1:]] if exe.exists() else list(cmd)
        name = name or Path(cmd[0]).name
        log = self.tmp / f'{name}-{len(self.items)}.log'
        full_env = {k: v for k, v in {**os.environ, 'PYTHONUNBUFFERED': '1',
                                      **(env or {})}.items() if v is not None}
        fh = open(log, 'wb')  # noqa: SIM115 - closed by the process's exit
        p = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, env=full_env,
                             cwd=cwd, start_new_session=True)
        fh.close()
        proc = Proc(p, log)
        self.items.append(proc)
        return proc

    def close(self) -> None:
        for p in reversed(self.items):
            p.stop(timeout=5.0)


@pytest.fixture
def procs(tmp_path):
    _require_netns()
    ps = Procs(tmp_path)
    try:
        yield ps
    finally:
        ps.close()
