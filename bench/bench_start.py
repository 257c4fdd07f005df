"""Benchmarks of start-up: how soon a node is in the graph, and how long the whole commands take.

Node start (always): each node's executable is started as ``ros2 run`` starts it (the console
script: the same entry point as ``install/<pkg>/lib/<pkg>/<exe>``), and the time from the start
of the process to the node's name in the ROS graph (what ``ros2 node list`` shows) is measured
by an observer node in this process; the median of :data:`RUNS`. Side by side, in the same run
and paired run by run: the same executable with ``numba``, ``scipy.signal`` and
``scipy.optimize`` imported before it starts (``_eager``): the imports every node paid at start
before the kernels and scipy's subpackages were loaded at their first use. ``pmsm launch`` (the
whole graph, every node its own process) alike: until all four nodes are listed.

With the real ROS 2 command line (``PMSM_BENCH_ROS2=<prefix of a ros2cli install>``, see
../shared/ROS_CLI.md): ``ros2 run pmsm_daq_bridge sim_plant`` and ``ros2 launch pmsm_bringup
sim.launch.py`` from a colcon install tree built into a temporary folder, the time until
the ros2 daemon lists the node(s), what ``ros2 node list`` answers from then on (a client of
the daemon's interface polls it every 20 ms; a ``ros2 node list`` checks, and its own run time
is a figure of its own); eager baseline alike.

Whole commands (``make bench-fresh``, outside scripts/isolated: the set-ups download from
PyPI; tens of minutes): ``make demo`` in a fresh clone of
this commit with empty package and kernel caches (``from nothing``), in a second fresh clone
with the caches the first one filled, and :data:`SETUP_RUNS` more times in the same clone
(set up: their median); beside them
the same in a fresh clone of the baseline commit (``PMSM_BENCH_BASE``, default the merge base
with ``main``): its set-up installs with pip and compiles every kernel first.
"""

from __future__ import annotations

import os
import resource
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchkit import fig, load_note

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
VENV_BIN = Path(sys.executable).parent
RUNS = 5
SETUP_RUNS = 3
"""``make demo`` runs in the set-up clone (``demo_s_set_up``: their median)."""
NODES = {   # executable -> its node name (pmsm launch / the launch file: under /pmsm)
    'sim_plant': 'sim_plant',
    'fstpid_controller': 'fstpid_controller',
    'identification': 'identification',
    'acs_tuner': 'acs_tuner',
    'recorder': 'recorder',
}
GRAPH = ('sim_plant', 'fstpid_controller', 'identification', 'acs_tuner')
EAGER = ('import numba, scipy.signal, scipy.optimize  # what every node imported at start '
         'before\n')
_complete = True


def complete() -> bool:
    return _complete


class Observer:
    """A node of this process that reads the graph (the DDS discovery ``ros2 node list``
    reads through its daemon)."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.node import Node

        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = Node('bench_start_observer', context=self.ctx)

    def names(self) -> set[str]:
        return {f'{ns.rstrip("/")}/{n}' for n, ns in self.node.get_node_names_and_namespaces()}

    def wait(self, want: set[str], t0: float, proc: subprocess.Popen, timeout: float = 120.0):
        """Seconds from ``t0`` until every name of ``want`` is listed (None: not in time)."""
        while time.perf_counter() - t0 < timeout:
            if want <= self.names():
                return time.perf_counter() - t0
            if proc.poll() is not None:
                return None
            time.sleep(0.002)
        return None

    def gone(self, names: set[str], timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while names & self.names() and time.monotonic() < deadline:
            time.sleep(0.02)

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.ctx)


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        try:
            os.killpg(p.pid, signal.SIGINT)
            p.wait(20)
        except (subprocess.TimeoutExpired, ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(5)


def _eager_env(tmp: Path, env: dict) -> dict:
    d = tmp / 'eager'
    d.mkdir(exist_ok=True)
    (d / 'sitecustomize.py').write_text('try:\n    ' + EAGER + 'except ImportError:\n    pass\n')
    return dict(env, PYTHONPATH=os.pathsep.join([str(d), *filter(None, [env.get('PYTHONPATH')])]))


def _visible(obs: Observer, cmd: list[str], want: set[str], env: dict, log: Path) -> float:
    with open(log, 'ab') as out:
        t0 = time.perf_counter()
        # in the bench's folder: a node that writes where it runs (the recorder's default
        # bags/run_<time>) leaves nothing in the checkout
        p = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT,
                             start_new_session=True, cwd=log.parent)
    try:
        t = obs.wait(want, t0, p)
    finally:
        _stop(p)
    obs.gone(want)
    if t is None:
        raise RuntimeError(f'{cmd[0]}: {sorted(want)} not in the graph: '
                           f'{log.read_text(errors="replace")[-1500:]}')
    return t


def _paired(fn_a, fn_b, runs: int = RUNS) -> tuple[float, float]:
    a, b = [], []
    for _ in range(runs):
        a.append(fn_a())
        b.append(fn_b())
    return statistics.median(a), statistics.median(b)


def node_starts(tmp: Path) -> dict:
    obs = Observer()
    env = dict(os.environ)
    eager = _eager_env(tmp, env)
    out = {}
    try:
        for exe, name in NODES.items():
            want = {f'/bench/{name}'}
            cmd = [str(VENV_BIN / exe), '--ros-args', '-r', '__ns:=/bench', '--log-level',
                   'warn']
            log = tmp / f'{exe}.log'
            now, before = _paired(lambda c=cmd, w=want, lg=log: _visible(obs, c, w, env, lg),
                                  lambda c=cmd, w=want, lg=log: _visible(obs, c, w, eager, lg))
            out[exe] = (now, before)
        cmd = [str(VENV_BIN / 'pmsm'), 'launch', '--clock', 'wall']
        want = {f'/pmsm/{n}' for n in GRAPH}
        log = tmp / 'launch.log'
        out['launch'] = _paired(lambda: _visible(obs, cmd, want, env, log),
                                lambda: _visible(obs, cmd, want, eager, log))
    finally:
        obs.close()
    return out


def _ros2cli(tmp: Path, prefix: Path) -> dict:
    """``ros2 run`` / ``ros2 launch`` from a colcon install tree, timed with ``ros2 node
    list`` of the real command line."""
    build = subprocess.run(
        [str(VENV_BIN / 'colcon'), 'build', '--base-paths', str(ROOT / 'src'), '--build-base',
         str(tmp / 'build'), '--install-base', str(tmp / 'install'), '--event-handlers',
         'console_direct-'], cwd=tmp, capture_output=True, text=True, timeout=900)
    if build.returncode != 0:
        raise RuntimeError(f'colcon build failed: {(build.stdout + build.stderr)[-2000:]}')
    base = dict(os.environ, AMENT_PREFIX_PATH=str(prefix), ROS_HOME=str(tmp / 'ros_home'))
    base.pop('PYTHONPATH', None)
    src = subprocess.run(['bash', '-c', f'. "{tmp}/install/setup.sh" && env -0'], env=base,
                         capture_output=True, timeout=60, check=True).stdout
    env = dict(kv.split('=', 1) for kv in src.decode().split('\0') if '=' in kv)
    env['PATH'] = f'{prefix / "bin"}{os.pathsep}{env.get("PATH", "")}'
    ros2 = str(prefix / 'bin' / 'ros2')
    py = str(prefix / 'bin' / 'python')
    eager = _eager_env(tmp, env)
    subprocess.run([ros2, 'daemon', 'start'], env=env, capture_output=True, timeout=60)

    def one(cmd: list[str], want: set[str], e: dict) -> tuple[float, float]:
        # the daemon polled every 20 ms by a client of its own interface (what `ros2 node
        # list` asks it), started and connected first and released once `want` is absent
        # (a node of the run before may linger in the daemon's graph); then one `ros2 node
        # list` after the daemon listed it, as a check and for its own duration
        poll = subprocess.Popen([py, '-c', DAEMON_POLL, *sorted(want)], env=env,
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            if poll.stdout.readline().strip() != 'absent':
                raise RuntimeError(f'daemon poller: {poll.communicate(timeout=10)}')
            log = tmp / 'ros2cli.log'
            with open(log, 'ab') as out:
                t0 = time.monotonic()
                p = subprocess.Popen(cmd, env=e, stdout=out, stderr=subprocess.STDOUT,
                                     start_new_session=True)
            try:
                poll.stdin.write('go\n')
                poll.stdin.flush()
                line = poll.stdout.readline().split()
                if not line or line[0] != 'listed':
                    raise RuntimeError(f'{cmd}: not listed: '
                                       f'{log.read_text(errors="replace")[-1500:]}')
                t_listed = float(line[1]) - t0
                t1 = time.monotonic()
                r = subprocess.run([ros2, 'node', 'list'], env=env, capture_output=True,
                                   text=True, timeout=60)
                call = time.monotonic() - t1
                if not want <= set(r.stdout.split()):
                    raise RuntimeError(f'the daemon listed {want}, ros2 node list did not: '
                                       f'{r.stdout!r}')
            finally:
                _stop(p)
        finally:
            poll.kill()
            poll.wait()
        return t_listed, call

    calls: list[float] = []

    def timed(cmd, want, e) -> float:
        t, c = one(cmd, want, e)
        calls.append(c)
        return t

    run = [ros2, 'run', 'pmsm_daq_bridge', 'sim_plant', '--ros-args', '-r', '__ns:=/pmsm',
           '-p', 'clock:=wall']
    launch = [ros2, 'launch', 'pmsm_bringup', 'sim.launch.py', 'clock:=wall']
    try:
        out = {'run': _paired(lambda: timed(run, {'/pmsm/sim_plant'}, env),
                              lambda: timed(run, {'/pmsm/sim_plant'}, eager)),
               'launch': _paired(lambda: timed(launch, {f'/pmsm/{n}' for n in GRAPH}, env),
                                 lambda: timed(launch, {f'/pmsm/{n}' for n in GRAPH}, eager))}
        out['node_list_call'] = statistics.median(calls)
        return out
    finally:
        subprocess.run([ros2, 'daemon', 'stop'], env=env, capture_output=True, timeout=60)


DAEMON_POLL = r"""
import sys, time
from ros2cli.node.daemon import DaemonNode
want = set(sys.argv[1:])
def names(d):
    return {(ns.rstrip('/') + '/' + n) for n, ns, *_ in d.get_node_names_and_namespaces()}
with DaemonNode(None) as d:
    while want & names(d):
        time.sleep(0.05)
    print('absent', flush=True)
    sys.stdin.readline()
    t_end = time.monotonic() + 120.0
    while time.monotonic() < t_end:
        if want <= names(d):
            print('listed', time.monotonic(), flush=True)
            break
        time.sleep(0.02)
    else:
        print('timeout', flush=True)
"""
"""The daemon's client of :func:`_ros2cli` (run by the ros2cli install's Python)."""


def _timed(cmd: list[str], cwd: Path, env: dict, log: Path) -> tuple[float, float]:
    """Wall and CPU seconds (user + system of the command and everything it waited for)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    with open(log, 'ab') as out:
        t0 = time.perf_counter()
        r = subprocess.run(cmd, cwd=cwd, env=env, stdout=out, stderr=subprocess.STDOUT,
                           timeout=3600)
        wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        raise RuntimeError(f'{" ".join(cmd)} in {cwd}: exit {r.returncode}: '
                           f'{log.read_text(errors="replace")[-2000:]}')
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def _seconds(walls) -> str:
    return ', '.join(f'{w:.1f}' for w in walls) + ' s'


def fresh_demos(tmp: Path) -> dict:
    """``make demo`` in fresh clones (see the module docstring); returns name -> (wall, cpu)."""
    base_ref = os.environ.get('PMSM_BENCH_BASE') or subprocess.run(
        ['git', 'merge-base', 'HEAD', 'main'], cwd=ROOT, capture_output=True, text=True,
        check=True).stdout.strip()
    head = subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=ROOT, capture_output=True,
                          text=True, check=True).stdout.strip()
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(('VIRTUAL_ENV', 'PYTHONPATH', 'PMSM_NUMBA_CACHE_DIR'))}
    env['PATH'] = os.pathsep.join(p for p in env.get('PATH', '').split(os.pathsep)
                                  if not p.startswith(str(VENV_BIN.parent)))
    caches = dict(env, UV_CACHE_DIR=str(tmp / 'uv_cache'),
                  XDG_CACHE_HOME=str(tmp / 'xdg_cache'), ROS_HOME=str(tmp / 'ros_home'))
    out = {}

    def clone(ref: str, name: str) -> Path:
        d = tmp / name
        subprocess.run(['git', 'clone', '-q', str(ROOT), str(d)], check=True, timeout=600)
        subprocess.run(['git', 'checkout', '-q', ref], cwd=d, check=True, timeout=600)
        return d

    demo = ['make', 'demo']
    for ref, tag in ((head, ''), (base_ref, '_baseline')):
        first = clone(ref, f'clone1{tag}')
        out[f'fresh{tag}'] = _timed(demo, first, caches, tmp / f'demo1{tag}.log')
        # set up: the median of SETUP_RUNS (one run went from 58 to 85 s between two benches
        # of nearly the same code, the host busier)
        ups = [_timed(demo, first, caches, tmp / f'demo1b{tag}_{i}.log')
               for i in range(SETUP_RUNS)]
        out[f'set_up{tag}'] = (statistics.median(w for w, _ in ups),
                               statistics.median(c for _, c in ups))
        out[f'set_up_runs{tag}'] = sorted(w for w, _ in ups)
        second = clone(ref, f'clone2{tag}')
        out[f'second_clone{tag}'] = _timed(demo, second, caches, tmp / f'demo2{tag}.log')
        for d in (first, second):
            shutil.rmtree(d, ignore_errors=True)
        for c in ('uv_cache', 'xdg_cache'):
            shutil.rmtree(tmp / c, ignore_errors=True)
    out['refs'] = (head[:12], base_ref[:12])
    return out


def run() -> dict:
    """Inside ``scripts/isolated`` (``make bench``): the node starts (and ros2cli's). Outside
    it with ``PMSM_BENCH_FRESH=1`` (``make bench-fresh``): the fresh demos only, whose set-up
    downloads from PyPI, which the private network namespace cannot reach; each ``make demo``
    starts its own nodes inside ``scripts/isolated``."""
    global _complete
    in_ns = os.environ.get('PMSM_IN_NETNS') == '1'
    fresh = os.environ.get('PMSM_BENCH_FRESH') == '1'
    if fresh and in_ns:
        raise RuntimeError('PMSM_BENCH_FRESH: the fresh clones set up from PyPI, which this '
                           'private network namespace cannot reach: run `make bench-fresh` '
                           '(outside scripts/isolated; each make demo isolates its nodes)')
    if not fresh and not in_ns:
        raise RuntimeError('the node starts start ROS nodes: run inside scripts/isolated '
                           '(make bench BENCH_ARGS=start)')
    figs = {}
    with tempfile.TemporaryDirectory(prefix='bench_start_') as d:
        tmp = Path(d)
        load = load_note()
        starts = node_starts(tmp) if in_ns else {}
        if not in_ns:
            _complete = False
        for exe, (now, before) in starts.items():
            what = ('pmsm launch --clock wall, until its four nodes are listed'
                    if exe == 'launch' else f'{exe} (venv console script)')
            figs[f'start_visible_s_{exe}'] = fig(
                now, 's', f'{what}: process start to the node(s) in the ROS graph, median of '
                          f'{RUNS}; goal <= 2 s; {load}')
            figs[f'start_visible_s_{exe}_eager'] = fig(
                before, 's', 'the same with numba, scipy.signal and scipy.optimize imported '
                             'first (what each node imported at start before), paired run '
                             'by run')
        prefix = os.environ.get('PMSM_BENCH_ROS2')
        if prefix and in_ns:
            cli = _ros2cli(tmp, Path(prefix))
            call = cli.pop('node_list_call')
            for k, (now, before) in cli.items():
                what = {'run': 'ros2 run pmsm_daq_bridge sim_plant',
                        'launch': 'ros2 launch pmsm_bringup sim.launch.py'}[k]
                figs[f'start_listed_s_ros2_{k}'] = fig(
                    now, 's', f'{what} (colcon install tree) until the ros2 daemon lists it '
                              '(what `ros2 node list` answers from then on; the daemon polled '
                              'every 20 ms on its own interface, then one `ros2 node list` '
                              f'checked), median of {RUNS}; goal <= 2 s; {load_note()}')
                figs[f'start_listed_s_ros2_{k}_eager'] = fig(
                    before, 's', 'the same with the eager imports of before (paired)')
            figs['start_ros2_node_list_call_s'] = fig(
                call, 's', 'one `ros2 node list` (the real ros2cli, daemon running): its own '
                           'run time, what a user waits for the answer, median over the '
                           'checks above')
        else:
            _complete = False
        if os.environ.get('PMSM_BENCH_FRESH') == '1':
            fr = fresh_demos(tmp)
            head, base = fr.pop('refs')
            notes = {
                'fresh': f'`make demo` in a fresh clone of {head}, package and kernel caches '
                         'empty (set-up included); goal <= 150 s',
                'second_clone': 'the same in a second fresh clone, with the package and '
                                'kernel caches the first one filled',
                'set_up': f'`make demo` again in the same clone (set up), the median of '
                          f'{SETUP_RUNS} runs ({_seconds(fr["set_up_runs"])}); goal <= 60 s',
            }
            for k, note in notes.items():
                wall, cpu = fr[k]
                bw, bc = fr[f'{k}_baseline']
                figs[f'demo_s_{k}'] = fig(wall, 's', f'{note}; CPU {cpu:.0f} s; {load_note()}')
                runs = (f' (runs {_seconds(fr["set_up_runs_baseline"])})' if k == 'set_up'
                        else '')
                figs[f'demo_s_{k}_baseline'] = fig(
                    bw, 's', f'the same at the baseline commit {base} (PMSM_BENCH_BASE, default '
                             f'the merge base with main){runs}; CPU {bc:.0f} s')
        else:
            _complete = False
    return figs


if __name__ == '__main__':
    import json

    print(json.dumps(run(), indent=2))
