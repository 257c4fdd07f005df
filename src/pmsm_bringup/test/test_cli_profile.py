"""``--profile``: one drive profile for the command and every process it starts."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from pmsm_bringup.cli import profile_from_argv

PMSM = [sys.executable, '-m', 'pmsm_bringup.cli']


def _pmsm(*args, env=None):
    e = dict(os.environ)
    e.pop('PMSM_PROFILE', None)
    e.update(env or {})
    return subprocess.run([*PMSM, *args], capture_output=True, text=True, env=e, timeout=120)


@pytest.mark.parametrize('argv, value', [
    (['margins', '--profile', 'usb6008'], 'usb6008'),
    (['margins', '--profile=rig.yaml'], 'rig.yaml'),
    (['margins', '--', '--profile', 'x'], None),
    (['margins'], None),
])
def test_profile_from_argv(argv, value):
    assert profile_from_argv(argv) == value


def test_margins_runs_at_the_profile_rate():
    gains = '0.05,0.5,0'
    fast = _pmsm('margins', '--gains', gains, '--json')
    slow = _pmsm('margins', '--gains', gains, '--json', '--profile', 'usb6008')
    env = _pmsm('margins', '--gains', gains, '--json', env={'PMSM_PROFILE': 'usb6008'})
    assert fast.returncode in (0, 1) and slow.returncode in (0, 1), fast.stderr + slow.stderr
    f, s, e = (json.loads(r.stdout) for r in (fast, slow, env))
    assert f['ts'] == pytest.approx(1e-3) and s['ts'] == pytest.approx(1e-2)
    assert e == s                   # the option and the environment variable are one mechanism


def test_profile_by_path_and_bad_profiles(tmp_path):
    from pmsm_common.drive import PROFILE_DIR
    rig = tmp_path / 'rig.yaml'
    rig.write_text((PROFILE_DIR / 'usb6008.yaml').read_text().replace('rate_hz: 100.0',
                                                                       'rate_hz: 50.0'))
    r = _pmsm('margins', '--gains', '0.05,0.5,0', '--json', '--profile', str(rig))
    assert json.loads(r.stdout)['ts'] == pytest.approx(0.02)
    for bad, words in [('no_such_rig', "drive profile 'no_such_rig' not found"),
                       (str(tmp_path / 'missing.yaml'), 'not found')]:
        r = _pmsm('margins', '--gains', '0.05,0.5,0', '--profile', bad)
        assert r.returncode == 2 and 'Traceback' not in r.stderr, r.stderr
        assert words in r.stderr and r.stderr.count('\n') == 1
    rig.write_text(rig.read_text().replace('rate_hz: 50.0', 'rate_hz: 400.0'))
    r = _pmsm('margins', '--gains', '0.05,0.5,0', '--profile', str(rig))
    assert r.returncode == 2 and 'exceeds what NI USB-6008' in r.stderr


def test_tune_at_the_usb6008_profile_gives_stable_gains_with_margins(tmp_path):
    env = {'ROS_HOME': str(tmp_path)}
    r = _pmsm('tune', '--json', '--profile', 'usb6008', env=env)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    m = d['margins']
    assert m['rate_hz'] == pytest.approx(100.0) and m['io_delay'] == pytest.approx(0.002)
    assert m['stable'] and m['gain_margin_db'] > 0 and m['phase_margin_deg'] > 0
    assert d['settings']['loop']['io_delay'] == pytest.approx(0.002)
    rec = json.loads((tmp_path / 'pmsm' / 'last_tune.json').read_text())
    assert rec['gains'] == d['gains'] and rec['margins'] == m
    text = _pmsm('tune', '--profile', 'usb6008', env=env)
    assert text.returncode == 0 and 'margins at 100 Hz with 2 ms I/O delay' in text.stdout


def test_tune_refuses_unstable_gains_with_exit_2(tmp_path):
    env = {'ROS_HOME': str(tmp_path)}
    # the 1 kHz search box at 100 Hz, no margin requirement (with it the search is steered to
    # stable gains) and the graph ants alone (with the archive and restarts the search finds
    # stable gains in this box): every candidate is unstable, and the tune refused
    r = _pmsm('tune', '--profile', 'usb6008', '--seed', '1', '--set',
              'encoding.scales=[1.0, 1.0, 1.0]', '--set', 'cost.min_gain_margin_db=0',
              '--set', 'cost.min_phase_margin_deg=0', '--set', 'cost.min_modulus_margin=0',
              '--set', 'acs.archive=0', '--set', 'acs.restart=0', env=env)
    assert r.returncode == 2 and 'Traceback' not in r.stderr, r.stderr
    # 333 evaluations for each of Kp, Ki, Kd and b (the load at the command: b tuned)
    assert 'no candidate passed in 1340 evaluations at 100 Hz with 2 ms I/O delay (unstable' \
        in r.stderr
    assert r.stderr.count('\n') == 1 and r.stdout == ''
    assert not (tmp_path / 'pmsm' / 'last_tune.json').exists()
