"""Physical drive model: against gym-electric-motor, against its own analytic small-signal
model (state space, zeros-poles-gain, transfer function), the packaged speed-loop fit, the
float path's bits, limits and friction."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import scipy.signal
from pmsm_common.drive import DRIVE
from pmsm_daq_bridge.daq_profile import CONVERTERS
from pmsm_daq_bridge.physical import (
    IQ,
    NX,
    VD,
    VQ,
    PhysicalDriveError,
    PhysicalPlant,
    W,
    fit_speed_loop,
    load_physical_drive,
    simulate_motor,
    small_signal_ss,
    small_signal_tf,
    small_signal_zpk,
)
from pmsm_daq_bridge.plant import Plant

from pmsm_identification import lti

DRIVE_P = load_physical_drive()


@pytest.fixture(autouse=True)
def _quiet_bad_coefficients():
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', scipy.signal.BadCoefficients)
        yield


def _motor_inputs(drive, n: int) -> np.ndarray:
    t = np.arange(n) * drive.dt
    v = np.zeros((n, 2))
    v[:, 0] = 10.0 * np.sin(2 * math.pi * 50.0 * t)
    v[:, 1] = 40.0 + 30.0 * np.sin(2 * math.pi * 20.0 * t)
    return v


def test_motor_matches_gym_electric_motor():
    """The dq motor and mechanics against GEM's PMSM (dopri5) on the same dq voltages from
    rest, 100 ms at 16 kHz. Tolerance: 1e-3 of each signal's peak (measured: 6e-5 for the
    currents, 1.4e-4 for the speed; GEM smooths the Coulomb term below 1e-3 rad/s)."""
    pytest.importorskip('gym_electric_motor')
    from pmsm_daq_bridge.gem_reference import gem_simulate_motor

    v = _motor_inputs(DRIVE_P, 1600)
    ours = simulate_motor(DRIVE_P, v)
    ref = gem_simulate_motor(DRIVE_P, v, 'dopri5')
    peak = np.max(np.abs(ref), axis=0)
    assert peak[2] > 10.0   # the shaft really turns
    for j, name in enumerate(('i_d', 'i_q', 'omega')):
        np.testing.assert_allclose(ours[:, j], ref[:, j], rtol=0, atol=1e-3 * peak[j],
                                   err_msg=name)


def test_motor_steady_state_is_analytic():
    """Constant v_q, no friction: after 2 s the state solves the steady-state equations
    0 = -R i_d + p w L i_q, v_q = R i_q + p w (L i_d + psi), kt' i_q = B w (to 1e-9)."""
    d = DRIVE_P.with_(coulomb=0.0)
    v = np.zeros((16000 * 2, 2))
    v[:, 1] = 50.0
    i_d, i_q, w = simulate_motor(d, v)[-1]
    we = d.pole_pairs * w
    assert w > 10.0
    np.testing.assert_allclose([-d.ra * i_d + we * d.la * i_q,
                                50.0 - d.ra * i_q - we * (d.la * i_d + d.psi),
                                d.kt_dq * i_q - d.damping * w], 0.0, atol=1e-9)


def _small_step(drive, u0=2.0, du=0.1, load=1.0, n0=500, n1=500):
    plant = PhysicalPlant(drive, profile=None)
    u = np.full(n0 + n1, u0)
    u[n0:] += du
    y = plant.simulate(u, load=load).speed_volts
    return (y[n0:] - y[n0 - 1]) / du


def test_small_signal_matches_own_analytic_tf():
    """A 0.1 V step at 2 V under 1 N m against :func:`small_signal_tf` (ZOH at 1 kHz).
    Tolerance 3 % of the step's final value: the analytic model writes the sampled loops'
    delays as first-order lags (measured 2.1 %)."""
    dy = _small_step(DRIVE_P)
    num, den = small_signal_tf(DRIVE_P)
    ref = Plant(num, den, 1e-3, profile=None, speed_per_volt=1.0).simulate(
        np.ones(dy.size)).speed_volts
    np.testing.assert_allclose(ref[-1], DRIVE_P.target_gain, rtol=1e-4)
    np.testing.assert_allclose(dy, ref, rtol=0, atol=0.03 * DRIVE_P.target_gain)


def test_small_signal_step_of_the_state_space_is_the_measured_one():
    """The same 0.1 V step against the ZOH-discretized :func:`small_signal_ss` (its own
    coordinates; 3 % as above), which is the transfer function's step to 1e-9."""
    dy = _small_step(DRIVE_P)
    m = lti.discretize_model(small_signal_ss(DRIVE_P), 1e-3)
    y, _ = lti.simulate(m, np.ones(dy.size))
    np.testing.assert_allclose(dy, y, rtol=0, atol=0.03 * DRIVE_P.target_gain)
    ref = Plant(*small_signal_tf(DRIVE_P), 1e-3, profile=None, speed_per_volt=1.0).simulate(
        np.ones(dy.size)).speed_volts
    np.testing.assert_allclose(y, ref, rtol=0, atol=1e-9 * DRIVE_P.target_gain)


def _blocks_response(d, s):
    """The blocks of small_signal_ss's docstring, each evaluated at ``s`` and combined by
    complex arithmetic (no realization, no polynomial)."""
    def lag(tau):
        return 1.0 / (tau * s + 1.0)

    open_c = (d.kpc + d.kic / s) * lag(d.loop_delay) / (d.la * s + d.ra)
    gc = open_c / (1.0 + open_c)
    f = lag(d.t_speed / 2.0) * (d.kp + d.ki / s) * gc * d.kt_dq / (d.inertia * s + d.damping)
    h = lag(d.speed_filter_tau)
    return d.k_sp * lag(d.setpoint_tau) * f * h / (1.0 + f * h) * lag(d.ao_filter_tau) / \
        d.speed_per_volt


@pytest.mark.parametrize('changes', [{}, {'speed_filter_tau': 0.0, 'kp': 0.0},
                                     {'ao_filter_tau': 5e-3, 'j_load': 4e-3}])
def test_small_signal_ss_zpk_and_tf_agree(changes):
    """State space, zeros-poles-gain and transfer function of the small-signal model agree
    with the blocks evaluated one by one to 1e-6 relative over 1..1e4 rad/s; the state space
    is minimal (order 9 with every lag, the speed filter shared by feedback and output), its
    zeros are the two PI zeros and its static gain the setpoint path's."""
    d = DRIVE_P.with_(**changes)
    s = 1j * np.logspace(0, 4, 400)
    ref = _blocks_response(d, s)
    ss, zpk = small_signal_ss(d), small_signal_zpk(d)
    num, den = small_signal_tf(d)
    for got in (ss.response(s), zpk.response(s), np.polyval(num, s) / np.polyval(den, s)):
        np.testing.assert_allclose(got, ref, rtol=1e-6)
    lags = sum(getattr(d, k) > 0 for k in ('setpoint_tau', 'speed_filter_tau',
                                           'ao_filter_tau'))
    assert ss.nx == 6 + lags and len(den) == ss.nx + 1
    pi_zeros = [-d.kic / d.kpc] + ([-d.ki / d.kp] if d.kp > 0 else [])
    np.testing.assert_allclose(np.sort(zpk.zeros.real), np.sort(pi_zeros), rtol=1e-8)
    assert ss.dc_gain() == pytest.approx(d.target_gain, rel=1e-9)
    assert np.all(zpk.poles.real < 0)


def test_small_signal_close_to_table1():
    """The drive's small-signal step response is Table 1's to a fit of at least 94 %
    (NRMSE fit, measured 95.9 %), with the same static gain."""
    dy = _small_step(DRIVE_P)
    ref = Plant(DRIVE.model.num, DRIVE.model.den, 1e-3, profile=None,
                speed_per_volt=1.0).simulate(np.ones(dy.size)).speed_volts
    fit = 100.0 * (1.0 - np.linalg.norm(dy - ref) / np.linalg.norm(ref - ref.mean()))
    assert fit >= 94.0
    assert dy[-1] == pytest.approx(DRIVE.model.static_gain, rel=1e-6)


def test_packaged_speed_loop_is_the_fit():
    """kp, ki and setpoint_tau of physical_drive.yaml are what fit_speed_loop finds (1 %)."""
    fitted, info = fit_speed_loop(DRIVE_P.with_(kp=0.1, ki=10.0, setpoint_tau=1e-2))
    assert info['fit_percent'] > 96.0
    assert info['fit_percent'] > info['fit_percent_reduced_design']
    for k in ('kp', 'ki', 'setpoint_tau'):
        assert getattr(DRIVE_P, k) == pytest.approx(getattr(fitted, k), rel=1e-2), k


def test_fit_refuses_too_small_inertia():
    with pytest.raises(ValueError, match='raise j_load'):
        fit_speed_loop(DRIVE_P.with_(j_load=0.0))


def test_float_path_and_batches_give_the_same_bits():
    plant = PhysicalPlant(DRIVE_P, noise_std=2e-3)
    rng_u = np.random.default_rng(3)
    n = 300
    u = rng_u.uniform(-1.0, 6.0, size=(3, n))
    load = np.where(np.arange(n) < 150, 1.0, 0.5)[None, :].repeat(3, 0)
    run = plant.simulate(u, load, rng=np.random.default_rng(7))
    # one row alone: same bits as in the batch
    run1 = plant.simulate(u[1], load[1], rng=np.random.default_rng(0))
    run1b = plant.simulate(u[1:2], load[1:2], rng=np.random.default_rng(0))
    np.testing.assert_array_equal(run1.speed, run1b.speed[0])
    np.testing.assert_array_equal(run1.x_final, run1b.x_final)
    # the float path the node runs (command, measure, advance), row 1 of the batch, with the
    # node's state array (advanced in place) and with a list of floats
    clean = PhysicalPlant(DRIVE_P)
    ref = clean.simulate(u[1:2], load[1:2])
    for x in (clean.scalar_state(), [0.0] * NX):
        first = x
        speeds = []
        for k in range(n):
            a, _ = clean.command_scalar(u[1, k])
            uin = clean.input_scalar(a, load[1, k])
            speeds.append(clean.measure_scalar(x, uin))
            x = clean.advance_scalar(x, uin)
        assert (x is first) == isinstance(first, np.ndarray)
        np.testing.assert_array_equal(np.array(speeds), ref.speed[0])
        np.testing.assert_array_equal(np.array(x), ref.x_final[0])
    # step() is the same sample
    xs = clean.initial_state(3)
    for k in range(5):
        s, xs, applied, clamped = clean.step(xs, u[:, k], load[:, k])
    np.testing.assert_array_equal(xs, clean.simulate(u[:, :5], load[:, :5]).x_final)
    assert run.speed.shape == (3, n)


def test_limits_hold_on_a_full_step():
    """0 -> 5 V (clamped from 9 V) under 1.5 N m: |i_q| <= I_max, |v_dq| <= V_max, and the
    speed settles at the setpoint."""
    d = DRIVE_P
    plant = PhysicalPlant(d)
    x = plant.initial_state(1)
    iq, vmag = [], []
    for _k in range(400):
        _, x, applied, clamped = plant.step(x, 9.0, 1.5)
        assert applied[0] == CONVERTERS.ao_max and clamped[0]
        iq.append(x[0, IQ])
        vmag.append(math.hypot(x[0, VD], x[0, VQ]))
    assert max(abs(v) for v in iq) <= d.current_limit * 1.02   # current loop overshoot
    assert max(vmag) <= d.v_max * (1 + 1e-12)
    assert max(abs(v) for v in iq) > 0.9 * d.current_limit    # the limit was reached
    assert x[0, W] == pytest.approx(d.k_sp * 5.0, rel=1e-3)


def test_coulomb_friction_sticks_and_drive_rejects_load():
    plant = PhysicalPlant(DRIVE_P, profile=None)
    # at 0 V a load below the dry friction does not move the shaft at all
    run = plant.simulate(np.zeros(200), load=0.8 * DRIVE_P.coulomb)
    assert np.all(run.x_final[0, W] == 0.0) and np.all(run.speed == 0.0)
    # the drive's integral action removes the load's effect on the steady speed
    ends = [plant.simulate(np.full(1500, 2.0), load=tl).speed_volts[-1] for tl in (0.5, 1.5)]
    assert ends[0] == pytest.approx(ends[1], rel=1e-6)
    assert ends[0] == pytest.approx(2.0 * DRIVE.model.static_gain, rel=1e-6)


def test_loop_period_must_be_whole_inner_periods():
    with pytest.raises(ValueError, match='inner periods'):
        PhysicalPlant(DRIVE_P, ts=1.03e-4)
    assert PhysicalPlant(DRIVE_P, ts=1.0 / 125.0).params[1] == 128


@pytest.mark.parametrize('text, match', [
    ('[1, 2]', 'is a mapping'),
    ('schema: 1', 'missing section'),
    ('bogus: {}', 'unknown section'),
    ('{motor: {pole_pairs: 3}}', 'need {value'),
])
def test_bad_files_give_one_line(tmp_path, text, match):
    p = tmp_path / 'd.yaml'
    p.write_text(text)
    with pytest.raises(PhysicalDriveError, match=match) as e:
        load_physical_drive(p)
    assert '\n' not in str(e.value)


def test_bad_value_names_the_key(tmp_path):
    from importlib import resources

    text = (resources.files('pmsm_daq_bridge') / 'data' / 'physical_drive.yaml').read_text()
    p = tmp_path / 'd.yaml'
    p.write_text(text.replace('value: 1.0e-3', 'value: -1.0e-3', 1))
    with pytest.raises(PhysicalDriveError, match='j_load'):
        load_physical_drive(p)
