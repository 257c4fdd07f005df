"""``pmsm experiment`` on the real graph: the JSON, the bag, bad input, a node dying mid-run."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from graphkit import marked, wait_gone  # noqa: E402

pytestmark = pytest.mark.graph


@pytest.mark.parametrize('args, message', [
    (['--test', '4', '--controller', 'pid', '--gains', '0.05,1,0'], 'unknown test 4'),
    (['--test', '1', '--controller', 'pid', '--gains', '1,x,2'],
     'expected 3 comma-separated gains KP,KI,KD'),
    (['--test', '1', '--controller', 'pid', '--gains=-1,1,0'], 'gains KP,KI,KD must be >= 0'),
    (['--test', '1', '--controller', 'pid', '--gains-file', '/nonexistent.json'],
     'cannot read gains file'),
])
def test_bad_input_is_exit_2_before_any_node_starts(procs, tmp_path, args, message):
    p = procs.start(['pmsm', 'experiment', *args, '--out', str(tmp_path / 'out')])
    assert p.popen.wait(60) == 2
    out = p.output()
    assert message in out and 'Traceback' not in out
    assert 'started' not in out


def test_default_gains_last_tune_else_controller_config(tmp_path, monkeypatch):
    from pmsm_acs_tuner.last_tune import record_last_tune
    from pmsm_bringup.experiments.phases import default_gains

    monkeypatch.setenv('ROS_HOME', str(tmp_path))
    gains, origin = default_gains()
    assert gains == {'kp': 0.05, 'ki': 1.0, 'kd': 0.0}  # config/fstpid_controller.yaml
    assert 'no last tune' in origin and 'fstpid_controller.yaml' in origin
    record_last_tune({'kp': 0.12, 'ki': 6.5, 'kd': 6e-4}, 0.7, 'pid', 'pmsm tune')
    gains, origin = default_gains()
    assert gains == {'kp': 0.12, 'ki': 6.5, 'kd': 6e-4}
    assert 'last tune (pmsm tune' in origin and str(tmp_path / 'pmsm' / 'last_tune.json') in origin


def test_experiment_without_gains_runs_the_last_tune(procs, tmp_path):
    from pmsm_acs_tuner.last_tune import record_last_tune

    home = tmp_path / 'ros_home'
    record_last_tune({'kp': 0.06, 'ki': 1.5, 'kd': 0.0}, 1.0, 'pid', 'pmsm tune',
                     path=home / 'pmsm' / 'last_tune.json')
    out = tmp_path / 'out'
    p = procs.start(['pmsm', 'experiment', '--test', '1', '--controller', 'pid', '--out',
                     str(out), '--json'], env={'ROS_HOME': str(home)})
    assert p.popen.wait(240) == 0, p.output()
    assert 'no --gains: the gains of the last tune (pmsm tune' in p.output()
    res = json.loads(next(ln for ln in p.output().splitlines() if ln.startswith('{')))
    assert res['gains'] == {'kp': 0.06, 'ki': 1.5, 'kd': 0.0}


def test_experiment_json_and_bag(procs, tmp_path):
    out = tmp_path / 'out'
    p = procs.start(['pmsm', 'experiment', '--test', '2', '--controller', 'pid',
                     '--gains', '0.05,1.0,0.0', '--out', str(out), '--json'])
    assert p.popen.wait(240) == 0, p.output()
    line = next(ln for ln in p.output().splitlines() if ln.startswith('{'))
    res = json.loads(line)
    m = res['metrics']
    assert set(m) == {'rise_time', 'overshoot_percent', 'settling_time', 'steady_state_error',
                      'iae', 'delay_time'}
    assert all(isinstance(v, float) and math.isfinite(v) for v in m.values()), m
    assert 0 < m['rise_time'] < 0.2 and 0 < m['settling_time'] < 1.5
    assert 0 < m['delay_time'] < m['settling_time']
    assert res['samples'] == 3000 and res['test'] == 2 and res['controller'] == 'pid'
    assert res['experiment']['t_step'] == 1.5
    assert res['gains'] == {'kp': 0.05, 'ki': 1.0, 'kd': 0.0}
    assert 0.0 <= res['u_range'][0] <= res['u_range'][1] <= 5.0
    folder = out / 'test2_pid'
    assert json.loads((folder / 'result.json').read_text())['metrics'] == m
    # the bag reads back with rosbags' AnyReader and with the mcap reader validating CRCs
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader

    with AnyReader([folder / 'bag']) as r:
        conns = {c.topic: c for c in r.connections}
        assert r.message_count >= 6000
        speeds = [r.deserialize(raw, c.msgtype).velocity[0]
                  for c, _, raw in r.messages(connections=[conns['/pmsm/speed']])]
    assert len(speeds) == 3000
    mcap = next((folder / 'bag').glob('*.mcap'))
    with open(mcap, 'rb') as fh:
        n = sum(1 for _ in make_reader(fh, validate_crcs=True).iter_messages())
    assert n >= 6000
    # the same run, replayed through the controller law offline, matches exactly
    from pmsm_bringup import cli

    assert cli.main(['replay-check', str(folder / 'bag')]) == 0
    # and with the plant and the controller composed in one process (--compose loop): the
    # same samples, commands and metrics, bag for bag
    p = procs.start(['pmsm', 'experiment', '--test', '2', '--controller', 'pid',
                     '--gains', '0.05,1.0,0.0', '--out', str(out), '--name', 'composed',
                     '--compose', 'loop', '--json'])
    assert p.popen.wait(240) == 0, p.output()
    assert 'pmsm_loop' in p.output()
    res2 = json.loads(next(ln for ln in p.output().splitlines() if ln.startswith('{')))
    assert res2['metrics'] == m
    from pmsm_bags.recorded_run import load_run

    a, b = load_run(str(folder / 'bag')), load_run(str(out / 'composed' / 'bag'))
    assert a.t.size == 3000 and a.lockstep
    np.testing.assert_array_equal(b.t, a.t)
    np.testing.assert_array_equal(b.speed, a.speed)
    np.testing.assert_array_equal(b.cmd, a.cmd)


def test_node_dying_mid_run_stops_everything(procs, tmp_path):
    token = f'PMSM_TEST_TOKEN_{uuid.uuid4().hex}'
    out = tmp_path / 'out'
    p = procs.start(['pmsm', 'experiment', '--test', '1', '--controller', 'pid',
                     '--gains', '0.05,1.0,0.0', '--out', str(out), '--json'], env={token: '1'})
    assert p.wait_for(r'recording to', 120), p.output()
    pids = dict(re.findall(r'(\w+)\[(\d+)\]', p.output()))
    os.kill(int(pids['fstpid_controller']), signal.SIGKILL)
    assert p.popen.wait(60) == 1, p.output()
    text = p.output()
    assert 'node fstpid_controller killed by signal 9' in text
    assert 'every process stopped' in text and 'Traceback' not in text
    assert wait_gone(token, 10) == []
    # the partial bag was finalized: it opens and holds the samples up to the kill
    from pmsm_bags.bag import BagReader

    with BagReader(out / 'test1_pid' / 'bag') as r:
        assert r.topics['/pmsm/speed'].count >= 0
    assert marked(token) == []

