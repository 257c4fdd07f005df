"""pmsm_identification.drift: the model's residual against the running loop and its CUSUM, on
white noise with a known change and on the physical drive model whose load inertia triples."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pmsm_common.drive import DRIVE
from pmsm_identification.drift import (
    DriftWatch,
    PoorExcitation,
    Predictor,
    WatchSettings,
    cusum_arl,
    cusum_threshold,
    dominant_pole,
    model_of,
    refit_window,
)
from pmsm_identification.nls import simulate_tf

TS = DRIVE.ts
NUM, DEN = [1864.57, 659823.3], [1.0, 101.07, 21595.35]      # an identified p2z1 [rad/s/V]


def test_threshold_inverts_the_run_length():
    for shift in (1.0, 3.0):
        h = cusum_threshold(1e6, shift)
        assert cusum_arl(h, shift) == pytest.approx(1e6, rel=1e-6)
    assert cusum_threshold(1e8, 3.0) > cusum_threshold(1e4, 3.0) > 0
    with pytest.raises(ValueError, match='shift'):
        cusum_threshold(1e6, 0.0)
    with pytest.raises(ValueError, match='run length'):
        cusum_threshold(0.5, 3.0)


@pytest.mark.parametrize('delay', [0.0, 2.0 * TS, 2.3 * TS])
def test_predictor_is_the_identifications_simulation(delay):
    rng = np.random.default_rng(0)
    u = 2.0 + np.repeat(rng.choice([-0.3, 0.3], size=60), 25)
    want = simulate_tf(NUM, DEN, TS, u, delay / TS)
    p = Predictor((NUM, DEN), TS, delay, batch=2)
    p.reset(u[0])
    uu = np.stack([u, u])
    got = np.concatenate([p.predict(uu[:, :700]), p.predict(uu[:, 700:])], axis=1)
    np.testing.assert_allclose(got, np.stack([want, want]), rtol=1e-9, atol=1e-9)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match='delay'):
        Predictor((NUM, DEN), TS, -1.0)
    with pytest.raises(ValueError, match='static gain'):
        Predictor(([1.0], [1.0, 0.0]), TS)
    with pytest.raises(ValueError, match='block'):
        WatchSettings(block=1)
    with pytest.raises(ValueError, match='arl_s'):
        WatchSettings(arl_s=-1.0)
    w = DriftWatch((NUM, DEN), TS)
    with pytest.raises(ValueError, match='non-finite'):
        w.update([1.0, math.nan], [0.0, 0.0])
    with pytest.raises(ValueError, match='shape'):
        w.update([1.0, 1.0], [0.0])
    assert model_of({'num': NUM, 'den': DEN, 'delay_samples': 2, 'ts': TS})[1] == 2 * TS
    with pytest.raises(ValueError, match='num and den'):
        model_of({'num': NUM})


def test_false_alarm_rate_at_most_the_stated_one_and_a_change_found_at_once():
    """White residuals, 100 loops at once: with a stated run length of 50 blocks the mean run
    to a false alarm (censored at 1000 blocks) is no shorter; a residual twice as large
    from block 1000 on is found within a few blocks in every loop."""
    b, blk = 100, 20
    s = WatchSettings(block=blk, calibrate=200 * blk * TS, arl_s=50 * blk * TS, shift=3.0,
                      sigma_min=1e-9, settle=0.0)
    w = DriftWatch(([1.0], [0.01, 1.0]), TS, batch=b, settings=s)
    rng = np.random.default_rng(3)
    u = np.zeros((b, 1000))
    runs = np.full(b, np.nan)
    for _ in range(20):
        w.update(u, rng.standard_normal(u.shape))
        new = np.isnan(runs) & w.alarm
        runs[new] = (w.alarm_n[new] - 200 * blk) / blk
    assert np.nanmean(np.where(np.isnan(runs), 1000.0, runs)) >= 50.0
    w2 = DriftWatch(([1.0], [0.01, 1.0]), TS, batch=b, settings=s)
    w2.update(u[:, :1] * np.zeros((b, 200 * blk)), rng.standard_normal((b, 200 * blk)))
    assert w2.calibrated and not w2.alarm.any()
    w2.update(np.zeros((b, 10 * blk)), 2.0 * rng.standard_normal((b, 10 * blk)))
    assert w2.alarm.all()
    delay_blocks = (w2.alarm_n - 200 * blk) / blk
    assert delay_blocks.max() <= 5
    ch = w2.change(0)
    assert ch.residual_rms == pytest.approx(2.0, rel=0.5)


# -- the physical drive model ----------------------------------------------------------------

def _watch(run, model, delay):
    w = DriftWatch(model, run.ts, delay)
    for c in range(0, run.y.size, 50):          # as a node gets them: 50 samples at a time
        w.update(run.u[c:c + 50], run.y[c:c + 50])
    return w


@pytest.fixture(scope='module')
def drive_model():
    """The nominal drive's own small-signal model [rad/s per V]: the model a perfect
    identification would hand the watch."""
    from pmsm_daq_bridge.physical import load_physical_drive, small_signal_ss

    return small_signal_ss(load_physical_drive()).scaled(DRIVE.speed_per_volt), 0.0


@pytest.fixture(scope='module')
def x3_run():
    """20 s of the loop on the physical drive model, its load inertia x3 from 5 s on."""
    from pmsm_bringup.experiments.drift_run import drift_run

    return drift_run({'j_load': 3e-3}, t_change=5.0, duration=20.0, noise_std=0.005)


def test_load_inertia_x3_at_5_s_is_found_within_1_s(drive_model, x3_run):
    run = x3_run
    w = _watch(run, *drive_model)
    assert w.alarm[0]
    ch = w.change(0)
    assert 5.0 < ch.alarm_s <= 6.0, ch
    assert 4.5 <= ch.onset_s <= ch.alarm_s
    assert ch.residual_rms > 3.0                   # well beyond the noise


def test_a_steady_run_gives_no_alarm(drive_model):
    from pmsm_bringup.experiments.drift_run import drift_run

    run = drift_run(None, duration=20.0, noise_std=0.005, seed=1)
    w = _watch(run, *drive_model)
    assert w.calibrated and not w.alarm[0]
    assert w.g[0] < w.h


# -- re-identification from the running loop -------------------------------------------------

def _truth(changes):
    """Static gain [rad/s per V] and dominant pole of the changed drive's small-signal model."""
    from pmsm_bringup.experiments.drift_run import static_gain
    from pmsm_daq_bridge.physical import load_physical_drive, small_signal_zpk

    z = small_signal_zpk(load_physical_drive().with_(**changes))
    return static_gain(z) * DRIVE.speed_per_volt, dominant_pole(z.poles)


def _errors(res, changes):
    g, p = _truth(changes)
    q = complex(*res['dominant_pole'])
    return abs(res['static_gain'] / g - 1.0), abs(q - p) / abs(p)


def _nominal():
    from pmsm_bringup.experiments.drift_run import drive_model
    from pmsm_daq_bridge.physical import load_physical_drive

    return drive_model(load_physical_drive())


def test_reidentified_after_the_alarm_within_10_percent(drive_model, x3_run):
    """The 2 s after the alarm refit the current model (the nominal drive's own): gain and
    dominant pole within 10 % of the changed drive's own small-signal model, where the model
    before was 43 % off in its pole."""
    run = x3_run
    w = _watch(run, *drive_model)
    a = int(w.alarm_n[0])
    b = a + int(round(2.0 / run.ts))
    m = _nominal()
    res = refit_window(m['num'], m['den'], m['delay_s'], run.ts, run.u[a:b], run.y[a:b])
    gain_err, pole_err = _errors(res, {'j_load': 3e-3})
    assert gain_err < 0.10 and pole_err < 0.10, (res, gain_err, pole_err)
    from pmsm_identification.drift import second_order

    n2, d2, _ = second_order(m['num'], m['den'])
    p0 = dominant_pole(np.roots(d2))
    before = _errors({'static_gain': n2[-1] / d2[-1], 'dominant_pole': [p0.real, p0.imag]},
                     {'j_load': 3e-3})
    assert before[1] > 0.3


def test_a_steady_reference_is_too_poor_without_dither_and_enough_with_it():
    from pmsm_bringup.experiments.drift_run import R0, drift_run

    m = _nominal()
    window = slice(int(5.3 / TS), int(7.3 / TS))
    flat = np.full(int(8.0 / TS), R0)
    run = drift_run({'j_load': 3e-3}, duration=8.0, reference=flat, noise_std=0.005)
    with pytest.raises(PoorExcitation, match='dither'):
        refit_window(m['num'], m['den'], m['delay_s'], TS, run.u[window], run.y[window])
    run = drift_run({'j_load': 3e-3}, duration=8.0, reference=flat, noise_std=0.005,
                    dither=0.05)
    assert np.abs(np.diff(run.u)).max() < 0.25      # bounded: 2 x 0.05 V plus the loop's move
    res = refit_window(m['num'], m['den'], m['delay_s'], TS, run.u[window], run.y[window])
    gain_err, pole_err = _errors(res, {'j_load': 3e-3})
    assert gain_err < 0.10 and pole_err < 0.10, (res, gain_err, pole_err)


# -- the pairing of two topics and the faults ------------------------------------------------

@pytest.mark.parametrize('order', ['speed_first', 'command_first', 'mixed'])
def test_pairing_finds_which_command_answers_which_sample(order):
    """Commands u[n] answer speeds y[n] of the model; the messages come in either order (and
    mixed, a command one sample late now and then): every pair is the right one, also after
    a stretch of unanswered samples (the controller off) made it align afresh."""
    from pmsm_identification.drift import Pairing

    rng = np.random.default_rng(4)
    u = 2.0 + np.repeat(rng.choice([-0.3, 0.3], size=120), 25)
    y = simulate_tf(NUM, DEN, TS, u, 0.0)
    pairing = Pairing(lambda: Predictor((NUM, DEN), TS), align_n=500)
    flips = rng.random(u.size) < 0.5
    late = rng.random(u.size) < 0.1
    held = None
    got = []
    for n in range(u.size):
        first = {'speed_first': True, 'command_first': False, 'mixed': flips[n]}[order]
        if 1500 <= n < 1600:                 # the controller off: samples unanswered
            pairing.speed(y[n], stamp=n * TS)
            continue
        if first:
            pairing.speed(y[n], stamp=n * TS)
            if order == 'mixed' and late[n] and held is None:
                held = u[n]
                continue
            if held is not None:
                pairing.command(held)
                held = None
            pairing.command(u[n])
        else:
            if held is not None:             # each topic keeps its order
                pairing.command(held)
                held = None
            pairing.command(u[n])
            pairing.speed(y[n], stamp=n * TS)
        out, _ = pairing.take()
        got += out
    assert len(got) > 2000
    for uu, yy, _e, stamp in got:
        n = int(round(stamp / TS))
        assert uu == u[n] and yy == y[n]
    assert pairing.realigned >= 1


def test_faults_torque_limit_held_and_stall():
    from pmsm_identification.drift import FaultWatch

    f = FaultWatch(TS, torque_limit=8.0, limit_time=0.2)
    e = np.full(100, 7.0)
    assert f.update(np.full(100, 2.0), np.full(100, 60.0), e) is None
    e[:] = 8.0                               # at the limit, 0.1 s, then 0.1 s more
    assert f.update(np.full(100, 2.0), np.full(100, 60.0), e) is None
    why = f.update(np.full(100, 2.0), np.full(100, 60.0), e)
    assert 'torque limit' in why
    g = FaultWatch(TS, stall_time=0.5)
    nan = np.full(600, np.nan)               # no torque measured: never a limit
    assert g.update(np.full(600, 0.2), np.zeros(600), nan) is None     # no command: at rest
    assert 'stalled' in g.update(np.full(600, 2.0), np.zeros(600), nan)
    with pytest.raises(ValueError, match='torque_limit'):
        FaultWatch(TS, torque_limit=-1.0)


def test_the_predictor_settles_before_the_calibration():
    """A watch started on a loop that is still on its way up (a start at rest) calibrates
    on what follows, not on the start."""
    from pmsm_bringup.experiments.drift_run import drift_run, drive_model
    from pmsm_daq_bridge.physical import load_physical_drive

    m = drive_model(load_physical_drive())
    run = drift_run(None, duration=4.0, noise_std=0.005)
    step = np.concatenate([np.zeros(200), run.u])          # the watch sees a jump of 2 V
    ys = np.concatenate([np.full(200, 0.0), run.y])
    settled = DriftWatch((m['num'], m['den']), TS, settings=WatchSettings(calibrate=1.0))
    settled.update(step, ys)
    raw = DriftWatch((m['num'], m['den']), TS,
                     settings=WatchSettings(calibrate=1.0, settle=0.0))
    raw.update(step, ys)
    assert settled.calibrated and raw.calibrated
    assert settled.sd[0] < raw.sd[0] / 3.0
    assert settled.sigma[0] < 2.0 * 0.005 * DRIVE.speed_per_volt     # about its noise
