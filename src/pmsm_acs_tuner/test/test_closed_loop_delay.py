"""The batched closed loop with the drive profile's I/O delay (fractional and whole periods)."""

from __future__ import annotations

import numpy as np
import pytest
from pmsm_acs_tuner.closed_loop import ClosedLoop, LoopSpec
from pmsm_acs_tuner.margins import split_delay
from pmsm_common.drive import DRIVE, load_profile

from pmsm_controller import law

NUM, DEN = DRIVE.model_rad()     # Table 1 in topic units [rad/s per V]
GAINS = np.array([[0.05, 1.5, 2e-4], [0.02, 0.8, 0.0], [0.08, 3.0, 5e-4]])


def _replay_plant(cl: ClosedLoop, u: np.ndarray) -> np.ndarray:
    """The delay-free plant update ``x' = Ad x + Bd (u + d)``, ``y = Cd x`` in plain Python
    floats, in the order of operations the kernel uses (IEEE doubles, no FMA: the same bits
    as the loop had before the delay line existed)."""
    m = cl.model
    ad, bd, cd = m.ad.tolist(), m.bd.tolist(), m.cd.tolist()
    nx = len(bd)
    ys = np.empty(u.shape)
    for b in range(u.shape[0]):
        x = [0.0] * nx
        for k in range(u.shape[1]):
            y = 0.0
            for i in range(nx):
                y += cd[i] * x[i]
            ys[b, k] = y
            v = float(u[b, k]) + float(cl.dist[k])
            xn = []
            for i in range(nx):
                acc = bd[i] * v
                for j in range(nx):
                    acc += ad[i][j] * x[j]
                xn.append(acc)
            x = xn
    return ys


@pytest.mark.parametrize('spec', [
    LoopSpec(horizon=0.3, ts=1e-3, io_delay=0.0),
    LoopSpec(horizon=0.5, ts=0.01, io_delay=0.0, load_time=0.25, load_torque=0.3,
             volts_per_newton_metre=1.0),
])
def test_no_delay_is_the_delay_free_loop_bit_for_bit(spec):
    cl = ClosedLoop(NUM, DEN, spec)
    assert cl.plant.whole == 0 and cl.plant.frac == 0.0 and not np.any(cl.plant.b1)
    res = cl.simulate(GAINS, record=True)
    np.testing.assert_array_equal(res.y, _replay_plant(cl, res.u))
    # and the commands are the law's answers to those speeds (the loop is closed)
    u, _, _ = law.run_trace(cl.pack(GAINS), cl._opts1, cl.tables, cl.r, res.y, spec.ts,
                            law.init_state(GAINS.shape[0]))
    np.testing.assert_array_equal(u, res.u)


def test_a_whole_period_delay_is_the_command_shifted_bit_for_bit():
    spec = LoopSpec(horizon=0.5, ts=0.01, io_delay=0.02)
    cl = ClosedLoop(NUM, DEN, spec)
    assert (cl.plant.whole, cl.plant.frac) == (2, 0.0)
    res = cl.simulate(GAINS, record=True)
    shifted = np.hstack([np.zeros((GAINS.shape[0], 2)), res.u[:, :-2]])
    np.testing.assert_array_equal(res.y, _replay_plant(cl, shifted))


def _lsim_delayed(num, den, ts: float, delay: float, u: np.ndarray, sub: int) -> np.ndarray:
    """The continuous plant driven by ``u_k`` held over ``[k ts + delay, (k+1) ts + delay)``
    (0 before), by scipy.signal.lsim on a grid ``ts / sub`` that holds every switching instant
    (``delay`` a multiple of it), read at the sampling instants ``k ts``."""
    import scipy.signal

    h = ts / sub
    lag = int(round(delay / h))
    assert abs(lag * h - delay) < 1e-12
    n = u.shape[0]
    fine = np.zeros(n * sub)
    held = np.repeat(u, sub)
    fine[lag:] = held[:n * sub - lag]
    t = np.arange(n * sub) * h
    _, y, _ = scipy.signal.lsim((num, den), fine, t, interp=False)
    return y[::sub]


@pytest.mark.parametrize('ts, delay, sub', [(0.01, 0.002, 10), (0.01, 0.0137, 100),
                                            (0.001, 0.0, 10), (0.001, 0.0025, 10)])
def test_delayed_loop_matches_lsim_of_the_continuous_plant(ts, delay, sub):
    spec = LoopSpec(horizon=0.4, ts=ts, io_delay=delay)
    cl = ClosedLoop(NUM, DEN, spec)
    res = cl.simulate(GAINS, record=True)
    for b in range(GAINS.shape[0]):
        y_ref = _lsim_delayed(NUM, DEN, ts, delay, res.u[b], sub)
        scale = np.max(np.abs(y_ref))
        assert scale > 1.0
        np.testing.assert_allclose(res.y[b], y_ref, rtol=0, atol=1e-8 * scale)


def test_delay_changes_the_response_and_numpy_baseline_agrees():
    base = ClosedLoop(NUM, DEN, LoopSpec(horizon=0.5, ts=0.01, io_delay=0.0))
    late = ClosedLoop(NUM, DEN, LoopSpec(horizon=0.5, ts=0.01, io_delay=0.0137))
    y0 = base.simulate(GAINS, record=True).y
    res = late.simulate(GAINS, record=True)
    assert np.max(np.abs(res.y - y0)) > 1.0
    np.testing.assert_allclose(late.simulate_numpy(GAINS).y, res.y, rtol=0, atol=1e-9)
    for th in (0, 2):
        np.testing.assert_array_equal(late.simulate(GAINS, record=True, threads=th).y, res.y)


def test_loop_spec_from_profile_and_its_default():
    p = load_profile('usb6008')
    spec = LoopSpec.from_profile(p, horizon=2.0)
    assert spec.ts == p.ts and spec.io_delay == p.timing.io_delay_s
    assert (spec.u_min, spec.u_max) == (p.u_min, p.u_max) and spec.horizon == 2.0
    assert spec.delay_periods == split_delay(p.timing.io_delay_s, p.ts)
    assert LoopSpec().io_delay == DRIVE.timing.io_delay_s and LoopSpec().ts == DRIVE.ts
    with pytest.raises(ValueError, match='no field'):
        LoopSpec.from_profile(p, rate=3)


@pytest.mark.parametrize('kw', [{'io_delay': -1e-3}, {'io_delay': float('nan')},
                                {'io_delay': 2.0, 'horizon': 1.0}])
def test_bad_delays_refused(kw):
    with pytest.raises(ValueError, match='io_delay'):
        LoopSpec(**kw)


@pytest.mark.parametrize('delay, ts, want', [(0.0, 0.01, (0, 0.0)), (0.002, 0.01, (0, 0.002)),
                                             (0.002, 0.001, (2, 0.0)),
                                             (0.0137, 0.01, (1, 0.0037)),
                                             (0.03, 0.01, (3, 0.0))])
def test_split_delay(delay, ts, want):
    m, f = split_delay(delay, ts)
    assert m == want[0] and f == pytest.approx(want[1], abs=1e-15)
