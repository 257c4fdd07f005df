"""A real lockstep run (sim_plant + fstpid_controller + recorder, separate processes),
then `pmsm replay-check` (exact) and `pmsm metrics --json` on the bag it wrote."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from bagkit import read_back  # noqa: E402

pytestmark = [pytest.mark.graph, pytest.mark.slow]
PMSM = str(Path(sys.executable).parent / 'pmsm')


def _pmsm(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([PMSM, *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize('mode', ['pid', 'fstpid'])
def test_lockstep_run_replays_exactly(ros, procs, tmp_path, mode):
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    bag = tmp_path / f'lockstep_{mode}'
    ns = ['--ros-args', '-r', '__ns:=/pmsm']
    rec = procs.start(['recorder', *ns, '-p', f'output:={bag}', '-p', 'flush_interval:=0.2'],
                      name='recorder')
    ctl = procs.start(['fstpid_controller', *ns, '-p', f'mode:={mode}', '-p', 'kp:=0.02',
                       '-p', 'ki:=0.5'], name='controller')
    assert rec.wait_for('parameters of /pmsm/fstpid_controller', 30), rec.output() + \
        ctl.output()
    node = ros.node('experiment', namespace='/pmsm')
    samples = []
    node.create_subscription(JointState, 'speed', lambda m: samples.append(m), 10)
    ref = node.create_publisher(Float64, 'speed_reference', QoSProfile(depth=10))
    assert ros.spin_until(lambda: ref.get_subscription_count() >= 2, 15)
    ref.publish(Float64(data=20 * math.pi))          # 2 V of speed signal
    ros.spin_for(0.2)
    plant = procs.start(['sim_plant', *ns, '-p', 'clock:=lockstep', '-p', 'pause_at:=0.6'],
                        name='sim_plant')
    assert plant.wait_for(r'paused at t=', 90), plant.output()
    ros.spin_for(0.5)
    assert rec.stop(20) == 0, rec.output()
    counts = read_back(bag)
    assert counts['/pmsm/speed'] == 600 and counts['/pmsm/voltage_command'] >= 600
    assert counts['/clock'] >= 600
    p = _pmsm('replay-check', str(bag))
    assert p.returncode == 0, p.stdout + p.stderr
    assert p.stdout.startswith('match (exact): 600 commands compared, 0 differ')
    p = _pmsm('metrics', str(bag), '--json')
    assert p.returncode == 0, p.stderr
    steps = json.loads(p.stdout)['steps']
    assert len(steps) == 1 and steps[0]['reference'] == pytest.approx(20 * math.pi)
    assert steps[0]['samples'] == 600
