"""Node tests: the identification node against in-test fake plant, controller and tuner."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from pmsm_common.drive import DRIVE
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from pmsm_identification import modelio

FAST = {  # a shorter run than the defaults: 2 s chirp, 0.5 s per validation signal
    'chirp.duration': 2.0, 'validation.duration': 0.5, 'settle_time': 0.2,
}


def _make(ros, tmp_path, overrides=None, controller=True, tuner=True, plant=True,
          loop_node=False, **pk):
    from ident_fakes import FakeController, FakePlant, FakeTuner
    from pmsm_identification.identification_node import IdentificationNode

    params = dict(FAST, model_path=str(tmp_path / 'model.yaml'), service_timeout=1.0)
    params.update(overrides or {})
    over = [Parameter(k, value=v) for k, v in params.items()]
    ctx = dict(context=ros.context, namespace='pmsm')
    nodes = {'ident': ros.add(IdentificationNode(parameter_overrides=over,
                                                 loop_node=loop_node, **ctx))}
    if loop_node:
        nodes['loop'] = ros.add(nodes['ident'].loop)
    if controller:
        nodes['ctrl'] = ros.add(FakeController(**ctx))
    if tuner:
        nodes['tuner'] = ros.add(FakeTuner(**ctx))
    if plant:
        nodes['plant'] = ros.add(FakePlant(**pk, **ctx))
    nodes['client'] = ros.node('tester', namespace='pmsm')
    return nodes


def _identify(ros, n, timeout=120.0):
    cli = n['client'].create_client(Trigger, 'identification/identify')
    return ros.call(cli, Trigger.Request(), timeout=timeout)


@pytest.fixture(autouse=True)
def _fakes_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(Path(__file__).parent))


def test_identify_lockstep_full_run(ros, tmp_path):
    n = _make(ros, tmp_path, noise=0.05)
    res = _identify(ros, n)
    assert res is not None and res.success, res and res.message
    out = json.loads(res.message)
    assert out['best'] == 'p2', out['explanation']
    spv = DRIVE.speed_per_volt
    assert out['num'][0] / spv == pytest.approx(DRIVE.model.num[0], rel=5e-3)
    assert out['den'][1] == pytest.approx(DRIVE.model.den[1], rel=5e-3)
    assert out['den'][2] == pytest.approx(DRIVE.model.den[2], rel=5e-3)
    assert out['ts'] == pytest.approx(DRIVE.ts)
    m = modelio.load_model(tmp_path / 'model.yaml')
    assert m['name'] == 'p2' and m['num'] == pytest.approx(out['num'])
    # the figures come after the answer, which says how many and where
    assert out['figure_dir'] == str(tmp_path / 'identification_figures')
    written = n['ident'].figures_done.result(30)
    figs = sorted(p.name for p in (tmp_path / 'identification_figures').glob('*.png'))
    assert len(written) == out['figures'] == len(figs)
    assert 'identification_data.png' in figs and 'validation_p2.png' in figs \
        and 'sae_p2.png' in figs
    # controller set off during the run and restored after
    assert n['ctrl'].modes == ['pid', 'off', 'pid']   # declared, set off, restored
    assert n['ctrl'].get_parameter('mode').value == 'pid'
    # tuner got the chosen model
    assert list(n['tuner'].get_parameter('model.num').value) == pytest.approx(out['num'])
    assert list(n['tuner'].get_parameter('model.den').value) == pytest.approx(out['den'])
    # exactly one command per speed sample, all inside the DAC range
    plant = n['plant']
    assert plant.extra == 0
    assert min(plant.commands) >= 0.0 and max(plant.commands) <= 5.0
    n_chirp = round((FAST['chirp.duration'] + 0.3) / DRIVE.ts)     # with its 0.3 s tail
    assert len(plant.commands) >= n_chirp + 3 * round(FAST['validation.duration'] / DRIVE.ts)
    assert 'tuner acs_tuner: model set' in out['notes']


def test_busy_and_overspeed_abort_keep_previous_model(ros, tmp_path):
    n = _make(ros, tmp_path, {'max_speed': 120.0, 'chirp.amplitude': 2.0})
    prev = {'model': {'name': 'p2', 'num': [1.0], 'den': [1.0, 2.0, 3.0]}}
    (tmp_path / 'model.yaml').write_text(json.dumps(prev))
    before = (tmp_path / 'model.yaml').read_text()
    cli = n['client'].create_client(Trigger, 'identification/identify')
    assert cli.wait_for_service(timeout_sec=5.0)
    f1 = cli.call_async(Trigger.Request())
    assert ros.spin_until(lambda: len(n['plant'].commands) > 50, 20.0)
    f2 = cli.call_async(Trigger.Request())
    assert ros.spin_until(f2.done, 10.0)
    assert not f2.result().success and 'busy' in f2.result().message
    assert ros.spin_until(f1.done, 60.0)
    r = f1.result()
    assert not r.success and 'max_speed' in r.message and 'aborted at 0 V' in r.message
    assert (tmp_path / 'model.yaml').read_text() == before
    assert list(n['tuner'].get_parameter('model.num').value) == [1.0]
    assert n['ctrl'].get_parameter('mode').value == 'pid'
    # the over-speed sample was answered with 0 V; nothing beyond the limit was commanded
    plant = n['plant']
    i = next(k for k, w in enumerate(plant.speeds) if abs(w) > 120.0)
    assert ros.spin_until(lambda: len(plant.commands) > i, 5.0)     # in flight, maybe
    assert plant.commands[i] == 0.0
    assert plant.extra == 0


def test_chirp_outside_dac_range_sends_nothing(ros, tmp_path):
    n = _make(ros, tmp_path, {'chirp.amplitude': 3.0})
    res = _identify(ros, n, 20.0)
    assert not res.success and 'DAC range' in res.message
    assert n['plant'].commands == []
    assert n['ctrl'].modes == ['pid']   # only the declaration
    assert not (tmp_path / 'model.yaml').exists()


def test_too_little_excitation_and_no_tuner(ros, tmp_path):
    n = _make(ros, tmp_path, {'chirp.amplitude': 0.01, 'validation.signals': ['step']},
              tuner=False)
    res = _identify(ros, n)
    assert not res.success and 'too little excitation' in res.message
    assert n['ctrl'].get_parameter('mode').value == 'pid'
    assert not (tmp_path / 'model.yaml').exists()


def test_no_tuner_still_succeeds(ros, tmp_path):
    n = _make(ros, tmp_path, {'validation.signals': ['step'], 'structures': ['p2']},
              tuner=False, controller=False)
    res = _identify(ros, n)
    assert res.success, res.message
    out = json.loads(res.message)
    assert any('acs_tuner not present' in s for s in out['notes'])
    assert any('controller fstpid_controller not present' in s for s in out['notes'])
    assert (tmp_path / 'model.yaml').exists()


def test_no_plant_times_out(ros, tmp_path):
    n = _make(ros, tmp_path, {'sample_timeout': 0.5}, plant=False)
    res = _identify(ros, n, 20.0)
    assert not res.success and 'no speed sample' in res.message
    assert n['ctrl'].get_parameter('mode').value == 'pid'


def test_refuses_when_someone_else_drives(ros, tmp_path):
    from std_msgs.msg import Float64

    n = _make(ros, tmp_path, controller=False)
    other = ros.node('other_driver', namespace='pmsm')
    other.create_publisher(Float64, 'voltage_command', 10)
    assert ros.spin_until(lambda: n['ident'].count_publishers('/pmsm/voltage_command') >= 2,
                          10.0)
    res = _identify(ros, n, 30.0)
    assert not res.success and 'refusing to drive' in res.message
    assert n['plant'].commands == []


def test_period_estimate():
    import numpy as np
    from pmsm_identification.identification_node import estimate_period

    rng = np.random.default_rng(0)
    st = np.arange(1000) * 1e-3 + rng.uniform(0, 4e-4, 1000)   # jittered deadlines
    assert estimate_period(st) == pytest.approx(1e-3, rel=1e-3)
    gap = np.concatenate([np.arange(500), 600 + np.arange(500)]) * 1e-3
    assert estimate_period(gap) == pytest.approx(1e-3)
    assert math.isnan(estimate_period([0.0, 0.0, 0.0]))


def test_second_run_after_abort_succeeds(ros, tmp_path):
    n = _make(ros, tmp_path, {'max_speed': 120.0, 'chirp.amplitude': 2.0, 'structures': ['p2'],
                              'validation.signals': ['step']})
    r1 = _identify(ros, n)
    assert not r1.success and 'max_speed' in r1.message
    n['ident'].set_parameters([Parameter('max_speed', value=400.0)])
    r2 = _identify(ros, n)
    assert r2.success, r2.message
    assert json.loads(r2.message)['best'] == 'p2'


def test_loop_on_its_own_node(ros, tmp_path):
    """``loop_node=True`` (what ``main`` runs): speed and voltage_command on the child node
    ``identification_loop``; the same safety and one answer per sample."""
    n = _make(ros, tmp_path, {'max_speed': 120.0, 'chirp.amplitude': 2.0, 'structures': ['p2'],
                              'validation.signals': ['step']}, loop_node=True)
    assert n['loop'].get_name() == 'identification_loop'
    assert n['loop'].get_namespace() == '/pmsm'
    r1 = _identify(ros, n)
    assert not r1.success and 'max_speed' in r1.message and 'aborted at 0 V' in r1.message
    plant = n['plant']
    i = next(k for k, w in enumerate(plant.speeds) if abs(w) > 120.0)
    # the answer to that sample was sent before the service's answer, on another topic: it
    # may reach the plant after it
    assert ros.spin_until(lambda: len(plant.commands) > i, 5.0)
    assert plant.commands[i] == 0.0
    n['ident'].set_parameters([Parameter('max_speed', value=400.0)])
    r2 = _identify(ros, n)
    assert r2.success, r2.message
    assert json.loads(r2.message)['best'] == 'p2'
    assert plant.extra == 0
    assert all(0.0 <= c <= 5.0 for c in plant.commands)


def test_outputs_go_under_the_ros_home_not_the_current_directory(ros, tmp_path, monkeypatch):
    """With no model_path the model and figures go to <ROS_HOME>/pmsm/identification; the
    current directory (a source tree, say) gets nothing."""
    home, cwd = tmp_path / 'ros_home', tmp_path / 'cwd'
    cwd.mkdir()
    monkeypatch.setenv('ROS_HOME', str(home))
    monkeypatch.chdir(cwd)
    n = _make(ros, tmp_path, {'model_path': '', 'structures': ['p2'],
                              'validation.signals': ['step']})
    res = _identify(ros, n)
    assert res is not None and res.success, res and res.message
    out = json.loads(res.message)
    base = home / 'pmsm' / 'identification'
    assert out['model_path'] == str(base / 'pmsm_model.yaml')
    assert (base / 'pmsm_model.yaml').is_file()
    n['ident'].figures_done.result(30)
    assert list((base / 'identification_figures').glob('*.png'))
    assert list(cwd.iterdir()) == []


def test_chirp_beyond_the_rate_is_refused_at_start_and_on_set(ros, tmp_path):
    """rate_hz 100 (the USB-6008's loop) with a chirp to 60 Hz: refused at start-up with the
    highest allowed value; a running node refuses 45 Hz and warns at 30 Hz."""
    from pmsm_common.params import ParamError
    from pmsm_identification.identification_node import IdentificationNode

    with pytest.raises(ParamError, match='chirp f1 = 60 Hz .* at most 40 Hz'):
        IdentificationNode(context=ros.context, parameter_overrides=[
            Parameter('rate_hz', value=100.0), Parameter('chirp.f1', value=60.0)])
    with pytest.raises(ParamError, match='square at 40 Hz: a hold of'):
        IdentificationNode(context=ros.context, parameter_overrides=[
            Parameter('rate_hz', value=100.0), Parameter('chirp.f1', value=25.0),
            Parameter('square.frequency', value=40.0)])
    n = _make(ros, tmp_path, {'rate_hz': 100.0, 'chirp.f1': 25.0}, plant=False)
    node = n['ident']
    [r] = node.set_parameters([Parameter('chirp.f1', value=45.0)])
    assert not r.successful and 'at most 40 Hz' in r.reason
    assert node.get_parameter('chirp.f1').value == 25.0
    [r] = node.set_parameters([Parameter('chirp.f1', value=30.0)])
    assert r.successful and node.params['chirp.f1'] == 30.0
    from pmsm_identification.identification_node import rate_warnings
    assert [w for w in rate_warnings(node.params, 100.0) if w.startswith('chirp.f1 = 30 Hz')]


def test_identify_at_100_hz_with_one_sample_delay(ros, tmp_path):
    """A lockstep plant at 100 Hz (the drive profile's model) whose commands act one sample
    late: the chirp at the rate's default end, p2 with delay 1 chosen, Table 1 recovered; the
    answer and the model file carry the delay and the period."""
    from pmsm_identification import excitation

    f1 = excitation.ChirpSpec.for_rate(100.0).f1
    n = _make(ros, tmp_path, {'rate_hz': 100.0, 'chirp.f1': f1, 'chirp.duration': 8.0,
                              'validation.duration': 2.0}, ts=0.01, delay=1, noise=0.05)
    res = _identify(ros, n)
    assert res is not None and res.success, res and res.message
    out = json.loads(res.message)
    assert out['best'] == 'p2d1', out['explanation']
    assert out['delay_samples'] == 1 and out['ts'] == pytest.approx(0.01)
    spv = DRIVE.speed_per_volt
    assert out['num'][0] / spv == pytest.approx(DRIVE.model.num[0], rel=0.01)
    assert out['den'][1] == pytest.approx(DRIVE.model.den[1], rel=0.01)
    assert out['den'][2] == pytest.approx(DRIVE.model.den[2], rel=0.01)
    m = modelio.load_model(tmp_path / 'model.yaml')
    assert m['delay_samples'] == 1 and m['ts'] == pytest.approx(0.01)
    assert max(n['plant'].commands) <= 5.0 and n['plant'].extra == 0


def _torque(limit=4.0, gain=10.0):
    """A drive whose torque follows the command's swing about 2.5 V and saturates at
    ``limit`` [N m]: at limit for |u - 2.5| >= limit / gain."""
    return lambda u: float(np.clip(gain * (u - 2.5), -limit, limit))


def test_chirp_amplitude_lowered_until_the_drive_is_off_its_torque_limit(ros, tmp_path):
    n = _make(ros, tmp_path, {'chirp.amplitude': 1.0, 'torque_limit': 4.0,
                              'chirp.duration': 1.5, 'validation.duration': 0.3,
                              'validation.signals': ['step'], 'structures': ['p2']},
              effort=_torque())
    res = _identify(ros, n)
    assert res.success, res.message
    out = json.loads(res.message)
    lim = out['limits']
    assert lim['torque_measured'] and lim['chirp_amplitude'] == 0.25
    assert [t['amplitude'] for t in lim['tried']] == [1.0, 0.5, 0.25]
    assert lim['tried'][0]['percent'] > 50 and lim['tried'][-1]['percent'] <= 1.0
    assert any('chirp amplitude lowered' in x for x in out['notes'])


def test_a_drive_held_at_its_torque_limit_refuses_with_the_figures(ros, tmp_path):
    n = _make(ros, tmp_path, {'chirp.amplitude': 1.0, 'chirp.adapt': False,
                              'chirp.duration': 1.5, 'torque_limit': 4.0,
                              'validation.signals': ['step'], 'structures': ['p2']},
              effort=_torque())
    res = _identify(ros, n)
    assert not res.success and 'aborted at 0 V' in res.message
    assert 'at its torque limit (4 N m, configured)' in res.message and '1 V' in res.message
    assert not (tmp_path / 'model.yaml').exists()
    assert list(n['tuner'].get_parameter('model.num').value) == [1.0]


def test_a_drive_that_cannot_hold_the_operating_point_says_so(ros, tmp_path):
    n = _make(ros, tmp_path, {'chirp.amplitude': 0.2, 'torque_limit': 4.0,
                              'chirp.duration': 1.5, 'validation.signals': ['step'],
                              'structures': ['p2']}, effort=lambda u: 4.0)
    res = _identify(ros, n)
    assert not res.success and 'cannot hold the operating point' in res.message
    assert 'tried 0.2 V: 100.0 %; 0.1 V: 100.0 %' in res.message
    assert not (tmp_path / 'model.yaml').exists()
