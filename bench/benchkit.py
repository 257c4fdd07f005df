"""The bench toolkit every group (``bench_<group>.py``) uses: timers, the CPU and memory of a
process, starting and stopping processes, and the figures and their file.

* timers: :func:`timed`, :func:`best_time`, :func:`median_time` (wall time of a callable),
  :func:`best_thread_time` (this thread's CPU time), :func:`percentile`;
* a process's CPU and memory from ``/proc/<pid>/stat``: :func:`cpu_seconds`,
  :func:`cpu_rss`, :class:`CpuMeter` (% of one core over a span);
* processes: :func:`node_command` (a node's command line), :func:`start`, :func:`stop`,
  :func:`wait_for_line` (a line in a process's log);
* figures: :func:`fig` (one figure), :func:`write_results` (merged into
  ``bench/results.json`` under a file lock), :func:`main` (a group run on its own),
  :func:`load_note` (the machine's load for a note).
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import platform
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ['HERE', 'ROOT', 'CONFIG', 'VENV_BIN', 'RESULTS', 'fig', 'timed', 'best_time',
           'median_time', 'best_thread_time', 'percentile', 'cpu_seconds', 'cpu_rss', 'CpuMeter',
           'node_command', 'start', 'stop', 'wait_for_line', 'write_results', 'main',
           'load_note']

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CONFIG = ROOT / 'src' / 'pmsm_bringup' / 'config'
"""The graph's parameter files (``<node>.yaml``)."""
VENV_BIN = Path(sys.executable).parent
"""Where the nodes' executables are (the venv's bin/)."""
RESULTS = HERE / 'results.json'
CLK_TCK = os.sysconf('SC_CLK_TCK')
PAGE = os.sysconf('SC_PAGE_SIZE')


# -- figures -----------------------------------------------------------------------------------
def fig(value, unit: str, note: str) -> dict:
    """One figure of ``bench/results.json``: ``{'value', 'unit', 'note'}``."""
    return {'value': float(value), 'unit': unit, 'note': note}


def write_results(figures: dict, group_of: dict, complete: bool = True) -> dict:
    """Merge ``figures`` (``{name: figure}``, each of the group ``group_of[name]``) into
    ``bench/results.json`` under a file lock; returns the whole file's data.

    A group measured again (``complete``) owns exactly the figures it gave now: one it no
    longer gives (renamed, dropped) goes, instead of standing beside the new ones as if
    current; an incomplete run (its environment narrowed it) keeps the others."""
    with open(HERE / '.results.lock', 'w') as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        data = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
        redone = set(group_of.values()) if complete else set()
        for k, g in list(data.get('groups', {}).items()):
            if g in redone and k not in figures:
                data['groups'].pop(k)
                data.get('figures', {}).pop(k, None)
        data.setdefault('figures', {}).update(figures)
        data.setdefault('groups', {}).update(group_of)
        data['figures'] = dict(sorted(data['figures'].items()))
        data['machine'] = {
            'cpus': os.cpu_count(),
            'python': platform.python_version(),
            'platform': platform.platform(),
            'measured': time.strftime('%Y-%m-%d'),
        }
        tmp = RESULTS.with_suffix('.tmp')
        tmp.write_text(json.dumps(data, indent=2, sort_keys=False) + '\n')
        tmp.replace(RESULTS)
        return data


def main(run: Callable[[], dict]) -> None:
    """A group run on its own (``python bench/bench_<group>.py``): its figures as JSON on
    stdout (``make bench`` writes them into results.json)."""
    print(json.dumps(run(), indent=2, default=str))


def _cpu_times() -> tuple[int, int] | None:
    # (steal, total) jiffies of all CPUs since boot (/proc/stat), None where unreadable
    try:
        with open('/proc/stat') as f:
            v = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return (v[7] if len(v) > 7 else 0), sum(v[:8])


_START_TIMES = _cpu_times()


def load_note() -> str:
    """The load average (1, 5, 15 min) and the core count, for a figure's note; on a virtual
    machine whose host took CPU time away since this bench process started, that share
    (``steal`` of /proc/stat: the guest ready to run, the host running something else)."""
    a, b, c = os.getloadavg()
    note = f'load avg {a:.1f}/{b:.1f}/{c:.1f} on {os.cpu_count()} cores'
    now = _cpu_times()
    if _START_TIMES is not None and now is not None and now[1] > _START_TIMES[1]:
        share = 100.0 * (now[0] - _START_TIMES[0]) / (now[1] - _START_TIMES[1])
        if share >= 0.05:
            note += f'; the host took {share:.1f} % of the CPU time (steal) since the bench began'
    return note


# -- timers ------------------------------------------------------------------------------------
def timed(fn: Callable[[], Any], repeat: int) -> tuple[list[float], Any]:
    """The wall time of each of ``repeat`` calls of ``fn`` [s], and the last call's result."""
    ts, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return ts, out


def best_time(fn: Callable[[], Any], repeat: int = 5) -> float:
    """The fastest of ``repeat`` calls of ``fn`` [s] (the least disturbed by other load)."""
    return min(timed(fn, repeat)[0])


def median_time(fn: Callable[[], Any], repeat: int) -> tuple[float, Any]:
    """The median of ``repeat`` calls of ``fn`` [s], and the last call's result."""
    import numpy as np

    ts, out = timed(fn, repeat)
    return float(np.median(ts)), out


def best_thread_time(fn: Callable[[], Any], repeat: int = 3) -> float:
    """The least CPU time of this thread over ``repeat`` calls of ``fn`` [s] (single-threaded
    calls: what one core delivers when it is not shared)."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.thread_time()
        fn()
        best = min(best, time.thread_time() - t0)
    return best


def percentile(a, q: float) -> float:
    """The ``q``-th percentile of ``a`` (nan when ``a`` is empty)."""
    import numpy as np

    a = np.asarray(a)
    return float(np.percentile(a, q)) if a.size else math.nan


# -- a process's CPU and memory ----------------------------------------------------------------
def _stat(pid: int) -> list[str]:
    with open(f'/proc/{pid}/stat') as f:
        return f.read().rsplit(')', 1)[1].split()


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of process ``pid`` so far [s] (``/proc/<pid>/stat``)."""
    fields = _stat(pid)
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def cpu_rss(pid: int) -> tuple[float, float]:
    """(user + system CPU [s], resident memory [MiB]) of process ``pid``."""
    fields = _stat(pid)
    return (int(fields[11]) + int(fields[12])) / CLK_TCK, int(fields[21]) * PAGE / 2**20


class CpuMeter:
    """The CPU a process uses from now on: :meth:`percent` is its CPU time since the meter
    was made (or :meth:`restart`) over the wall time, in % of one core."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.restart()

    def restart(self) -> None:
        self.cpu0, self.t0 = cpu_seconds(self.pid), time.monotonic()

    def seconds(self) -> tuple[float, float]:
        """(CPU seconds, wall seconds) since the start."""
        return cpu_seconds(self.pid) - self.cpu0, time.monotonic() - self.t0

    def percent(self) -> float:
        cpu, wall = self.seconds()
        return 100.0 * cpu / wall


# -- processes ---------------------------------------------------------------------------------
def node_command(exe: str, ns: str, *extra: str, node: str | None = None,
                 config: bool = True) -> list[str]:
    """The command line of node executable ``exe`` of the venv in namespace ``ns``, named
    ``node`` (``-r __node:=``; None: its default name), with its parameter file
    ``config/<exe>.yaml`` if there is one (``config``), then ``extra`` (more ``--ros-args``)."""
    cmd = [str(VENV_BIN / exe), '--ros-args', '-r', f'__ns:={ns}']
    if node is not None:
        cmd += ['-r', f'__node:={node}']
    cfg = CONFIG / f'{exe}.yaml'
    if config and cfg.exists():
        cmd += ['--params-file', str(cfg)]
    return [*cmd, *extra]


def start(cmd: list[str], log: Path | None = None, nice: int | None = None,
          env: dict | None = None, stdout=None) -> subprocess.Popen:
    """Start ``cmd`` in a session (process group) of its own, its output into ``log`` (None:
    discarded; ``stdout``: a pipe instead), unbuffered (``PYTHONUNBUFFERED``, unless ``env``
    is given), at niceness ``nice``."""
    env = dict(os.environ, PYTHONUNBUFFERED='1') if env is None else env
    pre = (lambda: os.nice(nice)) if nice else None
    if stdout is not None or log is None:
        return subprocess.Popen(cmd, stdout=stdout or subprocess.DEVNULL,
                                stderr=subprocess.STDOUT if stdout else subprocess.DEVNULL,
                                start_new_session=True, env=env, preexec_fn=pre)
    with open(log, 'wb') as fh:          # the child keeps its copy
        return subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT,
                                start_new_session=True, env=env, preexec_fn=pre)


def stop(p: subprocess.Popen, timeout: float = 20.0,
         before_kill: Callable[[], None] | None = None) -> int | None:
    """Stop a process started by :func:`start`: SIGINT to its process group, at most
    ``timeout`` s for it to exit, then (``before_kill`` first, e.g. a stack dump) SIGKILL.
    Returns its exit code (-9 when it had to be killed; None if not reaped 5 s after)."""
    if p.poll() is None:
        try:
            os.killpg(p.pid, signal.SIGINT)
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            if before_kill is not None:
                before_kill()
            os.killpg(p.pid, signal.SIGKILL)
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                # not reaped yet (a starved machine): it is killed, and what was measured
                # must not be lost for it
                print(f'pid {p.pid}: not gone 5 s after SIGKILL', file=sys.stderr)
        except ProcessLookupError:
            p.wait(5)
    return p.returncode


def wait_for_line(log: Path, pattern: str, p: subprocess.Popen, timeout: float,
                  idle: Callable[[], None] | None = None) -> re.Match:
    """The first match of the regular expression ``pattern`` in the log of process ``p``,
    within ``timeout`` s (``idle`` is called between looks: default 50 ms of sleep); a
    RuntimeError with the log's end if it does not come or ``p`` ends first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = re.search(pattern, log.read_text(errors='replace'))
        if m:
            return m
        if p.poll() is not None:
            break
        if idle is None:
            time.sleep(0.05)
        else:
            idle()
    raise RuntimeError(f'{pattern!r} not seen in {log.name}: '
                       f'{log.read_text(errors="replace")[-2000:]}')
