"""The I/O delay of the simulated drive: the delay line, the LTI plant against a fine-step
reference, the physical plant against itself at a finer period, float path = array path."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.linalg
import scipy.signal
from pmsm_common.drive import DRIVE
from pmsm_daq_bridge.io_delay import (
    CommandDelay,
    IoTiming,
    schedule,
    split_delay,
    switch_index,
)
from pmsm_daq_bridge.physical import PhysicalPlant
from pmsm_daq_bridge.plant import Plant

NUM, DEN = DRIVE.model.num, DRIVE.model.den
TS = 0.01          # the USB-6008 profile's period


@pytest.fixture(autouse=True)
def _quiet_bad_coefficients():
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', scipy.signal.BadCoefficients)
        yield


def _commands(n: int) -> np.ndarray:
    k = np.arange(n)
    return np.where(k >= 5, 2.0, 0.5) + np.where(k >= 30, -1.0, 0.0)


# ---------------------------------------------------------------------------- the delay line
@pytest.mark.parametrize('d, m, f', [(0.0, 0, 0.0), (0.002, 0, 0.002), (0.013, 1, 0.003),
                                     (0.03, 3, 0.0), (0.01, 1, 0.0)])
def test_split_delay(d, m, f):
    got_m, got_f = split_delay(d, TS)
    assert got_m == m and got_f == pytest.approx(f, abs=1e-15)
    assert 0.0 <= got_f < TS


def test_timing_validation():
    with pytest.raises(ValueError, match='must not exceed'):
        IoTiming(TS, 0.001, 0.002)
    with pytest.raises(ValueError, match='io_delay'):
        IoTiming(TS, -1e-3)
    with pytest.raises(ValueError, match='ts'):
        IoTiming(0.0, 0.001)
    assert not IoTiming(TS).active and IoTiming(TS, 0.002).active
    with pytest.raises(ValueError, match='Generator'):
        CommandDelay(IoTiming(TS, 0.002, 0.001))


def test_no_jitter_one_switch_per_period_at_the_fraction():
    line = CommandDelay(IoTiming(TS, 0.013))
    out = [line.period(float(v)) for v in range(1, 6)]
    # m = 1: nothing arrives in period 0; command k arrives in period k + 1 at 3 ms
    assert out[0] == (0.0, [])
    for k in range(1, 5):
        start, sw = out[k]
        assert start == float(k - 1 if k > 1 else 0.0)
        assert len(sw) == 1 and sw[0][1] == float(k) and sw[0][0] == pytest.approx(0.003)


@pytest.mark.parametrize('delay, jitter', [(0.002, 0.0), (0.002, 0.001), (0.013, 0.0),
                                           (0.03, 0.0), (0.012, 0.008), (0.0, 0.0)])
def test_schedule_is_the_line_sample_by_sample(delay, jitter):
    timing = IoTiming(TS, delay, jitter)
    u = np.random.default_rng(3).normal(size=400)
    sch = schedule(timing, u, np.random.default_rng(5))
    line = CommandDelay(timing, np.random.default_rng(5))
    for k in range(u.size):
        start, sw = line.period(float(u[k]))
        assert start == sch.start[0, k]
        assert len(sw) == sch.count[0, k]
        assert sw == [(sch.tau[0, k, i], sch.value[0, k, i]) for i in range(len(sw))]


def test_wide_jitter_keeps_the_order_of_the_writes():
    # 2 io_jitter > ts: a command could arrive before the one written before it; it cannot
    timing = IoTiming(TS, 0.012, 0.008)
    u = np.arange(1, 2001, dtype=float)
    sch = schedule(timing, u, np.random.default_rng(1))
    vals = [sch.start[0, 0]]
    for k in range(u.size):
        vals += list(sch.value[0, k, :sch.count[0, k]])
    vals = np.array(vals)
    assert np.all(np.diff(vals) > 0)              # every command, once, in order
    assert sch.width >= 2                         # some periods see two arrivals
    assert (sch.count == 0).any()


def test_jitter_spread_is_uniform_within_its_bounds():
    timing = IoTiming(TS, 0.002, 0.001)
    sch = schedule(timing, np.zeros(20000), np.random.default_rng(9))
    tau = sch.tau[0, :, 0]
    assert tau.min() >= 0.001 and tau.max() <= 0.003
    assert tau.mean() == pytest.approx(0.002, abs=1e-5)
    assert tau.std() == pytest.approx(0.001 / np.sqrt(3.0), rel=0.02)


def test_switch_index():
    dt = 1.0 / 16000.0
    assert switch_index(0.0, dt) == 0
    assert switch_index(2e-3, dt) == 32                   # exactly on an inner period
    assert switch_index(2e-3 + 1e-7, dt) == 33
    np.testing.assert_array_equal(switch_index(np.array([0.0, 2e-3, 2.00001e-3]), dt),
                                  [0, 32, 33])


# ------------------------------------------------------------------------- the LTI plant
def _fine_reference(u: np.ndarray, delay: float, ts: float, factor: int = 100) -> np.ndarray:
    """scipy.signal.lsim at ``factor`` times the rate, the input shifted by the delay."""
    n = u.size
    t = np.arange(n * factor) * ts / factor
    shift = int(round(delay / (ts / factor)))
    assert abs(shift * ts / factor - delay) < 1e-15
    uf = np.concatenate([np.zeros(shift), np.repeat(u, factor)])[:n * factor]
    _, y, _ = scipy.signal.lsim((NUM, DEN), uf, t, interp=False)
    return y[::factor]


@pytest.mark.parametrize('delay', [0.002, 0.0075, 0.013, 0.02])
def test_lti_step_with_delay_matches_a_fine_step_reference(delay):
    u = _commands(80)
    run = Plant(NUM, DEN, TS, profile=None, speed_per_volt=1.0, io_delay=delay).simulate(u)
    ref = _fine_reference(u, delay, TS)
    np.testing.assert_allclose(run.speed_volts, ref, rtol=0, atol=1e-6)
    # and the delay matters: without it the response is elsewhere by far more
    plain = Plant(NUM, DEN, TS, profile=None, speed_per_volt=1.0).simulate(u)
    assert np.max(np.abs(plain.speed_volts - ref)) > 1e-2


def _segment_reference(plant: Plant, u: np.ndarray, delays: np.ndarray) -> np.ndarray:
    """Output of the continuous model under the piecewise-constant input that switches to
    u[k] at k ts + delays[k] (never before the previous switch), integrated segment by
    segment with its own matrix exponential."""
    a, b, c, _ = scipy.signal.tf2ss(NUM, DEN)
    n = a.shape[0]
    ts = plant.ts
    arrivals = np.maximum.accumulate(np.arange(u.size) * ts + delays)

    def hold(x, v, h):
        m = np.zeros((n + 1, n + 1))
        m[:n, :n], m[:n, n] = a * h, b[:, 0] * h
        e = scipy.linalg.expm(m)
        return e[:n, :n] @ x + e[:n, n] * v

    x, cur, y, nxt = np.zeros(n), 0.0, [], 0
    for k in range(u.size):
        y.append(float(c[0] @ x))
        t, end = k * ts, (k + 1) * ts
        while nxt < u.size and arrivals[nxt] < end - 1e-15:
            x = hold(x, cur, arrivals[nxt] - t)
            t, cur = arrivals[nxt], u[nxt]
            nxt += 1
        x = hold(x, cur, end - t)
    return np.array(y)


def test_lti_jitter_matches_a_segment_by_segment_reference():
    timing = IoTiming(TS, 0.002, 0.001)
    u = _commands(120) + 0.3 * np.sin(np.arange(120) * 0.3)
    plant = Plant(NUM, DEN, TS, profile=None, speed_per_volt=1.0, io_delay=timing.delay,
                  io_jitter=timing.jitter)
    run = plant.simulate(u, io_rng=np.random.default_rng(4))
    rng = np.random.default_rng(4)
    delays = np.array([timing.draw(rng) for _ in range(u.size)])
    np.testing.assert_allclose(run.speed_volts, _segment_reference(plant, u, delays), rtol=0,
                               atol=1e-9)


def test_lti_zero_delay_is_todays_plant_bit_for_bit():
    u = _commands(300)
    load = np.where(np.arange(300) > 100, 0.4, 0.0)
    a = Plant(noise_std=0.01).simulate(u, load, rng=np.random.default_rng(2))
    b = Plant(noise_std=0.01, io_delay=0.0, io_jitter=0.0).simulate(
        u, load, rng=np.random.default_rng(2), io_rng=np.random.default_rng(7))
    np.testing.assert_array_equal(a.speed, b.speed)
    np.testing.assert_array_equal(a.x_final, b.x_final)


@pytest.mark.parametrize('num, den', [(NUM, DEN), ((3.0, 50.0), (1.0, 30.0, 900.0, 4000.0)),
                                      ((0.5, 2.0, 30.0), (1.0, 8.0, 40.0)),
                                      ((5.0,), (1.0, 10.0, 0.0)), ((1.0,), (1.0, 2.0, 1.0))])
def test_modal_gamma_is_the_matrix_exponential(num, den):
    # the per-switch Gamma of a jittered plant: modal form (or the matrix exponential for a
    # repeated pole) against the augmented matrix exponential, over the whole period
    p = Plant(num, den, TS, load_gain=0.0, io_delay=0.002, io_jitter=0.001)
    if den == (1.0, 2.0, 1.0):
        assert p._modal is None
    for s in (0.0, 1e-9, 1e-4, 0.003, 0.00999):
        ref = p.gamma(s)
        np.testing.assert_allclose(p._gamma_floats(s), ref, rtol=0,
                                   atol=1e-11 * np.max(np.abs(p.gamma(TS))))


def test_lti_gamma_is_the_models_discretization():
    p = Plant(NUM, DEN, TS, io_delay=0.002)
    np.testing.assert_allclose(p.gamma(TS), p.model.bd, rtol=1e-12)
    np.testing.assert_allclose(p._b_old + p._b_new, p.model.bd, rtol=1e-12)


@pytest.mark.parametrize('jitter', [0.0, 0.001])
def test_lti_float_path_is_the_array_path_and_rows_are_single_runs(jitter):
    n = 250
    u = 1.0 + 0.8 * np.sin(np.arange(n) * 0.07)
    load = np.where(np.arange(n) > 100, 0.3, 0.0)
    plant = Plant(io_delay=0.0025, io_jitter=jitter, noise_std=0.005)
    run = plant.simulate(u, load, rng=np.random.default_rng(1), io_rng=np.random.default_rng(3))
    line = CommandDelay(plant.io, np.random.default_rng(3))
    rng = np.random.default_rng(1)
    x, u_in, speeds = [0.0] * plant.nx, 0.0, []
    for k in range(n):
        speeds.append(plant.measure_scalar(x, u_in, rng))
        applied, _ = plant.command_scalar(float(u[k]))
        start, sw = line.period(applied)
        x, u_in = plant.advance_delayed_scalar(x, start, sw, float(load[k]))
    np.testing.assert_array_equal(np.array(speeds), run.speed)
    if jitter == 0.0:
        # a batch row is the same run alone (without jitter the rows share no draws)
        quiet = Plant(io_delay=0.0025)
        two = quiet.simulate(np.stack([u, 0.5 * u]))
        np.testing.assert_array_equal(two.speed[1], quiet.simulate(0.5 * u).speed)


def test_step_refuses_a_delayed_plant():
    with pytest.raises(ValueError, match='no command history'):
        Plant(io_delay=0.002).step(np.zeros((1, 2)), 1.0)


# -------------------------------------------------------------------- the physical plant
def test_physical_delay_is_the_same_plant_at_a_finer_period_shifted():
    # a 1 ms loop with 1.25 ms of delay = the same drive at 0.25 ms periods with the command
    # sequence repeated 4 times and shifted by 5 fine periods: the same inner steps, bit for bit
    n = 200
    u = np.where(np.arange(n) >= 20, 2.0, 0.0)
    coarse = PhysicalPlant(ts=1e-3, profile=None, io_delay=1.25e-3).simulate(u, np.full(n, 0.5))
    fine_u = np.concatenate([np.zeros(5), np.repeat(u, 4)])[:4 * n]
    fine = PhysicalPlant(ts=0.25e-3, profile=None).simulate(fine_u, np.full(4 * n, 0.5))
    np.testing.assert_array_equal(coarse.speed_volts, fine.speed_volts[::4])
    plain = PhysicalPlant(ts=1e-3, profile=None).simulate(u, np.full(n, 0.5))
    assert np.max(np.abs(plain.speed_volts - coarse.speed_volts)) > 1e-2


@pytest.mark.parametrize('state', ['array', 'list'])
@pytest.mark.parametrize('jitter', [0.0, 4e-4])
def test_physical_float_path_is_the_array_path(jitter, state):
    n = 150
    u = np.where(np.arange(n) >= 20, 2.0, 0.0)
    plant = PhysicalPlant(ts=1e-3, io_delay=1.5e-3, io_jitter=jitter)
    run = plant.simulate(u, np.full(n, 0.5), io_rng=np.random.default_rng(1))
    line = CommandDelay(plant.io, np.random.default_rng(1))
    x = plant.scalar_state() if state == 'array' else plant.initial_state(1)[0].tolist()
    speeds = []
    for k in range(n):
        speeds.append(plant.measure_scalar(x))
        applied, _ = plant.command_scalar(float(u[k]))
        start, sw = line.period(applied)
        x, _ = plant.advance_delayed_scalar(x, start, sw, 0.5)
    np.testing.assert_array_equal(np.array(speeds), run.speed)


def test_physical_zero_delay_is_todays_plant_bit_for_bit():
    n = 100
    u = np.where(np.arange(n) >= 10, 2.0, 0.0)
    a = PhysicalPlant(ts=1e-3).simulate(u, np.full(n, 0.2))
    b = PhysicalPlant(ts=1e-3, io_delay=0.0).simulate(u, np.full(n, 0.2))
    np.testing.assert_array_equal(a.speed, b.speed)
