"""The drive profile: packaged profiles load, derived values, clear errors on bad files."""

from __future__ import annotations

import math

import pytest
from pmsm_common.drive import DRIVE, ProfileError, load_profile, profile_names


def test_default_profile_values_and_derived():
    assert 'fast_daq' in profile_names()
    assert DRIVE.ts == pytest.approx(1.0 / DRIVE.rate_hz)
    num, den = DRIVE.model_rad()
    assert num[0] == DRIVE.model.num[0] * DRIVE.speed_per_volt
    assert den == list(DRIVE.model.den)
    assert DRIVE.max_speed == DRIVE.converters.ai_max * DRIVE.speed_per_volt
    # g_L = 1 / (B G0 speed_per_volt), Table 3 damping referred to the motor shaft
    b = DRIVE.motor.bm + DRIVE.motor.bg / DRIVE.motor.n ** 2
    g0 = DRIVE.model.num[-1] / DRIVE.model.den[-1]
    assert DRIVE.load_gain == pytest.approx(1.0 / (b * g0 * DRIVE.speed_per_volt), rel=1e-12)
    assert DRIVE.u_range == (DRIVE.converters.ao_min, DRIVE.converters.ao_max)
    assert math.isclose(DRIVE.converters.ao_lsb, 5.0 / 4095)


@pytest.mark.parametrize('text, words', [
    ('rate_hz: -1\n', 'rate_hz'),
    ('[1, 2]\n', 'mapping'),
    (': : :\n', 'cannot read'),
])
def test_bad_profiles_are_refused_with_the_file_named(tmp_path, text, words):
    f = tmp_path / 'bad.yaml'
    good = (DRIVE.path and open(DRIVE.path).read()) or ''
    f.write_text(text if not text.startswith('rate_hz') else good.replace(
        f'rate_hz: {DRIVE.rate_hz}', 'rate_hz: -1'))
    with pytest.raises(ProfileError, match=words) as e:
        load_profile(f)
    assert str(f) in str(e.value)


def test_unknown_name_and_unknown_key(tmp_path):
    with pytest.raises(ProfileError, match='not found'):
        load_profile('no_such_rig')
    f = tmp_path / 'x.yaml'
    f.write_text(open(DRIVE.path).read() + 'extra_key: 1\n')
    with pytest.raises(ProfileError, match='extra_key'):
        load_profile(f)


def test_usb6008_profile_runs_within_the_device_limits():
    p = load_profile('usb6008')
    assert p.timing.ao_timing == 'software'
    assert p.rate_hz <= p.timing.max_rate_hz == p.timing.ao_max_rate_hz
    # a software-timed loop has an I/O delay; the profile says how much, with its spread
    assert 0.0 < p.timing.io_jitter_s <= p.timing.io_delay_s < p.ts
    assert p.io_delay_samples == pytest.approx(p.timing.io_delay_s * p.rate_hz)
    assert 'Specifications' in p.timing.source
    # the same drive as fast_daq: only the DAQ differs
    f = load_profile('fast_daq')
    assert (p.model, p.motor, p.converters, p.speed_per_volt) == \
        (f.model, f.motor, f.converters, f.speed_per_volt)


def _profile_text(**timing):
    import yaml
    from pmsm_common.drive import PROFILE_DIR
    data = yaml.safe_load((PROFILE_DIR / 'usb6008.yaml').read_text())
    data['timing'].update(timing)
    return yaml.safe_dump(data)


@pytest.mark.parametrize('timing, words', [
    ({'ao_max_rate_hz': 50.0}, 'exceeds what NI USB-6008'),
    ({'io_jitter_s': 0.01}, 'io_jitter_s'),
    ({'io_delay_s': -1.0}, 'io_delay_s'),
    ({'ao_timing': 'buffered'}, 'ao_timing'),
])
def test_bad_timing_is_refused(tmp_path, timing, words):
    f = tmp_path / 'rig.yaml'
    f.write_text(_profile_text(**timing))
    with pytest.raises(ProfileError, match=words):
        load_profile(str(f))


def test_the_environment_picks_the_profile_of_a_process(tmp_path):
    import os
    import subprocess
    import sys
    code = 'from pmsm_common.drive import DRIVE; print(DRIVE.name, DRIVE.rate_hz)'
    env = dict(os.environ, PMSM_PROFILE='usb6008')
    out = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ['usb6008', '100.0']
    env['PMSM_PROFILE'] = 'no_such_rig'
    r = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True)
    assert r.returncode == 1 and 'Traceback' not in r.stderr
    assert "PMSM_PROFILE: drive profile 'no_such_rig' not found" in r.stderr


def test_the_load_path_of_each_plant():
    """The LTI plant has the load at its command; a drive in speed mode (the physical model,
    the real drive) takes it up in its own speed loop: none of it in the tuner's model."""
    from pmsm_common.drive import LOAD_PATHS, plant_load_path, referred_load_gain

    assert [plant_load_path(k) for k in ('lti', 'physical', 'daq_bridge')] == [
        'command', 'drive', 'drive']
    num, den = DRIVE.model.num, DRIVE.model.den
    spv = DRIVE.speed_per_volt
    assert referred_load_gain('command', num, den, spv, DRIVE.motor) == DRIVE.load_gain
    assert referred_load_gain('drive', num, den, spv, DRIVE.motor) == 0.0
    assert set(LOAD_PATHS) == {'command', 'drive'}
    with pytest.raises(ValueError, match='unknown plant'):
        plant_load_path('torque_mode')
    with pytest.raises(ValueError, match='load path'):
        referred_load_gain('shaft', num, den, spv, DRIVE.motor)
