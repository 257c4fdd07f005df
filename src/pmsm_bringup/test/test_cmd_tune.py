"""``pmsm tune``: JSON summary, determinism, --evaluate of the paper's gains, bad input."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from pmsm_bringup import cli

FAST = ['--iterations', '4', '--ants', '6', '--horizon', '0.3']
# so short a search finds passing gains with some seeds only (pid: 2; fstpid: 0); with the
# others no candidate passes and the tune is refused


def _run(capsys, *argv):
    rc = cli.main(['tune', *argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_json_summary_and_determinism(capsys):
    rc, out, _ = _run(capsys, '--num', '673557.46', '--den', '1,92,22044', '--seed', '2',
                      '--json', *FAST)
    assert rc == 0
    d = json.loads(out)
    # Table 1 has the load at the command: b is tuned with the gains ('auto')
    assert set(d['gains']) == {'kp', 'ki', 'kd', 'setpoint_weight'}
    assert 0.0 <= d['gains']['setpoint_weight'] <= 1.0
    assert {'cost', 'metrics', 'evaluations', 'seconds', 'history'} <= set(d)
    assert d['evaluations'] == 24 and len(d['history']) == 4
    assert {'rise_time', 'overshoot_percent', 'settling_time', 'steady_state_error',
            'iae'} <= set(d['metrics'])
    rc2, out2, _ = _run(capsys, '--num', '673557.46', '--den', '1, 92, 22044', '--seed', '2',
                        '--json', *FAST)
    assert rc2 == 0 and json.loads(out2)['gains'] == d['gains']


def test_a_tune_is_recorded_as_the_last_tune_an_evaluate_is_not(capsys, tmp_path,
                                                                 monkeypatch):
    monkeypatch.setenv('ROS_HOME', str(tmp_path))
    rec = tmp_path / 'pmsm' / 'last_tune.json'
    rc, _, _ = _run(capsys, '--evaluate', '0.127,6.6,0.00063', '--json')
    assert rc == 0 and not rec.exists()
    rc, out, err = _run(capsys, '--seed', '2', '--json', *FAST)
    assert rc == 0 and f'recorded as the last tune in {rec}' in err
    d = json.loads(rec.read_text())
    assert d['gains'] == json.loads(out)['gains'] and d['source'] == 'pmsm tune'


def test_human_summary_and_fstpid_target(capsys):
    rc, out, _ = _run(capsys, '--target', 'fstpid', '--seed', '0', *FAST)
    assert rc == 0 and 'ke=' in out and 'kde=' in out and 'evaluations' in out


def test_paper_gains_do_not_settle(capsys):
    rc, out, _ = _run(capsys, '--evaluate', '60,20,3', '--json')
    assert rc == 1
    d = json.loads(out)
    assert not d['scored'] and d['linear_spectral_radius'] > 1.0
    rc, out, _ = _run(capsys, '--evaluate', '0.16,4.0,0.0009')
    assert rc == 0 and 'settled' in out and '(stable)' in out


@pytest.mark.parametrize('argv, why', [
    (['--num', '1', '--den', '1,-1'], 'not stable'),
    (['--physical-drive', 'x.yaml'], 'for --model physical-small-signal'),
    (['--model', 'physical-small-signal', '--num', '1', '--den', '1,1'], 'not both'),
    (['--model', 'physical-small-signal', '--physical-drive', '/nonexistent.yaml'],
     'cannot read'),
    (['--num', '1'], 'both --num and --den'),
    (['--set', 'acs.ants=0'], 'acs.ants'),
    (['--set', 'nonsense=1'], 'unknown parameter'),
    (['--evaluate', '1,2'], 'needs 4 gains (kp,ki,kd,setpoint_weight); b may be left out'),
    (['--evaluate', '1,2,3,1.5'], 'b must be in [0, 1]'),
    (['--evaluate', '1,-2,3'], '>= 0'),
    (['--params-file', '/nonexistent.yaml'], 'cannot read'),
])
def test_bad_input_exit_2_one_line(capsys, argv, why):
    rc, out, err = _run(capsys, *argv)
    assert rc == 2 and why in err and len(err.strip().splitlines()) == 1 and not out


def test_params_file(capsys, tmp_path):
    f = tmp_path / 'p.yaml'
    f.write_text('/**/acs_tuner:\n  ros__parameters:\n    acs:\n      ants: 5\n'
                 '      iterations: 2\n      seed: 3\n    loop.horizon: 0.2\n')
    rc, out, _ = _run(capsys, '--params-file', str(f), '--json')
    assert rc == 0 and json.loads(out)['evaluations'] == 10


@pytest.mark.parametrize('argv', [['--den', '1', '92', '22044', '--num', '1'],
                                  ['--den', '1,x', '--num', '1'], ['--evaluate', '1,,2']])
def test_lists_are_one_comma_separated_argument(capsys, argv):
    with pytest.raises(SystemExit) as exc:
        cli.main(['tune', *argv])
    assert exc.value.code == 2
    assert 'Traceback' not in capsys.readouterr().err


def test_tune_on_the_physical_small_signal_model(capsys, tmp_path, monkeypatch):
    """``--model physical-small-signal``: the 9th-order state space, tuned without a warning,
    recorded with its zeros and poles."""
    monkeypatch.setenv('ROS_HOME', str(tmp_path))
    with warnings.catch_warnings():
        warnings.simplefilter('error', RuntimeWarning)
        rc, out, _ = _run(capsys, '--model', 'physical-small-signal', '--seed', '1', '--json',
                          '--iterations', '4', '--ants', '6')
    assert rc == 0
    d = json.loads(out)
    assert d['cost'] < d['settings']['cost']['worst'] and d['margins']['stable']
    model = d['settings']['model']
    assert model['order'] == 9 and len(model['poles']) == 9 and len(model['zeros']) == 2
    # the drive's own speed loop takes the load up: none of it at the command
    assert d['settings']['loop']['volts_per_newton_metre'] == 0.0
    rec = json.loads((tmp_path / 'pmsm' / 'last_tune.json').read_text())
    assert rec['gains'] == d['gains'] and rec['model']['order'] == 9


def test_high_order_polynomials_score_as_the_state_space(capsys):
    """The drive's small-signal model as the 10th-order polynomials of the issue (speed
    filter in numerator and denominator, coefficients of 1e31) through --num/--den scores
    given gains as the state space does."""
    from pmsm_common.drive import DRIVE
    from pmsm_daq_bridge.physical import load_physical_drive, small_signal_tf

    drive = load_physical_drive()
    num, den = small_signal_tf(drive)
    filt = [1.0, 1.0 / drive.speed_filter_tau]
    num = np.polymul(num, filt) * DRIVE.speed_per_volt
    den = np.polymul(den, filt)
    assert den.size == 11 and den.max() > 1e30
    gains = ['--evaluate', '0.03,1.45,0.00025', '--json']
    with warnings.catch_warnings():
        warnings.simplefilter('error', RuntimeWarning)
        # --model physical-small-signal has the drive's load path (none at the command)
        rc, out, _ = _run(capsys, '--num', ','.join(repr(float(x)) for x in num), '--den',
                          ','.join(repr(float(x)) for x in den), *gains,
                          '--set', 'loop.volts_per_newton_metre=0.0')
        rc2, out2, _ = _run(capsys, '--model', 'physical-small-signal', *gains)
    assert rc == rc2 == 0
    a, b = json.loads(out), json.loads(out2)
    assert a['model']['order'] == 10 and b['model']['order'] == 9
    assert a['cost'] == pytest.approx(b['cost'], rel=1e-6)
    for k in ('gain_margin_db', 'phase_margin_deg', 'modulus_margin'):
        assert a['margins'][k] == pytest.approx(b['margins'][k], rel=1e-6), k


def test_a_tune_in_which_no_candidate_passed_is_refused_and_not_recorded(capsys, tmp_path,
                                                                         monkeypatch):
    # the 1 kHz box at 100 Hz with 2 ms of delay, no margin requirement: all unstable there
    monkeypatch.setenv('ROS_HOME', str(tmp_path))
    rc, out, err = _run(capsys, '--set', 'loop.ts=0.01', '--set', 'loop.io_delay=0.002',
                        '--set', 'encoding.scales=[1, 1, 1]', '--set',
                        'cost.min_gain_margin_db=0', '--set', 'cost.min_phase_margin_deg=0',
                        '--iterations', '3', '--ants', '6', '--seed', '2', '--json')
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert 'no candidate passed in 18 evaluations' in err and 'unstable' in err
    d = json.loads(out)
    assert d['refused'] and d['evaluations'] == 18 and d['most'] == 'unstable'
    assert sum(d['failures'].values()) == 18
    assert not (tmp_path / 'pmsm' / 'last_tune.json').exists()
