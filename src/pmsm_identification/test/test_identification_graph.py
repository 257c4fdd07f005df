"""Graph test: real sim_plant (lockstep), fstpid_controller and identification processes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from pmsm_common.drive import DRIVE
from std_srvs.srv import Trigger

ROOT = Path(__file__).resolve().parents[3]
CONFIG = ROOT / 'src' / 'pmsm_bringup' / 'config'
pytestmark = [pytest.mark.graph, pytest.mark.slow]


@pytest.mark.skipif(not (ROOT / 'src/pmsm_daq_bridge/pmsm_daq_bridge/sim_plant_node.py')
                    .exists(), reason='sim_plant not available')
def test_identify_on_lockstep_sim_plant(procs, ros, tmp_path):
    ns = ['--ros-args', '-r', '__ns:=/pmsm']
    plant = procs.start(['sim_plant', *ns, '--params-file', str(CONFIG / 'sim_plant.yaml'),
                         '-p', 'clock:=lockstep'], name='sim_plant')
    ctrl = procs.start(['fstpid_controller', *ns, '--params-file',
                        str(CONFIG / 'fstpid_controller.yaml')], name='controller')
    model = tmp_path / 'model.yaml'
    ident = procs.start(['identification', *ns, '--params-file',
                         str(CONFIG / 'identification.yaml'),
                         '-p', f'model_path:={model}', '-p', 'chirp.duration:=4.0',
                         '-p', 'validation.duration:=1.0', '-p', 'settle_time:=0.3',
                         '-p', 'service_timeout:=15.0'],
                        name='identification')
    for p, rx in ((plant, 'sim_plant: clock=lockstep'), (ctrl, 'ready'),
                  (ident, 'identification ready')):
        assert p.wait_for(rx, 60.0), p.output()
    node = ros.node('tester', namespace='pmsm')
    res = ros.call(node.create_client(Trigger, 'identification/identify'), Trigger.Request(),
                   timeout=240.0)
    assert res is not None, ident.output()
    assert res.success, res.message + ident.output()
    out = json.loads(res.message)
    # every process's log in a failure: a lockstep record that differs from the deterministic
    # one says why in them (a hold, a block, a late command)
    logs = '\n'.join(f'--- {n}\n{p.output()}' for n, p in
                     (('sim_plant', plant), ('controller', ctrl), ('identification', ident)))
    assert out['best'] == 'p2', logs
    spv = DRIVE.speed_per_volt
    # the plant quantizes command and speed (12 bit); the Table 1 model comes back
    assert out['num'][0] / spv == pytest.approx(DRIVE.model.num[0], rel=5e-3), logs
    assert out['den'][1] == pytest.approx(DRIVE.model.den[1], rel=5e-3), logs
    assert out['den'][2] == pytest.approx(DRIVE.model.den[2], rel=5e-3), logs
    assert out['ts'] == pytest.approx(DRIVE.ts, rel=1e-6)
    assert min(out['mean_fit_percent'][k] for k in ('p2', 'p2z1', 'p3')) > 95.0, logs
    assert model.is_file()
    assert any('acs_tuner not present' in n for n in out['notes'])
    # the real controller was set off and is back in pid
    from rcl_interfaces.srv import GetParameters
    cli = node.create_client(GetParameters, 'fstpid_controller/get_parameters')
    r = ros.call(cli, GetParameters.Request(names=['mode']), timeout=10.0)
    assert r is not None and r.values[0].string_value == 'pid'
    assert 'Traceback' not in ident.output()


@pytest.mark.skipif(not (ROOT / 'src/pmsm_daq_bridge/pmsm_daq_bridge/sim_plant_node.py')
                    .exists(), reason='sim_plant not available')
def test_a_lockstep_identification_is_the_same_in_every_run(procs, ros, tmp_path):
    """Two fresh graphs (lockstep sim_plant at the usb6008 profile's I/O delay and jitter, no
    controller), one identification each, the plant reset first: the same model to the last
    bit. The switches between settles and inputs are made on samples, not on the service's
    20 ms polls of the wall clock (before, the chirp began 29 and 49 samples in, and the
    jitter, drawn per sample, met it elsewhere: the usb6008 demo's model moved by 2 %); the
    reset draws the jitter from its seed again (the samples a lockstep plant makes without
    an answer, one per hold_timeout until the identification starts, are as many as the
    wall clock allows)."""
    ns = ['--ros-args', '-r', '__ns:=/pmsm']
    outs = []
    for k in range(2):
        plant = procs.start(['sim_plant', *ns, '--params-file', str(CONFIG / 'sim_plant.yaml'),
                             '-p', 'clock:=lockstep', '-p', 'io_delay:=0.002', '-p',
                             'io_jitter:=0.001'], name=f'sim_plant{k}')
        ident = procs.start(['identification', *ns, '--params-file',
                             str(CONFIG / 'identification.yaml'),
                             '-p', f'model_path:={tmp_path / f"m{k}.yaml"}', '-p',
                             'figures:=false', '-p', 'chirp.duration:=2.0', '-p',
                             'validation.duration:=0.5', '-p', 'settle_time:=0.2', '-p',
                             'service_timeout:=1.0', '-p', 'reset_plant:=true'],
                            name=f'identification{k}')
        for p, rx in ((plant, 'sim_plant: clock=lockstep'), (ident, 'identification ready')):
            assert p.wait_for(rx, 60.0), p.output()
        node = ros.node(f'tester{k}', namespace='pmsm')
        res = ros.call(node.create_client(Trigger, 'identification/identify'),
                       Trigger.Request(), timeout=240.0)
        assert res is not None and res.success, (res and res.message) + ident.output()
        outs.append(json.loads(res.message))
        ident.stop()
        plant.stop()
    a, b = outs
    assert (a['best'], a['num'], a['den']) == (b['best'], b['num'], b['den']), (a, b)


def test_bad_parameter_at_start_exits_2(procs):
    p = procs.start(['identification', '--ros-args', '-p', 'structures:=[q9]'],
                    name='identification')
    assert p.popen.wait(60) == 2
    out = p.output()
    assert 'unknown model structure' in out and 'Traceback' not in out
