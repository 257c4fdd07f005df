"""The demo's whole path on a short horizon: graph up, identify, tune (PID, then FSTOPID with
Ke and Kde), the experiments, the report; one new run folder; every process stopped."""

from __future__ import annotations

import json
import re
import uuid
from pathlib import Path

import pytest

pytestmark = [pytest.mark.graph, pytest.mark.slow]

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def test_demo_short_path(procs, tmp_path):
    import sys

    sys.path.insert(0, str(ROOT / 'src' / 'pmsm_bringup' / 'test'))
    from graphkit import wait_gone

    token = f'PMSM_TEST_TOKEN_{uuid.uuid4().hex}'
    runs = tmp_path / 'runs'
    # --runs relative, as `make demo` gives it (runs/): every node writes into that folder
    p = procs.start(['pmsm', 'demo', '--short', '--tests', '2', '--runs', 'runs'],
                    env={token: '1'}, cwd=tmp_path)
    assert p.popen.wait(400) == 0, p.output()
    out = p.output()
    for phase in ('graph ready', 'identify:', 'tune: ACS on the PID gains',
                  'tune: ACS on Kp, Ki, Kd, Ke, Kde', 'test2_pid:', 'test2_fstpid:',
                  'test2_fstpid_acs:', 'report:', 'graph stopped'):
        assert phase in out, (phase, out)
    assert wait_gone(token, 10) == []
    (run,) = list(runs.iterdir())
    assert re.fullmatch(r'\d{8}T\d{6}Z', run.name)
    meta = json.loads((run / 'run.json').read_text())
    assert meta['errors'] == [] and meta['short'] is True
    ident = json.loads((run / 'identify.json').read_text())
    assert ident['best'] and ident['den'][0] == 1.0
    tune = json.loads((run / 'tune_pid.json').read_text())
    # the LTI plant has the load at the command: b is tuned with the gains, and runs with them
    assert set(tune['gains']) == {'kp', 'ki', 'kd', 'setpoint_weight'} and tune['history']
    tune_f = json.loads((run / 'tune_fstpid.json').read_text())
    assert {'ke', 'kde'} <= set(tune_f['gains'])
    # the FSTOPID tune starts from this very PID (output scales 0: the PID exactly) and so is
    # never worse on the cost both tunes minimize
    assert tune_f['seed']['from'] == 'pid' and tune_f['seed']['cost'] == tune['cost']
    assert tune_f['cost'] <= tune['cost'], (tune_f['cost'], tune['cost'])
    _check_recorded_gains(run, tune, tune_f)
    for v in ('pid', 'fstpid', 'fstpid_acs'):
        res = json.loads((run / 'experiments' / f'test2_{v}' / 'result.json').read_text())
        assert res['samples'] == 1000 and set(res['metrics']) >= {'rise_time', 'iae'}
        assert (run / 'experiments' / f'test2_{v}' / 'bag' / 'metadata.yaml').is_file()
    assert (run / 'identification' / 'bag' / 'metadata.yaml').is_file()
    # the identification's model and figures in the run folder (not under the ROS home)
    assert Path(ident['model_path']) == (run / 'identification' / 'model.yaml').resolve()
    assert (run / 'identification' / 'model.yaml').is_file()
    figs = sorted((run / 'identification' / 'figures').glob('*.png'))
    assert figs and ident['figures'] == len(figs)
    report = (run / 'report.md').read_text()
    assert f'(identification/figures/{figs[0].name})' in report
    assert '## 5. The paper\'s claim, measured' in report
    assert (run / 'figures' / 'test2_speed.png').is_file()
    assert (run / 'figures' / 'test2_u.png').is_file()


def _check_recorded_gains(run: Path, tune: dict, tune_f: dict) -> None:
    """Every experiment ran the gains its variant names, read from the bag's
    ``/parameter_events`` of the controller (what the controller held at the end of the run):
    the ACS-PID its tune's, FSTOPID (ACS-tuned) every gain its tune applied (the three output
    scales included), FSTOPID (default) the PID tune's Kp, Ki, Kd and b and the controller's
    defaults for each of its own gains (not what the FSTOPID tune left on the controller)."""
    from pmsm_bags.recorded_run import recorded_parameters
    from pmsm_controller.speed_controller import SETTINGS

    from pmsm_controller import controllers

    defaults = {p.name: p.default for p in SETTINGS}
    fz = controllers.get('fstpid').gains
    applied = tune_f.get('applied_gains') or tune_f['gains']
    assert set(applied) == {*fz, 'setpoint_weight'}
    want = {'pid': {'mode': 'pid', **(tune.get('applied_gains') or tune['gains'])},
            'fstpid_acs': {'mode': 'fstpid', **applied},
            'fstpid': {'mode': 'fstpid', **(tune.get('applied_gains') or tune['gains']),
                       **{g: defaults.get(g, controllers.GAINS[g].default) for g in fz
                          if g not in ('kp', 'ki', 'kd')}}}
    for v, gains in want.items():
        rec = recorded_parameters(str(run / 'experiments' / f'test2_{v}' / 'bag'))
        got = {k: rec[k] for k in gains}
        assert got == gains, (v, got, gains)


def test_demo_short_path_on_the_physical_plant(procs, tmp_path):
    """--plant physical: the same path on sim_plant's physical model, then the same gains on
    the identified model offline, and the report's gap section."""
    runs = tmp_path / 'runs'
    p = procs.start(['pmsm', 'demo', '--short', '--plant', 'physical', '--tests', '1',
                     '--no-fuzzy-tune', '--runs', str(runs)])
    assert p.popen.wait(400) == 0, p.output()
    out = p.output()
    for phase in ('identify:', 'test1_pid:', 'test1_fstpid:', 'sim-to-model gap', 'report:'):
        assert phase in out, (phase, out)
    (run,) = list(runs.iterdir())
    meta = json.loads((run / 'run.json').read_text())
    assert meta['errors'] == [] and meta['plant'] == 'physical'
    assert meta['overrides']['sim_plant']['model'] == 'physical'
    gap = json.loads((run / 'sim_gap.json').read_text())
    for v in ('pid', 'fstpid'):
        row = gap['tests']['1'][v]
        assert set(row['physical']) >= {'settling_time', 'iae'}
        assert set(row['identified']) >= {'settling_time', 'iae'}
    assert gap['identified_fit_percent'] is not None
    assert {'identified', 'physical_small_signal'} <= set(gap['margins'])
    report = (run / 'report.md').read_text()
    assert '## 6. Sim-to-model gap' in report and 'plant: **physical**' in report
