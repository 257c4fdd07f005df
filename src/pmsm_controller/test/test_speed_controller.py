"""SpeedController: the per-sample handling the node and the replay share (no ROS here)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pmsm_common.drive import DRIVE
from pmsm_controller.speed_controller import (
    ADDED_SETTINGS,
    SETTINGS,
    SpeedController,
    check_settings,
    missing_settings,
    settings_defaults,
)

from pmsm_controller import controllers, law


def make(**values):
    events = []
    ctl = SpeedController(values, on_event=lambda kind, text: events.append(kind))
    return ctl, events


def feed(ctl, ys, t0=0.0, period=1e-3, now=None):
    return [ctl.on_sample(t0 + k * period, y, now) for k, y in enumerate(ys)]


def test_defaults_are_the_settings_and_the_drive_profile():
    ctl, _ = make()
    v = ctl.values
    assert v == {**settings_defaults(), 'i_min': -(DRIVE.u_max - DRIVE.u_min),
                 'i_max': DRIVE.u_max - DRIVE.u_min}
    assert v['rate_hz'] == DRIVE.rate_hz and (v['u_min'], v['u_max']) == DRIVE.u_range
    assert ctl.mode == controllers.DEFAULT and ctl.active
    assert [p.name for p in SETTINGS if p.name in ADDED_SETTINGS] == sorted(
        ADDED_SETTINGS, key=[p.name for p in SETTINGS].index)


def test_answers_with_the_law_and_named_terms():
    ctl, _ = make(kp=0.1, ki=0.0)
    assert ctl.on_reference(10.0)
    u = feed(ctl, [4.0] * 3)
    assert u == pytest.approx([0.6] * 3)
    t = ctl.last_terms
    assert t.p == pytest.approx(0.6) and t.error == 6.0 and t.i == 0.0
    assert t._fields == law.TERM_NAMES
    assert ctl.last_dt == pytest.approx(1e-3) and ctl.samples == 3


def test_dt_from_stamps_and_the_guard():
    ctl, _ = make(kp=0.0, ki=100.0, rate_hz=500.0, max_dt=0.05)
    ctl.on_reference(1.0)
    ctl.on_sample(10.0, 0.0)
    assert ctl.last_dt == 1 / 500.0 and ctl.dt_guarded == 0         # first sample: 1/rate
    ctl.on_sample(10.004, 0.0)
    assert ctl.last_dt == pytest.approx(0.004)
    for stamp in (10.004, 9.0, 11.0):                              # 0, < 0, > max_dt
        ctl.on_sample(stamp, 0.0)
        assert ctl.last_dt == 1 / 500.0
    assert ctl.dt_guarded == 3


def test_non_finite_speed_is_held_counted_and_leaves_the_law_alone():
    ctl, events = make(kp=0.1, ki=5.0)
    ctl.on_reference(10.0)
    u = feed(ctl, [2.0, 2.0])
    state = ctl._state.copy()
    for y in (math.nan, math.inf, -math.inf):
        assert ctl.on_sample(1.0, y) == u[-1]
    np.testing.assert_array_equal(ctl._state, state)
    assert ctl.bad_speed == 3 and events == ['bad_speed'] * 3
    assert not ctl.on_reference(math.nan) and ctl.bad_reference == 1 and ctl.reference == 10.0


def test_overflowing_sample_is_counted_and_held():
    ctl, events = make(kp=1.0, ki=10.0, kd=1e10, d_filter_tau=0.0)
    ctl.on_reference(10.0)
    u = feed(ctl, [2.0])[0]
    state = ctl._state.copy()
    assert ctl.on_sample(1.0, 1e308) == u
    np.testing.assert_array_equal(ctl._state, state)
    assert ctl.bad_speed == 1 and events == ['overflow']


def test_stale_then_bumpless_return_from_zero_volts():
    ctl, events = make(kp=0.1, ki=20.0, stale_timeout=0.2)
    ctl.on_reference(20.0)
    u = feed(ctl, [5.0] * 30, now=0.0)
    assert u[-1] > 1.0
    assert not ctl.overdue(0.1) and ctl.overdue(0.3)
    assert ctl.on_timeout() == 0.0 and ctl.stale and not ctl.overdue(10.0)
    assert ctl.on_sample(5.0, math.nan) == 0.0              # held: 0 V while stale
    u = ctl.on_sample(5.001, 5.0, now=5.0)
    assert not ctl.stale and events[-1] == 'resumed'
    assert 0.0 <= u <= 20.0 * 15.0 * 1e-3 + 1e-12           # one increment from 0 V


def test_only_nan_samples_still_go_stale():
    ctl, _ = make(stale_timeout=0.5)
    assert not ctl.overdue(100.0)                           # no sample yet
    ctl.on_sample(0.0, math.nan, now=1.0)
    assert not ctl.overdue(1.4) and ctl.overdue(1.6)


def test_mode_off_publishes_nothing_and_tracks_the_other_command():
    ctl, _ = make(kp=0.1, ki=5.0, mode='off')
    ctl.on_reference(10.0)
    assert feed(ctl, [0.0] * 3) == [None] * 3 and not ctl.active
    ctl.on_foreign_command(1.5)
    ctl.on_foreign_command(math.nan)                        # ignored
    ctl.on_foreign_command(99.0)                            # clamped to u_max
    assert ctl.output == DRIVE.u_max
    ctl.on_foreign_command(1.5)
    assert ctl.on_timeout() is None                         # off: nothing to publish
    ctl.on_sample(0.003, 0.0)
    ctl.on_foreign_command(1.5)
    ctl.configure({'mode': 'pid'})
    assert ctl.on_sample(0.004, 0.0) == pytest.approx(1.5, abs=1e-12)


def test_configure_is_all_or_nothing():
    ctl, _ = make()
    before = ctl.values
    with pytest.raises(ValueError, match='i_min'):
        ctl.configure({'kp': 0.2, 'i_min': 3.0, 'i_max': 1.0})
    assert ctl.values == before
    ctl.set_gains(kp=0.2, ki=3.0, kd=0.001)
    assert (ctl.values['kp'], ctl.values['ki'], ctl.values['kd']) == (0.2, 3.0, 0.001)
    with pytest.raises(ValueError, match='unknown gain'):
        ctl.set_gains(kq=1.0)
    with pytest.raises(ValueError, match='mode'):
        ctl.configure({'mode': 'bang_bang'})


def test_whole_set_check_reasons():
    base = settings_defaults()
    assert check_settings(base) is None
    assert 'd_setpoint_weight' in check_settings({**base, 'derivative_on': 'error',
                                                   'd_setpoint_weight': 0.5})
    assert 'u_min' in check_settings({**base, 'u_min': 4.0, 'u_max': 1.0})


def test_reset_with_and_without_the_integral():
    ctl, _ = make(kp=0.0, ki=50.0)
    ctl.on_reference(20.0)
    feed(ctl, [0.0] * 10)
    kept = ctl._state[0, law.S_I]
    assert kept > 0.0
    ctl.reset(keep_integral=True)
    assert ctl.on_sample(5.0, 0.0) == pytest.approx(kept)
    assert ctl.last_dt == 1e-3                              # first sample after a reset
    ctl.reset()
    assert ctl.on_sample(6.0, 0.0) == 0.0
    ctl.configure({'reset_keeps_integral': True})
    feed(ctl, [0.0] * 3, t0=7.0)
    kept = ctl._state[0, law.S_I]
    ctl.reset()
    assert ctl._state[0, law.S_I] == kept


def test_reference_t_says_from_which_sample_on_the_reference_holds():
    # what every ~/state row carries: a recording that lost the row published with a new
    # reference still places it by the next row
    ctl, _ = make()
    assert math.isnan(ctl.reference_t)
    ctl.on_reference(20.0)                       # before any sample: from the first one on
    assert math.isnan(ctl.reference_t)
    feed(ctl, [0.0] * 5)                          # stamps 0 .. 4 ms
    ctl.on_reference(20.0)                       # the same value: it held before
    assert math.isnan(ctl.reference_t)
    ctl.on_reference(30.0)
    assert ctl.reference_t == 4e-3
    ctl.on_reference(math.nan)                   # ignored
    assert ctl.reference == 30.0 and ctl.reference_t == 4e-3
    ctl.reset()                                  # stamps start again: in force from the first
    assert math.isnan(ctl.reference_t) and math.isnan(ctl.last_stamp)
    assert ctl.reference == 30.0


def test_a_reset_ends_the_stale_state_unless_held():
    """After a reset the first sample is the law's from rest, as on a fresh controller, not a
    bumpless return from the stale 0 V (a hold at start-up would otherwise shape the first
    answer of the next recorded run); a hold still in force keeps answering 0 V."""
    fresh, _ = make(kp=0.1, ki=20.0)
    fresh.on_reference(20.0)
    want = fresh.on_sample(0.0, 5.0)
    assert want == pytest.approx(0.1 * 15.0)                 # P; I from the next sample on
    for go_stale in ('timeout', 'hold'):
        ctl, events = make(kp=0.1, ki=20.0, stale_timeout=0.2)
        ctl.on_reference(20.0)
        feed(ctl, [5.0] * 3, now=0.0)
        if go_stale == 'timeout':
            ctl.on_timeout()
        else:
            ctl.hold('second plant')
            ctl.reset()
            assert ctl.stale and ctl.on_sample(1.0, 5.0) == 0.0     # still held
            ctl.release()
        assert ctl.stale
        ctl.reset()
        assert not ctl.stale
        assert ctl.on_sample(2.0, 5.0) == want and events[-1] != 'resumed'


def test_an_unpublished_hold_takes_effect_with_the_first_held_answer():
    """A lockstep plant's hold (publish=False): released before any sample it leaves the law
    exactly as it was; with a held sample the stale state and its bumpless return follow."""
    def run(hold_samples):
        ctl, events = make(kp=0.1, ki=20.0)
        ctl.on_reference(20.0)
        u = feed(ctl, [5.0] * 5)
        assert ctl.hold('second plant', publish=False) == 0.0 and not ctl.stale
        u += [ctl.on_sample(0.005 + 1e-3 * k, 5.0) for k in range(hold_samples)]
        ctl.release()
        u += feed(ctl, [5.0] * 5, t0=0.005 + 1e-3 * hold_samples)
        return u, ctl, events

    plain, _ = make(kp=0.1, ki=20.0)
    plain.on_reference(20.0)
    want = feed(plain, [5.0] * 10)
    u, ctl, events = run(0)
    assert u == want and 'stale' not in events and not ctl.stale
    u, ctl, events = run(2)
    assert u[5:7] == [0.0, 0.0] and events[:2] == ['stale', 'resumed']
    assert 0.0 <= u[7] <= 20.0 * 15.0 * 1e-3 + 1e-12          # one increment from 0 V


def test_missing_settings_allow_the_added_ones():
    have = {p.name: p.default for p in SETTINGS if p.name not in ADDED_SETTINGS}
    assert missing_settings(have) == []
    del have['kp']
    assert missing_settings(have) == ['kp']


def test_integral_limits_default_to_the_span_of_the_given_range():
    ctl, _ = make(u_min=1.0, u_max=4.0)
    assert (ctl.values['i_min'], ctl.values['i_max']) == (-3.0, 3.0)
    ctl, _ = make(i_max=math.inf)
    assert ctl.values['i_max'] == math.inf


def test_a_rate_other_than_the_nominal_is_said_once_from_the_stamps():
    from pmsm_controller.speed_controller import RATE_WINDOW
    events = []
    ctl = SpeedController({'kp': 0.05, 'ki': 0.5, 'rate_hz': 1000.0, 'max_dt': 0.05},
                          on_event=lambda k, t: events.append((k, t)))
    t = 0.0
    for _ in range(3 * RATE_WINDOW + 1):          # samples every 10 ms: a 100 Hz plant
        ctl.on_sample(t, 1.0)
        t += 0.01
    kinds = [k for k, _ in events]
    assert kinds == ['rate_mismatch']
    assert ctl.rate_mismatch and ctl.measured_rate_hz == pytest.approx(100.0)
    assert '100 Hz' in events[0][1] and 'rate_hz 1000 Hz' in events[0][1]
    for _ in range(2 * RATE_WINDOW):              # the plant back at the nominal rate
        ctl.on_sample(t, 1.0)
        t += 0.001
    assert [k for k, _ in events] == ['rate_mismatch', 'rate_ok'] and not ctl.rate_mismatch


def test_the_nominal_rate_with_jitter_and_gaps_raises_nothing():
    from pmsm_controller.speed_controller import RATE_WINDOW
    events = []
    ctl = SpeedController({'kp': 0.05, 'rate_hz': 100.0},
                          on_event=lambda k, t: events.append(k))
    rng = np.random.default_rng(1)
    t = 0.0
    for k in range(10 * RATE_WINDOW):
        ctl.on_sample(t, 1.0)
        t += 0.01 + rng.uniform(-0.002, 0.002) + (0.5 if k % 97 == 0 else 0.0)
    assert 'rate_mismatch' not in events
    assert ctl.measured_rate_hz == pytest.approx(100.0, rel=0.05)
