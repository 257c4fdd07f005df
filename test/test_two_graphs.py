"""Two graphs on one network (two hosts joined by a veth, the same ROS domain), real processes.

``test/two_graphs_driver.py`` runs a whole loop (sim_plant, fstpid_controller with the graph's
config files, probes) on each host with the environment ``pmsm`` gives a graph:

* by default (localhost discovery) the graphs do not see each other: no conflict anywhere and
  each loop runs on its own;
* opted in to the network (subnet discovery), each graph sees the other's plant and
  controller under the same names: both plants go to 0 V and say which processes, both
  controllers go stale: both drives stay safe.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.graph, pytest.mark.slow]

DRIVER = Path(__file__).resolve().parent / 'two_graphs_driver.py'
SLOP = 0.3     # s: the watch's 50 ms poll plus delivery and scheduling on a loaded machine
HOSTS = ('pmsm_a', 'pmsm_b')


@pytest.fixture(scope='module')
def result(tmp_path_factory):
    import os

    if os.environ.get('PMSM_IN_NETNS') != '1':
        pytest.exit('ROS tests must run inside scripts/isolated (use `make test`)', returncode=3)
    if shutil.which('ip') is None or shutil.which('unshare') is None:
        pytest.skip('needs iproute2 and util-linux unshare')
    out = tmp_path_factory.mktemp('two_graphs') / 'result.json'
    p = subprocess.run(['unshare', '-m', '--propagation', 'private', sys.executable,
                        str(DRIVER), str(out)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0 and out.exists(), p.stdout[-2000:] + p.stderr[-2000:]
    r = json.loads(out.read_text())
    assert 'error' not in r, r['error'] + '\n' + '\n'.join(
        f'--- {k}\n{v[-1500:]}' for m in ('private', 'network') if m in r
        for k, v in r[m]['logs'].items())
    return r


def _conflict_time(log: str, text: str, wall_offset: float) -> float | None:
    m = re.search(r'\[(?:ERROR|INFO)\] \[(\d+\.\d+)\] \[[^\]]+\]: ' + re.escape(text), log)
    return None if m is None else float(m[1]) - wall_offset


def test_private_graphs_do_not_see_each_other(result):
    r = result['private']
    assert 'discovery LOCALHOST' in r['line'], r['line']
    for ns in HOSTS:
        assert r['running'][ns], r['plant_logs'][ns][-1500:]
        for log in (r['plant_logs'][ns], r['controller_logs'][ns]):
            # (a peer of its own graph shows as "not known yet" for a moment at its start)
            assert 'conflict on' not in log and 'more than one process' not in log, \
                log[-1500:]
        assert any(v > 0.0 for _, v in r['applied'][ns][-100:])     # its loop drives it


def test_graphs_opted_in_to_one_network_both_stay_safe(result):
    r = result['network']
    assert 'discovery SUBNET' in r['line'], r['line']
    # the same domain as the private graphs: the machine's own
    assert r['env']['ROS_DOMAIN_ID'] == result['private']['env']['ROS_DOMAIN_ID']
    assert r['conflicts'], {ns: r['plant_logs'][ns][-1500:] for ns in HOSTS}
    for ns in HOSTS:
        log = r['plant_logs'][ns]
        assert 'more than one process publishes as /pmsm/fstpid_controller' in log, log[-1500:]
        t = _conflict_time(log, 'conflict on /pmsm/voltage_command', r['wall_offset'])
        after = [v for tt, v in r['applied'][ns] if t + SLOP < tt < r['t_end']]
        assert len(after) > 100 and all(v == 0.0 for v in after), sorted(set(after))[:10]
        assert 'conflict on /pmsm/speed' in r['controller_logs'][ns], \
            r['controller_logs'][ns][-1500:]
