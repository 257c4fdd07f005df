"""Commissioning of drive variants, offline (pmsm_bringup.experiments.commissioning): every
variant of the physical drive either ends with gains that settle Tests 1-3 (2 % band,
overshoot at most 15 %) or the tune refuses with a reason, and no gains that fail the step
on the plant are left applied."""

import math

import pytest
from pmsm_bringup.experiments.commissioning import SimDrive, commission, identify_drive
from pmsm_common.drive import DRIVE
from pmsm_daq_bridge.physical import PhysicalPlant, load_physical_drive

TUNE = {'acs.ants': 20, 'acs.iterations': 20, 'acs.seed': 0}
# (changes to physical_drive.yaml, I/O delay [s])
VARIANTS = {
    'nominal': ({}, 0.0),
    'speed_and_output_filters_x4': ({'speed_filter_tau': 2e-3, 'ao_filter_tau': 4e-3}, 0.0),
    'load_inertia_x3': ({'j_load': 3e-3}, 0.0),
    'friction_x6': ({'coulomb': 0.3}, 0.0),
    'current_limit_14a': ({'current_limit': 14.0}, 0.0),
    'io_delay_4ms': ({}, 0.004),
}


def _plant(changes, delay):
    return PhysicalPlant(load_physical_drive().with_(**changes), ts=DRIVE.ts, io_delay=delay)


@pytest.mark.parametrize('name', list(VARIANTS))
def test_each_variant_settles_or_refuses(name):
    c = commission(_plant(*VARIANTS[name]), tuner_settings=TUNE)
    assert 'refused' not in c.identification, c.identification
    for target in ('pid', 'fstpid'):
        row = c.targets[target]
        if 'refused' in row:
            assert row['refused']                       # the reason, said
            continue
        ver = row['verification']
        if ver['verdict'] == 'rolled_back':
            assert ver['reason'] and 'tests' not in row
            continue
        tests = row['tests']
        for n, m in tests.items():
            assert m['settling_time'] is not None, (name, target, n, m, ver)
            assert m['overshoot_percent'] <= 15.0, (name, target, n, m, ver)


def test_a_drive_that_cannot_hold_the_operating_point_is_refused_before_tuning():
    """10 A: at the chirp's 2.5 V under the 1 N m load the drive needs more torque than its
    limit; identification says so with the figures, nothing is tuned."""
    c = commission(_plant({'current_limit': 10.0}, 0.0), tuner_settings=TUNE)
    why = c.identification['refused']
    assert 'cannot hold the operating point' in why and '4.31 N m' in why
    assert not c.targets


def test_the_identified_delay_carries_the_io_delay():
    """A 4 ms I/O delay at 1 kHz is in the model (whole or fractional), so the tuner does not
    assume the loop faster than it is."""
    drive = SimDrive(_plant({}, 0.004))
    summ, res, _ = identify_drive(drive)
    best = next(m for m in summ['models'] if m['name'] == summ['best'])
    assert best['delay_s'] == pytest.approx(0.004, abs=0.0011), res.explanation
    assert summ['measurement']['band'][1] > 2 * math.pi * 20


def test_the_drive_takes_the_load_up_in_its_own_speed_loop():
    """Test 2 (+0.5 V, the load falls 0.5 N m) against the same reference step with the load
    unchanged, one PID: on the LTI plant the load at the command carries most of the step; the
    physical drive's own PI speed loop takes the load up, so only the reference is left to
    the outer loop. Hence the tuner's model has no load at the command on that plant."""
    from pmsm_bringup.experiments.commissioning import paper_test
    from pmsm_bringup.experiments.phases import identified_load_gain, tune_loop
    from pmsm_controller.speed_controller import SpeedController
    from pmsm_daq_bridge.plant import Plant

    values = {**SpeedController().values, 'mode': 'pid', 'kp': 0.02955, 'ki': 1.598,
              'kd': 2.63e-4}
    lti = Plant(list(DRIVE.model.num), list(DRIVE.model.den), DRIVE.ts)
    phys = _plant({}, 0.0)

    def settling(plant, load_step):
        return paper_test(plant, values, 2, load_step=load_step)['settling_time']

    assert settling(lti, 0.5) < 0.5 * settling(lti, 0.0)
    assert settling(phys, 0.5) == pytest.approx(settling(phys, 0.0), rel=0.1)
    spv = DRIVE.speed_per_volt
    idres = {'num': [x * spv for x in DRIVE.model.num], 'den': list(DRIVE.model.den)}
    assert identified_load_gain(idres, spv, 'lti') == pytest.approx(DRIVE.load_gain)
    assert tune_loop(idres, spv, 'physical')['loop.volts_per_newton_metre'] == 0.0
    assert tune_loop(idres, spv, 'daq_bridge')['loop.volts_per_newton_metre'] == 0.0


def test_the_operating_step_catches_what_the_small_step_cannot():
    """With three times the load inertia the drive accelerates at its current limit in the
    step from rest, which the 10 % step never reaches: the tuned PID passes the small step and
    overshoots the operating step (the outer integrator winds up while the drive is limited);
    backed off, Test 1 stays within 15 %."""
    c = commission(_plant({'j_load': 3e-3}, 0.0), targets=('pid',), tuner_settings=TUNE)
    row = c.targets['pid']
    ver = row['verification']
    assert ver['verdict'] == 'backed_off', ver['reason']
    assert 'overshooting the operating step' in ver['reason']
    assert row['tests']['1']['overshoot_percent'] <= 15.0
