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
