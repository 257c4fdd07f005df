"""The batched closed loop runs the controller's law on the discretized model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pmsm_acs_tuner.closed_loop import ClosedLoop, LoopSpec, validate_model
from pmsm_acs_tuner.metrics import step_metrics
from pmsm_acs_tuner.tuner import Tuner, linear_spectral_radius
from pmsm_common.drive import DRIVE
from pmsm_identification.lti import discretize

from pmsm_controller import law

NUM, DEN = DRIVE.model_rad()     # Table 1 in topic units [rad/s per V]
SPV = DRIVE.speed_per_volt
GAINS = np.array([[0.15, 4.0, 8e-4], [0.05, 1.0, 0.0], [0.3, 20.0, 2e-3]])


def _reference_loop(gains, spec: LoopSpec):
    """Sample by sample with the public APIs: lti model step + law.step (batch)."""
    m = discretize(NUM, DEN, spec.ts)
    n = spec.n_samples
    b = gains.shape[0]
    params = law.pack_params(gains[:, 0], gains[:, 1], gains[:, 2], u_min=spec.u_min,
                             u_max=spec.u_max, d_filter_tau=spec.d_filter_tau,
                             tracking_tau=spec.tracking_tau, ke=spec.ke, kde=spec.kde)
    opts = law.pack_options(mode=spec.mode, derivative_on=spec.derivative_on,
                            anti_windup=spec.anti_windup, batch=b)
    from pmsm_controller.rules import load_rules
    tables = load_rules()
    x = m.initial_state(b)
    state = law.init_state(b)
    ys, us = np.empty((b, n)), np.empty((b, n))
    for k in range(n):
        y = x @ m.cd
        u, state, _ = law.step(params, opts, tables, spec.reference, y, spec.ts, state)
        u = np.clip(u, spec.u_min, spec.u_max)
        d = 0.0
        if spec.load_time >= 0 and k * spec.ts >= spec.load_time - 1e-12:
            d = -spec.volts_per_newton_metre * spec.load_torque
        _, x = m.step(x, u + d)
        ys[:, k], us[:, k] = y, u
    return ys, us


@pytest.mark.parametrize('spec', [
    LoopSpec(horizon=0.3),
    LoopSpec(horizon=0.3, anti_windup='conditional_integration', derivative_on='error'),
    LoopSpec(horizon=0.3, load_time=0.15, load_torque=0.5, volts_per_newton_metre=1.0),
])
def test_jitted_loop_equals_the_law_stepped_sample_by_sample(spec):
    cl = ClosedLoop(NUM, DEN, spec)
    res = cl.simulate(GAINS, record=True)
    y_ref, u_ref = _reference_loop(GAINS, spec)
    np.testing.assert_allclose(res.y, y_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.u, u_ref, rtol=0, atol=1e-12)
    assert np.all((res.u >= spec.u_min) & (res.u <= spec.u_max))


def test_fstpid_mode_equals_the_law_too():
    spec = LoopSpec(horizon=0.2, mode='fstpid')
    cl = ClosedLoop(NUM, DEN, spec)
    g = np.hstack([GAINS, np.full((3, 1), spec.ke), np.full((3, 1), spec.kde),
                   np.ones((3, 3))])     # fuzzy output scaling 1: the rules as they are
    res = cl.simulate(g, record=True)
    y_ref, _ = _reference_loop(GAINS, spec)
    np.testing.assert_allclose(res.y, y_ref, rtol=0, atol=1e-9)


def test_streamed_metrics_equal_metrics_of_the_trace():
    cl = ClosedLoop(NUM, DEN, LoopSpec(horizon=0.5))
    res = cl.simulate(GAINS, record=True)
    ref = step_metrics(res.y, cl.spec.reference, cl.spec.ts)
    for name, a in res.metrics.as_arrays().items():
        np.testing.assert_allclose(a, getattr(ref, name), rtol=1e-9, atol=1e-12,
                                   err_msg=name)


def test_batch_equals_stacked_single_runs_and_numpy_baseline():
    cl = ClosedLoop(NUM, DEN, LoopSpec(horizon=0.2))
    whole = cl.simulate(GAINS, record=True).y
    for i in range(GAINS.shape[0]):
        np.testing.assert_array_equal(cl.simulate(GAINS[i:i + 1], record=True).y[0], whole[i])
    np.testing.assert_allclose(cl.simulate_numpy(GAINS).y, whole, rtol=0, atol=1e-9)


def test_paper_gains_are_unstable_at_1khz():
    tu = Tuner(NUM, DEN)
    s = tu.summary([[60.0, 20.0, 3.0]])
    assert s['cost'] == tu.cost_spec.worst and not s['scored']
    assert s['linear_spectral_radius'] > 1.0
    # Read in the paper's units (V per speed-volt), still unstable:
    sp = tu.summary([[60.0 / SPV, 20.0 / SPV, 3.0 / SPV]])
    assert sp['linear_spectral_radius'] > 1.0 and not sp['scored']
    good = tu.summary([[0.15, 4.0, 8e-4]])
    assert good['linear_spectral_radius'] < 1.0 and good['scored']


def test_spectral_radius_matches_a_long_unclamped_run():
    cl = ClosedLoop(NUM, DEN, LoopSpec(horizon=2.0, u_min=-1e9, u_max=1e9))
    for g, stable in (([0.15, 4.0, 8e-4], True), ([1.0, 50.0, 0.0], False)):
        rho = linear_spectral_radius(cl.model, *g, cl.spec.d_filter_tau)
        y = cl.simulate([g], record=True).y[0]
        assert (rho < 1.0) == stable
        assert (abs(y[-1] - cl.spec.reference) < 1e-6) == stable


@pytest.mark.parametrize('num, den, why', [
    ([1.0], [1.0, -1.0], 'not stable'),
    ([1.0], [1.0, 0.0], 'not stable'),
    ([1.0, 1.0], [1.0, 2.0], 'strictly proper'),
    ([-1.0], [1.0, 2.0], 'positive'),
    ([1.0], [float('nan'), 1.0], 'finite'),
    ([1.0, 2.0, 3.0], [1.0, 2.0], 'improper'),
])
def test_bad_models_refused(num, den, why):
    with pytest.raises(ValueError, match=why):
        validate_model(num, den)


@pytest.mark.parametrize('kw', [{'ts': 0.0}, {'horizon': 0.001}, {'reference': 0.0},
                                {'u_min': 5.0}, {'mode': 'fuzzy'}, {'tracking_tau': -1.0}])
def test_bad_loop_specs_refused(kw):
    with pytest.raises(ValueError):
        LoopSpec(**kw)


def test_ultimate_gain_matches_python_control_gain_margin():
    import control
    from pmsm_acs_tuner.tuner import ultimate_gain

    cl = ClosedLoop(NUM, DEN, LoopSpec())
    ku, tu = ultimate_gain(cl.model)
    gm, _, wg, _ = control.margin(control.c2d(control.tf(NUM, DEN), cl.spec.ts))
    assert ku == pytest.approx(gm, rel=1e-6)
    assert tu == pytest.approx(2 * math.pi / wg, rel=1e-6)


def test_the_loop_runs_the_law_bit_for_bit():
    """Each command of the jitted loop is exactly what the law (run_trace, the node's
    step_one per sample) answers to the speed the loop saw: same law, same bits."""
    # with the fuzzy output scaling (kp1_scale, ki1_scale, kd1_scale) away from 1
    fz = np.hstack([GAINS, np.full((3, 1), 0.02), np.full((3, 1), 2e-3),
                    np.tile([0.6, 0.8, 0.5], (3, 1))])
    for spec, g in ((LoopSpec(horizon=0.3), GAINS),
                    (LoopSpec(horizon=0.2, mode='fstpid', derivative_on='error'), fz),
                    # the law's newer settings reach the loop the same way
                    (LoopSpec(horizon=0.3, setpoint_weight=0.4, d_setpoint_weight=0.5,
                              i_deadband=2.0, i_min=-math.inf, i_max=3.0, tracking_tau=0.0),
                     GAINS),
                    (LoopSpec(horizon=0.2, mode='fstpid', setpoint_weight=0.0,
                              i_max=math.inf, anti_windup='conditional_integration'), fz)):
        cl = ClosedLoop(NUM, DEN, spec)
        res = cl.simulate(g, record=True)
        u, _, _ = law.run_trace(cl.pack(g), cl._opts1, cl.tables, cl.r, res.y, spec.ts,
                                law.init_state(g.shape[0]))
        np.testing.assert_array_equal(u, res.u)


def test_threads_and_the_serial_kernel_give_the_same_bits():
    import numba

    rng = np.random.default_rng(3)
    tu = Tuner(NUM, DEN)
    g = rng.random((37, 3)) * tu.encoding.max_value[None, :]
    cl = tu.loop
    one = cl.simulate(g, record=True, threads=1)
    for threads in (0, 2, numba.config.NUMBA_NUM_THREADS):
        other = cl.simulate(g, record=True, threads=threads)
        np.testing.assert_array_equal(other.y, one.y)
        for name, a in other.metrics.as_arrays().items():
            np.testing.assert_array_equal(a, getattr(one.metrics, name), err_msg=name)
    with pytest.raises(ValueError, match='threads'):
        cl.simulate(g, threads=-1)


@pytest.mark.parametrize('target', ['pid', 'fstpid'])
def test_early_exit_changes_no_cost_and_ends_only_hopeless_candidates(target):
    rng = np.random.default_rng(7)
    tu = Tuner(NUM, DEN, target=target)
    g = rng.random((300, len(tu.gain_names))) * tu.encoding.max_value[None, :]
    if target == 'fstpid':
        g[:, 3:] = np.maximum(g[:, 3:], 1e-4)
    full_cost, full_m = tu.evaluate(g)
    fast_cost, fast_m = tu.evaluate(g, early_exit=True)
    np.testing.assert_array_equal(fast_cost, full_cost)
    worst = full_cost == tu.cost_spec.worst
    assert 0 < worst.sum() < g.shape[0]          # the batch has both kinds
    ended = ~np.isfinite(fast_m.iae) & np.isfinite(full_m.iae)
    assert ended.any() and np.all(worst[ended])
    for name, a in fast_m.as_arrays().items():    # everything else untouched
        np.testing.assert_array_equal(a[~ended], getattr(full_m, name)[~ended], err_msg=name)
    res = tu.loop.simulate(g, record=True, exit_hold=tu.cost_spec.hold)
    assert np.all(np.isnan(res.y[ended, -1])) and np.all(np.isfinite(res.y[~ended]))
