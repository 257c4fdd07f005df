"""``pmsm launch`` with stand-in node processes: readiness, clean stop, no orphans."""

from __future__ import annotations

import os
import signal
import sys
import time
import uuid
from pathlib import Path

import pytest
import yaml

pytestmark = pytest.mark.graph

STANDIN = Path(__file__).with_name('standin_node.py')
sys.path.insert(0, str(Path(__file__).parent))
from graphkit import child_pids, describe, marked, wait_gone  # noqa: E402


def write_graph(tmp: Path, nodes: dict, grace: float = 3.0, timeout: float = 20.0,
                services: list[str] | None = None) -> Path:
    cfg = {'graph': {
        'namespace': '/pmsm', 'grace': grace, 'ready_timeout': timeout,
        'nodes': {n: {'executable': [sys.executable, str(STANDIN), *args]}
                  for n, args in nodes.items()},
        'services': services or [],
    }}
    path = tmp / 'graph.yaml'
    path.write_text(yaml.safe_dump(cfg))
    return path


def start(procs, tmp_path, nodes, **kw):
    token = f'PMSM_TEST_TOKEN_{uuid.uuid4().hex}'
    cfg = write_graph(tmp_path, nodes, **kw)
    p = procs.start(['pmsm', 'launch', '--config', str(cfg), '--log-dir',
                     str(tmp_path / 'logs')], env={token: '1'})
    return p, token


def test_ready_then_ctrl_c_stops_everything(procs, tmp_path):
    p, token = start(procs, tmp_path, {'alpha': ['reset'], 'beta': ['tune']},
                     services=['alpha/reset', 'beta/tune'])
    assert p.wait_for(r'graph ready', 40), p.output()
    pids = child_pids(p.output())
    assert set(pids) == {'alpha', 'beta'}
    assert all(Path(f'/proc/{q}').exists() for q in pids.values())
    p.signal(signal.SIGINT)
    assert p.popen.wait(20) == 0, p.output()
    assert 'stopped:' in p.output()
    assert wait_gone(token, 5) == []


def test_killed_node_stops_graph_with_message(procs, tmp_path):
    p, token = start(procs, tmp_path, {'alpha': [], 'beta': [], 'gamma': []})
    assert p.wait_for(r'graph ready', 40), p.output()
    pids = child_pids(p.output())
    os.kill(pids['beta'], signal.SIGKILL)
    assert p.popen.wait(20) == 1, p.output()
    out = p.output()
    assert 'node beta killed by signal 9' in out
    assert wait_gone(token, 5) == []
    for q in pids.values():
        assert not Path(f'/proc/{q}').exists() or q not in marked(token)


def test_launcher_killed_children_follow(procs, tmp_path):
    p, token = start(procs, tmp_path, {'alpha': [], 'beta': []})
    assert p.wait_for(r'graph ready', 40), p.output()
    assert len(marked(token)) == 3  # the launcher and two nodes
    pids = child_pids(p.output())
    os.kill(p.popen.pid, signal.SIGKILL)  # the launcher alone, not its group
    p.popen.wait(5)
    left = wait_gone(token, 10)
    assert left == [], (pids, describe(left))


def test_stubborn_node_is_killed_after_grace(procs, tmp_path):
    p, token = start(procs, tmp_path, {'alpha': ['--ignore-sigint'], 'beta': []}, grace=1.0)
    assert p.wait_for(r'graph ready', 40), p.output()
    t0 = time.monotonic()
    p.signal(signal.SIGTERM)
    assert p.popen.wait(20) == 0, p.output()
    assert time.monotonic() - t0 < 10
    assert 'alpha=-9' in p.output()
    assert wait_gone(token, 5) == []


def test_node_dying_at_start_is_reported(procs, tmp_path):
    p, token = start(procs, tmp_path, {'alpha': ['--die-after', '0.2'], 'beta': []},
                     services=['alpha/never'])
    assert p.popen.wait(40) == 1, p.output()
    assert 'node alpha exited with code 3' in p.output()
    assert wait_gone(token, 5) == []


def test_missing_service_times_out(procs, tmp_path):
    p, token = start(procs, tmp_path, {'alpha': ['reset']}, timeout=4.0,
                     services=['alpha/reset', 'alpha/identify'])
    assert p.popen.wait(40) == 1, p.output()
    assert 'still missing: service /pmsm/alpha/identify' in p.output()
    assert wait_gone(token, 5) == []


def test_bad_config_is_exit_2(procs, tmp_path):
    bad = tmp_path / 'graph.yaml'
    bad.write_text('graph: {nodes: {}}\n')
    p = procs.start(['pmsm', 'launch', '--config', str(bad)])
    assert p.popen.wait(20) == 2
    assert 'graph.nodes must be a non-empty mapping' in p.output()
    assert 'Traceback' not in p.output()


# Exec the rest of argv with SIGINT ignored: what a process started in the background of a
# shell script (``pmsm launch ... &``) inherits.
IGNORING_SIGINT = ('import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_IGN); '
                   'os.execv(sys.argv[1], sys.argv[1:])')


def _sigint_ignored(pid: int) -> bool:
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('SigIgn:'):
            return bool(int(line.split()[1], 16) & (1 << (signal.SIGINT - 1)))
    raise AssertionError(f'no SigIgn in /proc/{pid}/status')


def test_launcher_started_with_sigint_ignored_stops_on_sigint(procs, tmp_path):
    token = f'PMSM_TEST_TOKEN_{uuid.uuid4().hex}'
    cfg = write_graph(tmp_path, {'alpha': [], 'beta': []})
    p = procs.start([sys.executable, '-c', IGNORING_SIGINT, str(Path(sys.executable).parent /
                     'pmsm'), 'launch', '--config', str(cfg), '--log-dir',
                     str(tmp_path / 'logs')], name='pmsm_bg', env={token: '1'})
    assert p.wait_for(r'graph ready', 40), p.output()
    pids = child_pids(p.output())
    # the nodes get SIGINT's default back (they stop on the launcher's SIGINT, not SIGTERM)
    assert not any(_sigint_ignored(q) for q in pids.values())
    os.kill(p.popen.pid, signal.SIGINT)
    assert p.popen.wait(20) == 0, p.output()
    assert 'stopped: alpha=0, beta=0' in p.output(), p.output()
    assert wait_gone(token, 5) == []


def _environ(pid: int) -> dict:
    raw = Path(f'/proc/{pid}/environ').read_bytes().split(b'\0')
    return dict(x.decode().partition('=')[::2] for x in raw if b'=' in x)


def test_graph_is_private_by_default_and_says_so(procs, tmp_path):
    """Without ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE, every node of `pmsm launch`
    runs with localhost discovery on this machine's domain; --network opens the subnet; a
    value the user set is kept. (Inside the test's private network namespace throughout.)"""
    from pmsm_common.dds import machine_domain_id

    unset = {'ROS_DOMAIN_ID': None, 'ROS_AUTOMATIC_DISCOVERY_RANGE': None}
    dom = str(machine_domain_id())
    for extra, env, want in [
            ([], unset, ('LOCALHOST', dom)),
            (['--network'], unset, ('SUBNET', dom)),
            ([], {'ROS_DOMAIN_ID': '7', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'},
             ('LOCALHOST', '7'))]:
        token = f'PMSM_TEST_TOKEN_{uuid.uuid4().hex}'
        cfg = write_graph(tmp_path, {'alpha': ['reset']}, services=['alpha/reset'])
        p = procs.start(['pmsm', 'launch', '--config', str(cfg), '--log-dir',
                         str(tmp_path / 'logs'), *extra], env={token: '1', **env})
        assert p.wait_for(r'graph ready', 40), p.output()
        e = _environ(child_pids(p.output())['alpha'])
        assert (e['ROS_AUTOMATIC_DISCOVERY_RANGE'], e['ROS_DOMAIN_ID']) == want
        line = next(ln for ln in p.output().splitlines() if 'graph on ROS domain' in ln)
        assert f'ROS domain {want[1]}' in line and f'discovery {want[0]}' in line
        assert 'DDS security unavailable in this install' in line
        p.signal(signal.SIGINT)
        assert p.popen.wait(20) == 0, p.output()
        assert wait_gone(token, 5) == []


def test_security_requested_on_an_install_without_it_is_refused(procs, tmp_path):
    cfg = write_graph(tmp_path, {'alpha': ['reset']}, services=['alpha/reset'])
    p = procs.start(['pmsm', 'launch', '--config', str(cfg), '--log-dir',
                     str(tmp_path / 'logs')], env={'ROS_SECURITY_ENABLE': 'true'})
    assert p.popen.wait(30) == 2, p.output()
    assert 'no DDS Security plugins' in p.output() and 'Traceback' not in p.output()
