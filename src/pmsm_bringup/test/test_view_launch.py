"""``pmsm launch --view``: the live view starts with the graph (its entry ``graph.view`` of
graph.yaml, config/view.yaml), serves the running loop to a Foxglove-protocol client and stops
with the graph. The graph is the package's graph.yaml reduced to the loop (sim_plant and
fstpid_controller), so the test starts what the view needs, nothing else."""

from __future__ import annotations

import re
import signal
import sys
from pathlib import Path

import pytest
import yaml

pytestmark = pytest.mark.graph

CONFIG = Path(__file__).resolve().parents[1] / 'config'
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / 'pmsm_bags' / 'test'))
from foxglove_kit import FoxgloveClient  # noqa: E402


def _loop_graph(tmp: Path) -> Path:
    doc = yaml.safe_load((CONFIG / 'graph.yaml').read_text())
    g = doc['graph']
    g['nodes'] = {n: g['nodes'][n] for n in ('sim_plant', 'fstpid_controller')}
    g['services'] = ['sim_plant/reset', 'fstpid_controller/reset']
    for e in [*g['nodes'].values(), g['recorder'], g['view']]:
        e['config'] = str(CONFIG / e['config'])
    path = tmp / 'graph.yaml'
    path.write_text(yaml.safe_dump(doc))
    return path


def test_pmsm_launch_view_serves_the_loop(procs, tmp_path):
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    logs = tmp_path / 'logs'
    p = procs.start(['pmsm', 'launch', '--config', str(_loop_graph(tmp_path)), '--clock',
                     'wall', '--view', '--set', 'view.port=0', '--log-dir', str(logs)])
    assert p.wait_for(r'graph ready', 90), p.output()
    assert 'view' in re.search(r'graph ready.*', p.output()).group(0)
    m = re.search(r'serving ws://127\.0\.0\.1:(\d+)', (logs / 'view.log').read_text())
    assert m, (logs / 'view.log').read_text()
    with FoxgloveClient(f'ws://127.0.0.1:{m.group(1)}') as cli:
        sid = cli.subscribe('/pmsm/speed')
        frames = cli.wait_messages(sid, 50, 30.0)
        assert len(frames) >= 50, (logs / 'view.log').read_text()
        assert {'/pmsm/view/gains', '/pmsm/view/acs_progress', '/pmsm/voltage_command',
                '/pmsm/sim_plant/applied_voltage'} <= cli.topics()
    assert all(deserialize_message(d, JointState).name == ['motor'] for _, d in frames)
    p.signal(signal.SIGINT)
    assert p.popen.wait(30) == 0, p.output()
    assert re.search(r'stopped:.*view=0', p.output()), p.output()
