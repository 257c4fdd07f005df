"""The law's two corrected defects and its servo features: setpoint weights, integration
dead-band, tracking time constant from the gains, open integral limits, reset keeping I."""

from __future__ import annotations

import numpy as np
import pytest
from pmsm_controller.rules import load_rules

from pmsm_controller import law

TABLES = load_rules()


def steps(p, o, r, y, dt=1e-3, state=None):
    """Constant ``r``, ``y`` arrays through the law: ``(u, state, terms)`` of the trace."""
    r = np.asarray(r, dtype=float)
    y = np.broadcast_to(np.asarray(y, dtype=float), r.shape)
    s = law.init_state(1) if state is None else state
    u, s, t = law.run_trace(p, o, TABLES, r[None], y[None], dt, s)
    return u[0], s, t[0]


def plant_loop(p, o, r, n, dt=1e-3, T=0.05, K=2.0, state=None, changes=None):
    """The law on a first-order ZOH plant y' = (K u - y) / T; returns y, u, terms."""
    a = np.exp(-dt / T)
    b = K * (1.0 - a)
    s = law.init_state(1) if state is None else state
    y = 0.0
    ys, us, ts = np.zeros(n), np.zeros(n), np.zeros((n, law.NT))
    r = np.broadcast_to(np.asarray(r, dtype=float), (n,))
    for k in range(n):
        if changes and k in changes:
            p = changes[k]
        u, s, t = law.step(p, o, TABLES, r[k], y, dt, s)
        ys[k], us[k], ts[k] = y, u[0], t[0]
        y = a * y + b * u[0]
    return ys, us, ts


# ------------------------------------------------------------------------ defect 1: Ki = 0


@pytest.mark.parametrize('aw', list(law.ANTI_WINDUPS))
def test_zero_ki_after_saturation_gives_the_p_law(aw):
    # kp 0.05, ki 0, 0..5 V: 100 samples at e = 200 rad/s (saturated), then e = 40 -> 2 V
    p = law.pack_params(0.05, 0.0, 0.0, u_min=0.0, u_max=5.0)
    o = law.pack_options('pid', anti_windup=aw)
    r = np.r_[np.full(100, 200.0), np.full(1000, 40.0)]
    u, s, t = steps(p, o, r, 0.0)
    assert u[:100].tolist() == [5.0] * 100
    assert u[-1] == pytest.approx(2.0, abs=1e-12)
    assert np.all(t[:, law.T_I] == 0.0) and s[0, law.S_I] == 0.0


def test_zero_ki_new_kp_takes_effect():
    # a P-only loop at e = 40 gives 2 V; kp 0.05 -> 0.10: 4 V (no integral to carry it)
    p1 = law.pack_params(0.05, 0.0, 0.0)
    p2 = law.pack_params(0.10, 0.0, 0.0)
    o = law.pack_options('pid')
    u, s, _ = steps(p1, o, np.full(100, 40.0), 0.0)
    assert u[-1] == pytest.approx(2.0)
    u, s, t = steps(p2, o, np.full(5000, 40.0), 0.0, state=s)
    assert u[0] == pytest.approx(4.0) and u[-1] == pytest.approx(4.0)
    assert s[0, law.S_I] == 0.0


@pytest.mark.parametrize('mode', ['pid', 'fstpid'])
def test_zero_ki_mode_change_moves_to_p_plus_d(mode):
    p = law.pack_params(0.05, 0.0, 0.0)
    s = law.track_output(law.init_state(1), 3.0)
    u, s, _ = steps(p, law.pack_options('off'), np.full(3, 40.0), 0.0, state=s)
    assert u.tolist() == [3.0] * 3
    u, s, t = steps(p, law.pack_options(mode), np.full(3, 40.0), 0.0, state=s)
    assert u[0] == pytest.approx(t[0, law.T_P]) and s[0, law.S_I] == 0.0


def test_ki_set_to_zero_holds_the_integral_term():
    # a new Ki changes only future increments; with Ki = 0 there are none
    p = law.pack_params(0.05, 5.0, 0.0)
    o = law.pack_options('pid')
    _, s, _ = steps(p, o, np.full(50, 20.0), 0.0)
    held = s[0, law.S_I]
    assert held > 0.0
    _, s, t = steps(law.pack_params(0.05, 0.0, 0.0), o, np.full(50, 20.0), 0.0, state=s)
    assert np.all(t[:, law.T_I] == held) and s[0, law.S_I] == held


# ------------------------------------------------------------ defect 2: bumpless fresh start


@pytest.mark.parametrize('mode', ['pid', 'fstpid'])
def test_track_output_on_a_fresh_state_starts_from_that_output(mode):
    p = law.pack_params(0.05, 5.0, 0.01, u_min=0.0, u_max=5.0)
    s = law.track_output(law.init_state(1), 1.25)
    u, s2, t = law.step(p, law.pack_options(mode), TABLES, 10.0, 0.0, 1e-3, s)
    assert u[0] == pytest.approx(1.25, abs=1e-12)
    assert t[0, law.T_STATUS] == law.ST_OK


def test_track_output_in_place_and_batched():
    s = law.init_state(3)
    out = law.track_output(s, np.array([0.5, 1.0, 1.5]), out=s)
    assert out is s and s[:, law.S_U].tolist() == [0.5, 1.0, 1.5]
    c = law.track_output(s, 2.0)
    assert c is not s and np.all(c[:, law.S_U] == 2.0) and s[0, law.S_U] == 0.5


# ------------------------------------------------------------------- setpoint weights b, c


def test_setpoint_weight_one_is_the_error_bit_for_bit():
    rng = np.random.default_rng(5)
    r, y = rng.uniform(0, 60, 300), rng.uniform(0, 60, 300)
    for mode in ('pid', 'fstpid'):
        o = law.pack_options(mode)
        a = steps(law.pack_params(0.3, 5.0, 1e-3), o, r, y)
        b = steps(law.pack_params(0.3, 5.0, 1e-3, setpoint_weight=1.0), o, r, y)
        for x, z in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, z)


def test_proportional_on_measurement_has_no_proportional_kick():
    r = np.r_[np.zeros(10), np.full(10, 30.0)]
    o = law.pack_options('pid', anti_windup='none')
    p = law.pack_params(0.1, 0.0, 0.0, u_min=-10.0, u_max=10.0, setpoint_weight=0.0)
    u, _, t = steps(p, o, r, 2.0)
    assert np.all(t[:, law.T_P] == -0.2) and np.all(u == -0.2)
    p = law.pack_params(0.1, 0.0, 0.0, u_min=-10.0, u_max=10.0, setpoint_weight=0.5)
    _, _, t = steps(p, o, r, 2.0)
    np.testing.assert_allclose(t[10:, law.T_P], 0.1 * (0.5 * 30.0 - 2.0))


def test_setpoint_weight_reduces_the_overshoot_of_a_reference_step():
    # PI on y' = (2u - y)/T, the same gains: b = 1 overshoots (the zero of the PI), b = 0.3
    # does not; the same end (the integral acts on the error either way)
    o = law.pack_options('pid', anti_windup='none')
    over, end = {}, {}
    for b in (1.0, 0.3):
        p = law.pack_params(2.0, 50.0, 0.0, u_min=-100.0, u_max=100.0, i_min=-100.0,
                            i_max=100.0, setpoint_weight=b)
        y, _, _ = plant_loop(p, o, 1.0, 3000)
        over[b], end[b] = y.max() - 1.0, y[-1]
    assert over[1.0] > 0.01 and over[0.3] < 1e-9
    assert end[0.3] == pytest.approx(1.0, abs=1e-3) and end[1.0] == pytest.approx(1.0, abs=1e-3)


@pytest.mark.parametrize('impl', ['kernel', 'numpy'])
def test_a_setpoint_weight_below_one_holds_a_reference_the_clamp_about_zero_could_not(impl):
    """PI, b = 0.1, on y' = (2u - y)/T to r = 100: at y = r the output is 50 V, and the P term
    leaves Kp (1 - b) r = 45 V of it to the integral, so I must hold 95 V, beyond the clamp of
    +-60 V: the clamp is centred on that share and the loop reaches r (with the clamp about
    0 the speed stalled at 65 % of r). With b = 1 the same clamp is the one given."""
    o = law.pack_options('pid', anti_windup='back_calculation')
    p = law.pack_params(0.5, 20.0, 0.0, u_min=-100.0, u_max=100.0, i_min=-60.0, i_max=60.0,
                        setpoint_weight=0.1)
    a, bz, n = np.exp(-1e-3 / 0.05), 2.0 * (1.0 - np.exp(-1e-3 / 0.05)), 3000
    s, y, ys, terms = law.init_state(1), 0.0, np.zeros(n), np.zeros((n, law.NT))
    stepper = law.step if impl == 'kernel' else law.step_numpy
    for k in range(n):
        u, s, t = stepper(p, o, TABLES, 100.0, y, 1e-3, s)
        ys[k], terms[k] = y, t[0]
        y = a * y + bz * u[0]
    assert ys[-1] == pytest.approx(100.0, abs=1e-6)
    assert terms[-1, law.T_I] == pytest.approx(95.0, abs=1e-4)       # 50 V + 45 V
    assert terms[:, law.T_I].max() <= 60.0 + 0.5 * 0.9 * 100.0 + 1e-9
    # b = 1: the clamp as given (the integral never above 60 V)
    p1 = law.pack_params(0.5, 20.0, 0.0, u_min=-100.0, u_max=100.0, i_min=-60.0, i_max=60.0)
    _, _, t1 = plant_loop(p1, o, 100.0, 500)
    assert t1[:, law.T_I].max() <= 60.0


def test_derivative_weight_zero_and_one_are_measurement_and_error():
    rng = np.random.default_rng(9)
    r, y = rng.uniform(0, 60, 200), rng.uniform(0, 60, 200)
    err = steps(law.pack_params(0.2, 3.0, 1e-3), law.pack_options('pid', 'error'), r, y)
    one = steps(law.pack_params(0.2, 3.0, 1e-3, d_setpoint_weight=1.0),
                law.pack_options('pid', 'measurement'), r, y)
    meas = steps(law.pack_params(0.2, 3.0, 1e-3), law.pack_options('pid', 'measurement'), r, y)
    zero = steps(law.pack_params(0.2, 3.0, 1e-3, d_setpoint_weight=0.0),
                 law.pack_options('pid', 'measurement'), r, y)
    np.testing.assert_array_equal(one[0], err[0])
    np.testing.assert_array_equal(one[2], err[2])
    np.testing.assert_array_equal(zero[0], meas[0])


def test_derivative_weight_scales_the_kick():
    r = np.r_[np.zeros(5), np.full(5, 10.0)]
    kick = {}
    for c in (0.0, 0.5, 1.0):
        p = law.pack_params(0.0, 0.0, 1.0, u_min=-1e3, u_max=1e3, d_filter_tau=0.0,
                            d_setpoint_weight=c)
        _, _, t = steps(p, law.pack_options('pid', 'measurement', 'none'), r, 0.0)
        kick[c] = t[5, law.T_D]
    assert kick[0.0] == 0.0 and kick[1.0] == pytest.approx(1e4)
    assert kick[0.5] == pytest.approx(0.5 * kick[1.0])


def test_changing_the_derivative_form_gives_no_kick():
    p = law.pack_params(0.0, 0.0, 1.0, u_min=-1e3, u_max=1e3, d_filter_tau=0.0)
    _, s, _ = steps(p, law.pack_options('pid', 'measurement', 'none'), np.full(5, 10.0), 0.0)
    _, _, t = steps(p, law.pack_options('pid', 'error', 'none'), np.full(3, 10.0), 0.0,
                    state=s)
    assert np.all(t[:, law.T_D] == 0.0)


def test_a_new_setpoint_weight_is_bumpless():
    o = law.pack_options('pid')
    p = law.pack_params(0.5, 5.0, 0.0, u_min=-100, u_max=100, i_min=-100, i_max=100)
    q = law.pack_params(0.5, 5.0, 0.0, u_min=-100, u_max=100, i_min=-100, i_max=100,
                        setpoint_weight=0.2)
    _, u, _ = plant_loop(p, o, 1.0, 200, changes={100: q})
    steps_ = np.abs(np.diff(u))
    assert steps_[99] < 1e-12 + steps_[95:99].max()


# ------------------------------------------------------------------ integration dead-band


def test_integration_dead_band():
    p = law.pack_params(0.0, 10.0, 0.0, u_min=-100.0, u_max=100.0, i_deadband=2.0)
    o = law.pack_options('pid', anti_windup='none')
    r = np.r_[np.full(10, 1.5), np.full(10, -2.0), np.full(10, 3.0)]
    u, s, t = steps(p, o, r, 0.0)
    assert np.all(t[:21, law.T_I] == 0.0)                  # |e| <= 2: nothing integrates
    np.testing.assert_allclose(s[0, law.S_I], 10.0 * 3.0 * 1e-3 * 10)


def test_dead_band_keeps_a_quantized_speed_from_walking_the_integral():
    # 12-bit ADC on +-10 V, 10 pi rad/s per V: one LSB is 0.153 rad/s; at the set point the
    # measured speed toggles between two codes
    lsb = 20.0 / 4096 * 10.0 * np.pi
    y = np.where(np.arange(2000) % 3 == 0, lsb, 0.0)
    o = law.pack_options('pid', anti_windup='none')
    drift = {}
    for db in (0.0, 1.5 * lsb):
        p = law.pack_params(0.05, 5.0, 0.0, u_min=-5.0, u_max=5.0, i_deadband=db)
        _, s, _ = steps(p, o, np.zeros(2000), y)
        drift[db] = abs(s[0, law.S_I])
    assert drift[0.0] > 1e-3 and drift[1.5 * lsb] == 0.0


# ------------------------------------------------------------- tracking time constant


def test_tracking_tau_zero_is_derived_from_the_gains():
    p = law.pack_params([0.5, 0.5, 0.5, 0.0], [2.0, 2.0, 0.0, 2.0], [8e-3, 0.0, 1e-3, 0.0],
                        tracking_tau=0.0)
    np.testing.assert_allclose(p[:, law.P_TT], [np.sqrt(8e-3 / 2.0), 0.25, np.inf, 0.0])
    assert law.pack_params(0.5, 2.0, 0.0, tracking_tau=0.01)[0, law.P_TT] == 0.01


def test_derived_tracking_tau_equals_the_same_explicit_value():
    o = law.pack_options('pid', anti_windup='back_calculation')
    r = np.r_[np.full(300, 200.0), np.full(300, 20.0)]
    a = plant_loop(law.pack_params(0.05, 2.0, 0.0, tracking_tau=0.0), o, r, 600)
    b = plant_loop(law.pack_params(0.05, 2.0, 0.0, tracking_tau=0.025), o, r, 600)
    np.testing.assert_array_equal(a[1], b[1])


def test_zero_gains_with_a_derived_tracking_tau_are_safe():
    # Kp = Kd = 0, Ki > 0: Tt = 0, the correction gain saturates at 1 (full tracking)
    p = law.pack_params(0.0, 50.0, 0.0, u_min=0.0, u_max=5.0, tracking_tau=0.0)
    o = law.pack_options('pid', anti_windup='back_calculation')
    u, s, _ = steps(p, o, np.full(500, 200.0), 0.0)
    assert np.all(np.isfinite(u)) and u[-1] == 5.0 and s[0, law.S_I] <= 5.0 + 200 * 50e-3


# ---------------------------------------------------------------- integral limits


def test_absent_and_one_sided_integral_limits():
    o = law.pack_options('pid', anti_windup='none')
    r = np.r_[np.full(500, 100.0), np.full(1000, -100.0)]
    for lo, hi, top, bottom in ((-np.inf, np.inf, 50.0, -50.0), (-np.inf, 2.0, 2.0, -98.0),
                                (-1.0, np.inf, 50.0, -1.0), (None, None, 5.0, -5.0)):
        p = law.pack_params(0.0, 1.0, 0.0, u_min=0.0, u_max=5.0, i_min=lo, i_max=hi)
        _, _, t = steps(p, o, r, 0.0)
        i = t[:, law.T_I]
        assert i.max() == pytest.approx(top, abs=0.2) and i.min() == pytest.approx(bottom,
                                                                                   abs=0.2)


@pytest.mark.parametrize('lo,hi', [(np.inf, np.inf), (-np.inf, -np.inf), (np.nan, 1.0),
                                   (2.0, 1.0)])
def test_integral_limits_that_exclude_every_value_are_refused(lo, hi):
    with pytest.raises(ValueError, match='i_m'):
        law.pack_params(1.0, 1.0, 0.0, i_min=lo, i_max=hi)


# ------------------------------------------------------------------ reset keeping I


def test_reset_keeping_the_integral():
    p = law.pack_params(0.1, 5.0, 0.01, u_min=-10.0, u_max=10.0)
    o = law.pack_options('pid')
    _, s, _ = steps(p, o, np.full(100, 10.0), 2.0)
    kept = s[0, law.S_I]
    for keep, want_i in ((True, kept), (False, 0.0)):
        r = law.reset_state(s, keep_integral=keep)
        assert r[0, law.S_I] == want_i and r[0, law.S_U] == 0.0 and r[0, law.S_INIT] == 0.0
        u, _, t = law.step(p, o, TABLES, 10.0, 2.0, 1e-3, r)
        assert u[0] == pytest.approx(0.1 * 8.0 + want_i) and t[0, law.T_D] == 0.0
    assert s[0, law.S_I] == kept                          # a copy by default


# ----------------------------------------------------------------- numpy twin


def test_numpy_twin_with_every_new_setting():
    rng = np.random.default_rng(21)
    B, n = 12, 120
    p = law.pack_params(rng.uniform(0, 2, B), np.where(np.arange(B) % 4 == 0, 0.0,
                                                       rng.uniform(0, 20, B)),
                        rng.uniform(0, 0.02, B), tracking_tau=np.where(np.arange(B) % 3 == 0,
                                                                       0.0, 0.02),
                        setpoint_weight=rng.uniform(0, 1, B),
                        d_setpoint_weight=rng.uniform(0, 1, B),
                        i_deadband=rng.uniform(0, 5, B),
                        i_min=np.where(np.arange(B) % 2 == 0, -np.inf, -3.0),
                        i_max=np.where(np.arange(B) % 5 == 0, np.inf, 4.0))
    o = np.concatenate([law.pack_options(['pid', 'fstpid', 'off'][b % 3],
                                         ['measurement', 'error'][(b // 3) % 2],
                                         list(law.ANTI_WINDUPS)[b % 3]) for b in range(B)])
    s1 = s2 = law.track_output(law.init_state(B), rng.uniform(0, 5, B))
    for k in range(n):
        if k == 60:
            o = o.copy()
            o[:, law.O_MODE] = (o[:, law.O_MODE] + 1) % 3
        r, y = rng.uniform(0, 60, B), rng.uniform(0, 60, B)
        dt = np.where(rng.random(B) < 0.05, 0.0, 1e-3)
        u1, s1, t1 = law.step(p, o, TABLES, r, y, dt, s1)
        u2, s2, t2 = law.step_numpy(p, o, TABLES, r, y, dt, s2)
        np.testing.assert_allclose(u2, u1, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(s2, s1, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(t2, t1, rtol=1e-12, atol=1e-12)
