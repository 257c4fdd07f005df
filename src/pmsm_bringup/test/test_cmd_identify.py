"""`pmsm identify --bag`: bags written with rosbags' rosbag2 Writer (MCAP storage)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pmsm_common.drive import DRIVE

from pmsm_bags import series
from pmsm_bringup import cli
from pmsm_identification import excitation as ex
from pmsm_identification import synthetic

TS = DRIVE.ts
SPV = DRIVE.speed_per_volt
K, (_, B, C) = DRIVE.model.num[0], DRIVE.model.den     # Table 1, speed-V per V


def write_bag(path, u, y, t0=1.7e9, speed_topic='/pmsm/speed',
              cmd_topic='/pmsm/voltage_command'):
    """Lockstep-like log: sample k at t0 + k ts + 0.1 ms, its answer u[k] 0.3 ms later."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    js, f64 = 'sensor_msgs/msg/JointState', 'std_msgs/msg/Float64'
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        cs = w.add_connection(speed_topic, js, typestore=store)
        cc = w.add_connection(cmd_topic, f64, typestore=store)
        for k in range(len(u)):
            tk = k * TS
            stamp = T['builtin_interfaces/msg/Time'](sec=int(tk),
                                                     nanosec=int(round((tk % 1) * 1e9)))
            msg = T[js](header=T['std_msgs/msg/Header'](stamp=stamp, frame_id=''),
                        name=['motor'], position=np.zeros(1), velocity=np.array([y[k]]),
                        effort=np.zeros(0))
            t_ns = int(round((t0 + tk + 1e-4) * 1e9))
            w.write(cs, t_ns, store.serialize_cdr(msg, js))
            w.write(cc, t_ns + 300_000, store.serialize_cdr(T[f64](data=float(u[k])), f64))
    return path


def _plant_record(u, seed):
    num, den = synthetic.table1_tf(SPV)
    return synthetic.measure(num, den, u, TS, noise_v=0.01, rng=np.random.default_rng(seed))


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp('bags')
    u = ex.chirp(ex.ChirpSpec(duration=8.0), TS)
    uv = np.concatenate([ex.step(1.0, TS, 0.0, 2.0, 0.05), ex.square(1.0, TS, 1.0, 3.0, 2.0)])
    return {'chirp': write_bag(d / 'chirp', u, _plant_record(u, 1)),
            'val': write_bag(d / 'val', uv, _plant_record(uv, 2))}


def _run(capsys, *argv):
    code = cli.main(['identify', *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def test_read_series_and_alignment(bags):
    s = series.read_series(bags['chirp'], ['/pmsm/speed', '/pmsm/voltage_command'])
    sp, cmd = s['/pmsm/speed'], s['/pmsm/voltage_command']
    assert len(sp) == len(cmd) == 8000
    np.testing.assert_allclose(sp.stamp[:3], [0.0, 1e-3, 2e-3])
    u, y, st = series.hold_align(cmd, sp)
    np.testing.assert_allclose(u, ex.chirp(ex.ChirpSpec(duration=8.0), TS))
    assert y.size == 8000


def test_identify_json_with_validation_bag(bags, capsys):
    code, out, err = _run(capsys, '--bag', bags['chirp'], '--validate', bags['val'], '--json')
    assert code == 0, err
    doc = json.loads(out)
    assert doc['best'] == 'p2', doc['explanation']
    # every structure, each at the delay the search chose (p1 takes one to mimic a pole)
    assert {m['name'].split('d')[0] for m in doc['models']} == {'p1', 'p2', 'p2z1', 'p3'}
    p2 = next(m for m in doc['models'] if m['name'] == 'p2')
    assert p2['delay_samples'] == 0
    assert p2['den'][0] == 1.0
    assert p2['paper']['num'][0] == pytest.approx(K, rel=5e-3)
    assert p2['num'][0] == pytest.approx(K * SPV, rel=5e-3)
    assert p2['den'][1] == pytest.approx(B, rel=5e-3)
    assert p2['den'][2] == pytest.approx(C, rel=5e-3)
    assert p2['fit_percent']['validation'] >= 95.0
    assert p2['sae']['validation'] > 0 and len(p2['num_std']) == 1 and len(p2['den_std']) == 3
    assert doc['ts'] == pytest.approx(TS)


def test_identify_holdout_and_outputs(bags, capsys, tmp_path):
    code, out, err = _run(capsys, '--bag', bags['chirp'], '--structures', 'p1,p2',
                          '--out', tmp_path / 'm.yaml', '--figures', tmp_path / 'fig')
    assert code == 0, err
    assert 'p2 chosen' in out and 'paper units' in out
    from pmsm_identification import modelio
    m = modelio.load_model(tmp_path / 'm.yaml')
    assert m['name'] == 'p2'
    assert (tmp_path / 'fig' / 'validation_p2.png').stat().st_size > 1000


def _one_line_error(code, err, text):
    assert code == 2
    assert text in err
    assert len(err.strip().splitlines()) == 1 and 'Traceback' not in err


def test_bad_bags(bags, capsys, tmp_path):
    code, _, err = _run(capsys, '--bag', tmp_path / 'nope')
    _one_line_error(code, err, 'no such directory')
    (tmp_path / 'empty').mkdir()
    code, _, err = _run(capsys, '--bag', tmp_path / 'empty')
    _one_line_error(code, err, 'no metadata.yaml')
    code, _, err = _run(capsys, '--bag', bags['chirp'], '--output-topic', '/pmsm/other')
    _one_line_error(code, err, 'no topic /pmsm/other')
    # truncated storage file
    import shutil
    cut = tmp_path / 'cut'
    shutil.copytree(bags['chirp'], cut)
    mcap = next(cut.glob('*.mcap'))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    code, _, err = _run(capsys, '--bag', cut)
    _one_line_error(code, err, 'truncated')


def test_too_little_excitation_is_bad_input(capsys, tmp_path):
    u = np.full(2000, 2.0)
    bag = write_bag(tmp_path / 'flat', u, _plant_record(u, 3))
    code, _, err = _run(capsys, '--bag', bag)
    _one_line_error(code, err, 'too little excitation')
    code, _, err = _run(capsys, '--bag', bag, '--structures', 'q9')
    _one_line_error(code, err, 'unknown model structure')


def test_reads_bags_of_the_project_recorder_writer(tmp_path):
    """pmsm_bags.series reads what pmsm_bags.bag.BagWriter (the recorder's writer) writes."""
    from pmsm_bags.bag import BagWriter
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    js, f64 = 'sensor_msgs/msg/JointState', 'std_msgs/msg/Float64'
    w = BagWriter(tmp_path / 'bag')
    w.add_topic('/pmsm/speed', js)
    w.add_topic('/pmsm/voltage_command', f64)
    for k in range(50):
        st = T['builtin_interfaces/msg/Time'](sec=0, nanosec=k * 1_000_000)
        m = T[js](header=T['std_msgs/msg/Header'](stamp=st, frame_id=''), name=['motor'],
                  position=np.zeros(1), velocity=np.array([float(k)]), effort=np.zeros(0))
        w.write('/pmsm/speed', store.serialize_cdr(m, js), 10**9 + k * 10**6)
        w.write('/pmsm/voltage_command', store.serialize_cdr(T[f64](data=k * 0.01), f64),
                10**9 + k * 10**6 + 300_000)
    w.close()
    s = series.read_series(tmp_path / 'bag', ['/pmsm/speed', '/pmsm/voltage_command'])
    np.testing.assert_allclose(s['/pmsm/speed'].value, np.arange(50.0))
    np.testing.assert_allclose(s['/pmsm/speed'].stamp, np.arange(50) * 1e-3)
    u, y, _ = series.hold_align(s['/pmsm/voltage_command'], s['/pmsm/speed'])
    np.testing.assert_allclose(u, np.arange(50) * 0.01)


def _series(topic, stamp, log_time, value):
    return series.Series(topic, 'x', np.asarray(stamp, float), np.asarray(log_time, float),
                          np.asarray(value, float))


def _lockstep_log(n, rng, swap=0.3):
    """Sim-time samples; each answer logged up to 0.4 ms off, so a fraction ``swap`` of the
    answers is logged after the next sample (the recorder's two readers)."""
    u = rng.uniform(0.0, 5.0, n)
    t = np.arange(n) * 1.1e-3
    late = rng.random(n) < swap
    tc = t + np.where(late, 1.1e-3 + 2e-4, 3e-4)
    return u, t, tc


def test_lockstep_pairing_by_index_survives_swapped_log_times():
    rng = np.random.default_rng(3)
    n = 2000
    u, t, tc = _lockstep_log(n, rng)
    y = rng.standard_normal(n)
    sp = _series('/s', np.arange(n) * TS, t, y)
    cmd = _series('/c', tc, tc, u)
    uu, yy, st, how = series.align(cmd, sp)
    assert how == 'index'
    np.testing.assert_array_equal(uu, u)
    np.testing.assert_array_equal(yy, y)
    # the log-time hold pairs the swapped ones with the next command
    uh, _, _ = series.hold_align(cmd, sp)
    assert np.mean(uh != u) > 0.2


def test_lockstep_unanswered_samples_get_the_held_command():
    rng = np.random.default_rng(4)
    n = 600
    u, t, tc = _lockstep_log(n, rng, swap=0.0)
    # samples 0 and 300 unanswered: the plant waits its 1 s hold timeout, then goes on
    t = t + np.where(np.arange(n) > 0, 1.0, 0.0) + np.where(np.arange(n) > 300, 1.0, 0.0)
    tc = tc + np.where(np.arange(n) > 0, 1.0, 0.0) + np.where(np.arange(n) > 300, 1.0, 0.0)
    answered = np.ones(n, bool)
    answered[[0, 300]] = False
    y = np.arange(n, dtype=float)
    sp = _series('/s', np.arange(n) * TS, t, y)
    cmd = _series('/c', tc[answered], tc[answered], u[answered])
    uu, yy, st, how = series.align(cmd, sp)
    assert how == 'index'
    # sample 0 has no command before it (dropped); sample 300 holds the command of 299
    want = u.copy()
    want[300] = u[299]
    np.testing.assert_array_equal(uu, want[1:])
    np.testing.assert_array_equal(yy, y[1:])
    np.testing.assert_allclose(st, np.arange(1, n) * TS)


def test_wall_clock_or_ill_fitting_records_are_paired_by_log_time():
    rng = np.random.default_rng(5)
    n = 500
    u, t, tc = _lockstep_log(n, rng, swap=0.0)
    y = rng.standard_normal(n)
    wall = _series('/s', 1.7e9 + t, 1.7e9 + t, y)        # system-time stamps: not lockstep
    cmd = _series('/c', 1.7e9 + tc, 1.7e9 + tc, u)
    assert series.lockstep_align(cmd, wall) is None
    assert series.align(cmd, wall)[3] == 'log_time'
    # a /clock topic marks lockstep whatever the stamps
    assert series.align(cmd, wall, clock=True)[3] == 'index'
    # sim-time stamps but two commands per sample (a second publisher): not one answer each
    sim = _series('/s', np.arange(n) * TS, t, y)
    two = _series('/c', np.r_[tc, tc + 1e-5], np.r_[tc, tc + 1e-5], np.r_[u, u])
    assert series.lockstep_align(two, sim) is None
    assert series.align(two, sim)[3] == 'log_time'


def write_project_bag(path, u, y, ts=TS):
    """A lockstep-like log written with the project's bag writer (pmsm_bags.bag.BagWriter,
    the recorder's): sample k stamped k ts (sim time), logged at 1 s + k ts, its answer u[k]
    0.3 ms later."""
    from pmsm_bags.bag import BagWriter
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    js, f64 = 'sensor_msgs/msg/JointState', 'std_msgs/msg/Float64'
    w = BagWriter(path)
    w.add_topic('/pmsm/speed', js)
    w.add_topic('/pmsm/voltage_command', f64)
    for k in range(len(u)):
        ns = int(round(k * ts * 1e9))
        st = T['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9)
        m = T[js](header=T['std_msgs/msg/Header'](stamp=st, frame_id=''), name=['motor'],
                  position=np.zeros(1), velocity=np.array([float(y[k])]), effort=np.zeros(0))
        w.write('/pmsm/speed', store.serialize_cdr(m, js), 10**9 + ns)
        w.write('/pmsm/voltage_command', store.serialize_cdr(T[f64](data=float(u[k])), f64),
                10**9 + ns + 300_000)
    w.close()
    return path


# The plant of issue 12 (speed-V per V) behind 2 samples of input delay, 20 mV noise, 12 bit.
DK, DB, DC = 1.8e4, 120.0, 30000.0


def _delayed_record(u, seed):
    return synthetic.measure([DK * SPV], [1.0, DB, DC], u, TS, noise_v=0.02, bits=12, delay=2,
                             rng=np.random.default_rng(seed))


@pytest.fixture(scope='module')
def delayed_bags(tmp_path_factory):
    d = tmp_path_factory.mktemp('delayed')
    u = ex.chirp(ex.ChirpSpec(duration=8.0), TS)
    uv = np.concatenate([ex.step(1.0, TS, 0.0, 2.0, 0.05), ex.square(1.0, TS, 1.0, 3.0, 2.0),
                         ex.sine(1.0, TS, 2.5, 1.5, 5.0)])
    return {'chirp': write_project_bag(d / 'chirp', u, _delayed_record(u, 11)),
            'val': write_project_bag(d / 'val', uv, _delayed_record(uv, 12))}


def test_delayed_plant_bag_gives_p2_with_its_delay(delayed_bags, capsys, tmp_path):
    """Acceptance (issue 12): by default the delay is searched and p2 with 2 samples chosen,
    k, b, c within 2 %; the model file carries the delay and the period."""
    code, out, err = _run(capsys, '--bag', delayed_bags['chirp'], '--validate',
                          delayed_bags['val'], '--json', '--out', tmp_path / 'm.yaml')
    assert code == 0, err
    doc = json.loads(out)
    assert doc['pairing'] == 'index'
    assert doc['best'] == 'p2d2', doc['explanation']
    best = next(m for m in doc['models'] if m['name'] == doc['best'])
    assert best['delay_samples'] == 2
    assert best['paper']['num'][0] == pytest.approx(DK, rel=0.02)
    assert best['den'][1] == pytest.approx(DB, rel=0.02)
    assert best['den'][2] == pytest.approx(DC, rel=0.02)
    assert 50.0 < doc['input_band_hz'] < 62.0
    from pmsm_identification import modelio
    m = modelio.load_model(tmp_path / 'm.yaml')
    assert m['delay_samples'] == 2 and m['ts'] == pytest.approx(TS)
    # the same bag without the search: not p2 within 2 % (the p3, k 20 % off)
    code, out, err = _run(capsys, '--bag', delayed_bags['chirp'], '--validate',
                          delayed_bags['val'], '--json', '--max-delay', '0')
    assert code == 0, err
    doc = json.loads(out)
    best = next(m for m in doc['models'] if m['name'] == doc['best'])
    assert best['delay_samples'] == 0
    assert doc['best'] != 'p2' or abs(best['paper']['num'][0] / DK - 1) > 0.02


def test_input_band_beyond_the_rate_is_refused_and_near_it_warned(capsys, tmp_path):
    import scipy.signal

    t = np.arange(3000) * TS
    low = 1.2 * scipy.signal.chirp(t, 0.2, t[-1], 20.0, method='logarithmic')
    for f, name in ((450.0, 'fast'), (300.0, 'near')):     # a tone at 0.45 / 0.3 of the rate
        u = 2.5 + low + 0.8 * np.sin(2 * np.pi * f * t)
        write_project_bag(tmp_path / name, u, _plant_record(u, 5))
    code, _, err = _run(capsys, '--bag', tmp_path / 'fast', '--structures', 'p2',
                        '--max-delay', '0')
    _one_line_error(code, err, 'above 0.4')
    code, out, err = _run(capsys, '--bag', tmp_path / 'near', '--structures', 'p2',
                          '--max-delay', '0')
    assert code == 0, err
    assert 'warning' in err and 'band' in err and len(err.strip().splitlines()) == 1
