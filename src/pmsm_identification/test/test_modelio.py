"""Model YAML loading refuses malformed models with a clear ValueError."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from pmsm_identification.modelio import load_model

from pmsm_identification import modelio

GOOD = {'model': {'name': 'p2', 'num': [21440.0], 'den': [1.0, 92.0, 22044.0],
                  'delay_samples': 0, 'ts': 0.001}}


def _write(tmp_path, doc) -> str:
    p = tmp_path / 'model.yaml'
    p.write_text(yaml.safe_dump(doc))
    return str(p)


def test_good_model_loads_as_floats(tmp_path):
    m = load_model(_write(tmp_path, GOOD))
    assert m['num'] == [21440.0] and m['den'] == [1.0, 92.0, 22044.0]


@pytest.mark.parametrize('key,value,match', [
    ('den', None, 'model.den must be a list'),
    ('num', {'a': 1}, 'model.num must be a list'),
    ('den', ['x', 1.0], 'model.den is not a list of numbers'),
    ('den', [0.0, 0.0], 'den'),
    ('den', [1.0, float('nan')], 'finite'),
    ('num', [1.0, 2.0, 3.0, 4.0], 'improper'),
    ('den', True, 'model.den must be a list'),
])
def test_malformed_models_are_refused(tmp_path, key, value, match):
    doc = {'model': dict(GOOD['model'], **{key: value})}
    with pytest.raises(ValueError, match=match):
        load_model(_write(tmp_path, doc))


def test_non_utf8_file_is_refused(tmp_path):
    p = tmp_path / 'model.yaml'
    p.write_bytes(b'model: \xff\xfe\n')
    with pytest.raises(ValueError, match='not UTF-8'):
        load_model(p)


def test_output_paths_default_under_the_ros_home_never_the_cwd(monkeypatch, tmp_path):
    monkeypatch.setenv('ROS_HOME', str(tmp_path / 'rh'))
    monkeypatch.chdir(tmp_path)
    base = tmp_path / 'rh' / 'pmsm' / 'identification'
    assert modelio.default_output_dir() == base
    assert modelio.output_paths() == (base / 'pmsm_model.yaml',
                                      base / 'identification_figures')
    assert modelio.output_paths('m.yaml', 'figs') == (base / 'm.yaml', base / 'figs')
    assert modelio.output_paths('/abs/m.yaml') == (Path('/abs/m.yaml'),
                                                   Path('/abs/identification_figures'))
    monkeypatch.delenv('ROS_HOME')
    monkeypatch.setenv('HOME', str(tmp_path / 'home'))
    assert modelio.default_output_dir() == tmp_path / 'home' / '.ros' / 'pmsm' / 'identification'


def test_ts_and_delay_round_trip(tmp_path):
    """save_model -> load_model keeps the chosen model's delay and period (what the tuner
    side reads with it), from a fit of a delayed plant at 100 Hz."""
    import numpy as np
    from pmsm_common.drive import DRIVE

    from pmsm_identification import excitation, synthetic, validation

    ts = 0.01
    num, den = synthetic.table1_tf()
    u = excitation.chirp(excitation.ChirpSpec.for_rate(1 / ts, duration=6.0), ts)
    y = synthetic.measure(num, den, u, ts, delay=2, rng=np.random.default_rng(4))
    res = validation.identify(u, y, ts, structures=['p2'], fractional=False)
    summ = modelio.summary(res, DRIVE.speed_per_volt)
    m = load_model(modelio.save_model(tmp_path / 'm.yaml', summ))
    assert m['name'] == 'p2d2' and m['delay_samples'] == 2 and isinstance(m['delay_samples'], int)
    assert m['delay_s'] == pytest.approx(2 * ts)
    assert m['ts'] == ts and isinstance(m['ts'], float)
    best = next(c for c in summ['models'] if c['name'] == summ['best'])
    assert m['num'] == best['num'] and m['den'] == best['den']


def test_delay_and_ts_defaults_and_refusals(tmp_path):
    m = load_model(_write(tmp_path, {'model': {'num': [1.0], 'den': [1.0, 2.0]}}))
    assert m['delay_samples'] == 0 and 'ts' not in m
    m = load_model(_write(tmp_path, {'model': dict(GOOD['model'], delay_samples=1.5)}))
    assert m['delay_samples'] == 1.5
    for key, value, match in (('delay_samples', -1, 'delay_samples must be a number'),
                              ('delay_samples', float('nan'), 'delay_samples must be a number'),
                              ('delay_samples', True, 'delay_samples must be a number'),
                              ('delay_samples', 'two', 'delay_samples must be a number'),
                              ('ts', 0.0, 'model.ts must be a positive period'),
                              ('ts', 'fast', 'model.ts must be a positive period')):
        doc = {'model': dict(GOOD['model'], **{key: value})}
        with pytest.raises(ValueError, match=match):
            load_model(_write(tmp_path, doc))


def test_measurement_round_trip_and_tuner_parameters(tmp_path):
    import numpy as np
    from pmsm_common.drive import DRIVE

    from pmsm_identification import excitation, frequency, synthetic, validation

    ts = DRIVE.ts
    num, den = synthetic.table1_tf()
    spec = excitation.ChirpSpec.for_rate(1 / ts, duration=3.0, amplitude=0.5)
    u = excitation.chirp(spec, ts)
    u = np.concatenate([u, np.full(300, u[0])])
    y = synthetic.measure(num, den, u, ts, delay=1, rng=np.random.default_rng(4))
    frf = frequency.estimate_frf(u, y, ts, (spec.f0, spec.f1))
    res = validation.identify(u, y, ts, structures=['p2'], frf=frf)
    summ = modelio.summary(res, DRIVE.speed_per_volt, limits={'torque_measured': False})
    path = modelio.save_model(tmp_path / 'm.yaml', summ)
    back = modelio.load_summary(path)
    f2 = modelio.measurement(back)
    np.testing.assert_allclose(f2.h, frf.h, rtol=1e-12)
    assert back['limits'] == {'torque_measured': False}
    tp = modelio.tuner_parameters(back)
    assert tp['model.delay'] == pytest.approx(res.model().delay_s)
    assert tp['model.ts'] == ts and len(tp['model.frf.w']) == frf.w.size
    assert tp['model.band'] == back['measurement']['band']
    assert len(tp['model.error_bound']) == frf.w.size
    # nothing trusted: no measurement for the tuner
    back['measurement']['band'] = None
    assert modelio.tuner_parameters(back)['model.frf.w'] == [0.0]
