"""The PID / FSTOPID law: closed-form responses, anti-windup, bumpless changes, batching."""

from __future__ import annotations

import numpy as np
import pytest
from pmsm_controller.rules import load_rules

from pmsm_controller import law

TABLES = load_rules()


def plant(T: float, K: float, dt: float) -> tuple[float, float]:
    """ZOH first-order plant y' = (K u - y) / T: y[k+1] = a y[k] + b u[k]."""
    a = np.exp(-dt / T)
    return a, K * (1.0 - a)


def closed_loop(params, opts, r, n, dt, T=0.05, K=2.0, state=None, changes=None):
    """Sample k: the law reads y[k], answers u[k]; the plant advances. Returns y, u, terms."""
    a, b = plant(T, K, dt)
    B = params.shape[0]
    s = law.init_state(B) if state is None else state
    y = np.zeros(B)
    ys, us, ts = np.zeros((n, B)), np.zeros((n, B)), np.zeros((n, B, law.NT))
    for k in range(n):
        if changes and k in changes:
            params, opts, s = changes[k](params, opts, s)
        u, s, t = law.step(params, opts, TABLES, r, y, dt, s)
        ys[k], us[k], ts[k] = y, u, t
        y = a * y + b * u
    return ys, us, ts


def test_p_only_matches_the_closed_form():
    dt, kp, r = 1e-3, 0.8, 1.0
    a, b = plant(0.05, 2.0, dt)
    p = law.pack_params(kp, 0.0, 0.0, u_min=-100.0, u_max=100.0, i_min=0.0, i_max=0.0)
    o = law.pack_options('pid', anti_windup='none')
    y, u, _ = closed_loop(p, o, r, 300, dt)
    lam = a - b * kp
    yss = b * kp * r / (1.0 - lam)
    k = np.arange(300)
    np.testing.assert_allclose(y[:, 0], yss * (1.0 - lam ** k), rtol=0, atol=1e-12)
    np.testing.assert_allclose(u[:, 0], kp * (r - y[:, 0]), atol=1e-12)


def test_pi_matches_the_exact_discrete_and_the_continuous_response():
    # Ki / Kp = 1 / T cancels the plant pole: y(t) = r (1 - exp(-t K Kp / T)).
    dt, T, K, kp, r = 1e-4, 0.05, 2.0, 1.0, 1.0
    ki = kp / T
    a, b = plant(T, K, dt)
    p = law.pack_params(kp, ki, 0.0, u_min=-100.0, u_max=100.0, i_min=-100.0, i_max=100.0)
    o = law.pack_options('pid', anti_windup='none')
    n = 2000
    y, _, _ = closed_loop(p, o, r, n, dt, T=T, K=K)
    A = np.array([[a - b * kp, b], [-ki * dt, 1.0]])
    Bv = np.array([b * kp * r, ki * dt * r])
    x = np.zeros(2)
    exact = np.zeros(n)
    for k in range(n):
        exact[k] = x[0]
        x = A @ x + Bv
    np.testing.assert_allclose(y[:, 0], exact, atol=1e-10)
    t = np.arange(n) * dt
    # Sampling adds O(dt / tau_c) = 0.4 % here.
    np.testing.assert_allclose(y[:, 0], r * (1 - np.exp(-t * K * kp / T)), atol=1e-2)


@pytest.mark.parametrize('tf', [0.0, 0.002])
def test_filtered_derivative_of_a_ramp_error(tf):
    dt, kd, slope = 1e-3, 0.5, 3.0
    p = law.pack_params(0.0, 0.0, kd, u_min=-100.0, u_max=100.0, d_filter_tau=tf)
    o = law.pack_options('pid', derivative_on='error', anti_windup='none')
    n = 50
    r = slope * dt * np.arange(n)
    u, _, terms = law.run_trace(p, o, TABLES, r, np.zeros(n), dt, law.init_state(1))
    alpha = dt / (tf + dt)
    k = np.arange(n)
    np.testing.assert_allclose(terms[0, :, law.T_D], kd * slope * (1 - (1 - alpha) ** k),
                               atol=1e-12)


def test_derivative_on_measurement_gives_no_kick_on_a_reference_step():
    p = law.pack_params(0.0, 0.0, 1.0, u_min=-100.0, u_max=100.0)
    r = np.r_[np.zeros(5), np.full(5, 10.0)]
    for deriv, kick in (('measurement', False), ('error', True)):
        o = law.pack_options('pid', derivative_on=deriv, anti_windup='none')
        u, _, terms = law.run_trace(p, o, TABLES, r, np.zeros(10), 1e-3, law.init_state(1))
        assert bool(np.abs(terms[0, 5, law.T_D]) > 100.0) is kick


def overshoot_run(aw: str, i_max: float = 100.0):
    # Reference whose transient saturates the 0..5 V output (steady state needs 4 V).
    dt = 1e-3
    p = law.pack_params(0.5, 50.0, 0.0, u_min=0.0, u_max=5.0, tracking_tau=0.01,
                        i_min=-100.0, i_max=i_max)
    o = law.pack_options('pid', anti_windup=aw)
    y, u, t = closed_loop(p, o, 4.0, 800, dt, T=0.1, K=1.0)
    return y[:, 0], u[:, 0], t[:, 0]


def test_anti_windup_strategies_on_a_saturating_step():
    res = {aw: overshoot_run(aw) for aw in law.ANTI_WINDUPS}
    over = {aw: res[aw][0].max() - 4.0 for aw in res}
    assert res['none'][1].max() == 5.0                     # it does saturate
    for _, u, _ in res.values():
        assert np.all((u >= 0.0) & (u <= 5.0))
    assert over['back_calculation'] < 0.5 * over['none']
    assert over['conditional_integration'] < 0.5 * over['none']
    # Conditional integration: while saturated high with e > 0 the integral does not grow.
    _, u, t = res['conditional_integration']
    sat = np.flatnonzero(t[:-1, law.T_SAT] > 0)
    assert sat.size > 0
    assert np.all(np.diff(t[:, law.T_I])[sat] <= 0.0)
    # Back calculation: the integral term is pulled back while saturated.
    _, u, t = res['back_calculation']
    assert t[:, law.T_I].max() < res['none'][2][:, law.T_I].max()
    # Integral clamp.
    _, _, t = overshoot_run('none', i_max=1.0)
    assert t[:, law.T_I].max() <= 1.0


def test_dt_zero_holds_and_bad_input_leaves_state_untouched():
    p = law.pack_params(1.0, 10.0, 0.1, u_min=-10.0, u_max=10.0)
    o = law.pack_options('pid')
    u, s, t = law.step(p, o, TABLES, 1.0, 0.0, 1e-3, law.init_state(1))
    for r, y, dt, status in ((1.0, 0.5, 0.0, law.ST_HOLD), (1.0, np.nan, 1e-3, law.ST_REJECT),
                             (np.inf, 0.0, 1e-3, law.ST_REJECT), (1.0, 0.0, -1e-3, law.ST_REJECT),
                             (1.0, 0.0, np.nan, law.ST_REJECT)):
        u2, s2, t2 = law.step(p, o, TABLES, r, y, dt, s)
        np.testing.assert_array_equal(s2, s)
        assert u2[0] == u[0] and t2[0, law.T_STATUS] == status


@pytest.mark.parametrize('stepper', [law.step, law.step_numpy])
@pytest.mark.parametrize('mode', ['pid', 'fstpid'])
def test_finite_but_absurd_samples_that_overflow_are_rejected(stepper, mode):
    p = law.pack_params(1.0, 10.0, 1e10, u_min=0.0, u_max=5.0, d_filter_tau=0.0)
    o = law.pack_options(mode)
    u, s, _ = stepper(p, o, TABLES, 10.0, 2.0, 1e-3, law.init_state(1))
    for r, y in ((-1e308, 1e308), (10.0, -1e308), (10.0, 1e300)):
        u2, s2, t2 = stepper(p, o, TABLES, r, y, 1e-3, s)
        np.testing.assert_array_equal(s2, s)
        assert u2[0] == u[0] and t2[0, law.T_STATUS] == law.ST_REJECT


def test_output_always_inside_the_limits():
    rng = np.random.default_rng(3)
    B, n = 64, 200
    p = law.pack_params(rng.uniform(0, 5, B), rng.uniform(0, 50, B), rng.uniform(0, 0.1, B),
                        u_min=0.0, u_max=5.0)
    o = law.pack_options('fstpid', batch=B)
    r = rng.uniform(-200, 200, (B, n))
    y = rng.uniform(-200, 200, (B, n))
    y[rng.random((B, n)) < 0.05] = np.nan
    u, _, _ = law.run_trace(p, o, TABLES, r, y, 1e-3, law.init_state(B))
    assert np.all((u >= 0.0) & (u <= 5.0))


def _set(col, val):
    def change(p, o, s):
        p = p.copy()
        p[:, col] = val
        return p, o, s
    return change


def test_new_ki_does_not_move_the_output():
    p = law.pack_params(0.5, 5.0, 0.01, u_min=-100, u_max=100, i_min=-100, i_max=100)
    o = law.pack_options('pid')
    _, u0, _ = closed_loop(p, o, 1.0, 200, 1e-3)
    _, u1, _ = closed_loop(p, o, 1.0, 200, 1e-3, changes={100: _set(law.P_KI, 50.0)})
    assert u1[100, 0] == u0[100, 0]          # the new Ki only changes future increments
    assert u1[101, 0] != u0[101, 0]


@pytest.mark.parametrize('col,val', [(law.P_KP, 2.0), (law.P_KD, 0.05)])
def test_new_kp_or_kd_is_bumpless(col, val):
    p = law.pack_params(0.5, 5.0, 0.01, u_min=-100, u_max=100, i_min=-100, i_max=100)
    o = law.pack_options('pid')
    _, u, _ = closed_loop(p, o, 1.0, 200, 1e-3, changes={100: _set(col, val)})
    steps = np.abs(np.diff(u[:, 0]))
    assert steps[99] < 1e-12 + steps[95:99].max()


def test_mode_changes_are_bumpless():
    p = law.pack_params(0.5, 5.0, 0.01, u_min=-100, u_max=100, i_min=-100, i_max=100)
    pid, fz, off = (law.pack_options(m) for m in ('pid', 'fstpid', 'off'))

    def to(opts):
        return lambda p_, o_, s_: (p_, opts, s_)
    _, u, t = closed_loop(p, pid, 50.0, 300, 1e-3, changes={100: to(fz), 200: to(pid)})
    d = np.abs(np.diff(u[:, 0]))
    normal = np.median(d[150:190])
    assert d[99] <= 2 * normal + 1e-9 and d[199] <= 2 * normal + 1e-9
    assert t[150, 0, law.T_KP1] != 1.0                    # fuzzy really active
    # Off, then pid re-enabled from the last (tracked) output.
    s = law.track_output(law.init_state(1), 1.25)
    _, u, t = closed_loop(p, pid, 50.0, 20, 1e-3, state=s,
                          changes={0: to(off), 10: to(pid)})
    assert np.all(t[:10, 0, law.T_STATUS] == law.ST_OFF)
    assert u[10, 0] == pytest.approx(1.25, abs=1e-12)


def test_reset_gives_the_rest_state():
    s = law.init_state(3)
    assert s.shape == (3, law.NS)
    assert np.all(s[:, law.S_I] == 0) and np.all(s[:, law.S_U] == 0)


def test_batch_equals_stacked_single_runs():
    rng = np.random.default_rng(7)
    B, n = 6, 300
    p = law.pack_params(rng.uniform(0, 2, B), rng.uniform(0, 20, B), rng.uniform(0, 0.02, B),
                        d_filter_tau=rng.uniform(0, 0.01, B))
    modes = ['pid', 'fstpid', 'off']
    o = np.concatenate([law.pack_options(modes[b % 3], ['measurement', 'error'][b % 2],
                                         list(law.ANTI_WINDUPS)[b % 3]) for b in range(B)])
    r = rng.uniform(0, 60, (B, n))
    y = rng.uniform(0, 60, (B, n))
    u, s, terms = law.run_trace(p, o, TABLES, r, y, 1e-3, law.init_state(B))
    for b in range(B):
        ub, sb, tb = law.run_trace(p[b:b + 1], o[b:b + 1], TABLES, r[b], y[b], 1e-3,
                                   law.init_state(1))
        np.testing.assert_array_equal(ub[0], u[b])
        np.testing.assert_array_equal(tb[0], terms[b])
        np.testing.assert_array_equal(sb[0], s[b])


def test_numpy_baseline_equals_the_kernel():
    rng = np.random.default_rng(11)
    B, n = 9, 100
    p = law.pack_params(rng.uniform(0, 2, B), rng.uniform(0, 20, B), rng.uniform(0, 0.02, B))
    o = np.concatenate([law.pack_options(['pid', 'fstpid', 'off'][b % 3],
                                         anti_windup=list(law.ANTI_WINDUPS)[b % 3])
                        for b in range(B)])
    s1 = s2 = law.init_state(B)
    for _ in range(n):
        r, y = rng.uniform(0, 60, B), rng.uniform(0, 60, B)
        dt = np.where(rng.random(B) < 0.05, 0.0, 1e-3)
        u1, s1, t1 = law.step(p, o, TABLES, r, y, dt, s1)
        u2, s2, t2 = law.step_numpy(p, o, TABLES, r, y, dt, s2)
        np.testing.assert_allclose(u2, u1, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(s2, s1, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(t2, t1, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize('kwargs,match', [
    ({'kp': -1.0}, 'kp'), ({'u_min': 5.0, 'u_max': 1.0}, 'u_min'),
    ({'tracking_tau': -1.0}, 'tracking_tau'), ({'ki': np.nan}, 'finite'),
    ({'ke': 0.0}, 'ke')])
def test_pack_params_refuses_bad_values(kwargs, match):
    args = {'kp': 1.0, 'ki': 1.0, 'kd': 0.0} | kwargs
    with pytest.raises(ValueError, match=match):
        law.pack_params(**args)


def test_pack_options_refuses_unknown_names():
    with pytest.raises(ValueError, match='mode'):
        law.pack_options('bang_bang')


def test_fstpid_with_scales_zero_is_the_pid_sample_by_sample():
    """The FSTOPID family contains the PID: output scales 0 give the PID's output, terms and
    state bit for bit on every sample, whatever Ke, Kde (a varied trace with saturation, a
    dt = 0 hold and both derivative forms); the numpy twin agrees."""
    rng = np.random.default_rng(26)
    B, n = 6, 400
    g = dict(kp=rng.uniform(0, 2, B), ki=rng.uniform(0, 20, B), kd=rng.uniform(0, 0.02, B),
             d_filter_tau=rng.uniform(0, 0.01, B))
    pid = law.pack_params(**g)
    fz = law.pack_params(**g, ke=rng.uniform(1e-3, 1.0, B), kde=rng.uniform(1e-5, 1e-2, B),
                         kp1_scale=0.0, ki1_scale=0.0, kd1_scale=0.0)
    forms = [('measurement', 'back_calculation'), ('error', 'conditional_integration'),
             ('measurement', 'none')]
    o_pid = np.concatenate([law.pack_options('pid', *forms[b % 3]) for b in range(B)])
    o_fz = np.concatenate([law.pack_options('fstpid', *forms[b % 3]) for b in range(B)])
    r = np.repeat(rng.uniform(0, 80, (B, 8)), n // 8, axis=1)
    y = rng.uniform(0, 80, (B, n))
    dt = np.where(rng.random(n) < 0.02, 0.0, 1e-3)
    s_pid, s_fz = law.init_state(B), law.init_state(B)
    s_np = law.init_state(B)
    for k in range(n):
        u1, s_pid, t1 = law.step(pid, o_pid, TABLES, r[:, k], y[:, k], dt[k], s_pid)
        u2, s_fz, t2 = law.step(fz, o_fz, TABLES, r[:, k], y[:, k], dt[k], s_fz)
        u3, s_np, _ = law.step_numpy(fz, o_fz, TABLES, r[:, k], y[:, k], dt[k], s_np)
        np.testing.assert_array_equal(u2, u1)
        np.testing.assert_array_equal(t2, t1)     # every term, the multipliers (1) included
        np.testing.assert_allclose(u3, u1, rtol=1e-12, atol=1e-12)
    # the state differs only in the mode it records
    keep = [i for i in range(s_pid.shape[1]) if i != law.S_MODE]
    np.testing.assert_array_equal(s_fz[:, keep], s_pid[:, keep])
    # and the scales matter: away from 0 the same trace gives another output
    fz1 = law.pack_params(**g, kp1_scale=0.5, ki1_scale=0.5, kd1_scale=0.5)
    u_pid = law.run_trace(pid, o_pid, TABLES, r, y, 1e-3, law.init_state(B))[0]
    u_fz1 = law.run_trace(fz1, o_fz, TABLES, r, y, 1e-3, law.init_state(B))[0]
    assert np.max(np.abs(u_fz1 - u_pid)) > 1e-3


@pytest.mark.parametrize('bad', [-1e-9, 1.0 + 1e-9, np.nan])
def test_output_scales_outside_zero_one_are_refused(bad):
    with pytest.raises(ValueError, match='kp1_scale'):
        law.pack_params(1.0, 1.0, 0.0, kp1_scale=bad)
