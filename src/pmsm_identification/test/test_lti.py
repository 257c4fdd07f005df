"""Realizations and ZOH discretization of pmsm_identification.lti, low and high order."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from pmsm_identification import lti, synthetic

TS = 1e-3

# A 10th-order speed loop: Table 1's pair, a PI zero, current-loop and filter lags (rad/s).
POLES = np.array([-48.9 + 138.5j, -48.9 - 138.5j, -587.6, -962.1, -1000.0, -1885.3, -2000.0,
                  -5345.6 + 5349.0j, -5345.6 - 5349.0j, -8034.6])
ZEROS = np.array([-2000.0 * (1 + 1e-9), -587.6 * (1 + 1e-9), -301.2])
GAIN = 1.8e24


def _tf(zeros, poles, gain):
    return gain * np.real(np.poly(zeros)), np.real(np.poly(poles))


def _discrete_response(m: lti.DiscreteModel, theta) -> np.ndarray:
    z = np.exp(1j * np.asarray(theta))
    return np.array([m.cd @ np.linalg.solve(zz * np.eye(m.nx) - m.ad, m.bd) + m.dd
                     for zz in z])


def _alias_zoh(zpk: lti.Zpk, ts: float, w, delay: float = 0.0, k: int = 4000):
    """ZOH-sampled response from the continuous one alone (no realization): ``sum_k
    G(j w_k) e^{-j w_k delay} (1 - e^{-j w_k ts}) / (j w_k ts)``, ``w_k = w + 2 pi k / ts``."""
    kk = np.arange(-k, k + 1)
    out = []
    for wi in np.atleast_1d(w):
        s = 1j * (wi + 2.0 * np.pi * kk / ts)
        out.append(np.sum(zpk.response(s) * np.exp(-s * delay) * (1.0 - np.exp(-s * ts))
                          / (s * ts)))
    return np.array(out)


def test_polynomials_of_the_high_order_model_reach_1e30():
    num, den = _tf(ZEROS, POLES, GAIN)
    assert den.max() > 1e30 and num.max() > 1e30


def test_low_order_is_the_canonical_form_bit_for_bit():
    num, den = synthetic.table1_tf()
    m = lti.discretize(num, den, TS)
    a, b, c, d = scipy.signal.tf2ss(np.trim_zeros(lti.validate_tf(num, den)[0], 'f'), den)
    n = a.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n] = a * TS
    aug[:n, n] = b[:, 0] * TS
    e = scipy.linalg.expm(aug)
    np.testing.assert_array_equal(m.ad, e[:n, :n])
    np.testing.assert_array_equal(m.bd, e[:n, n])
    np.testing.assert_array_equal(m.cd, c[0])
    np.testing.assert_array_equal(lti.tf_to_ss(num, den)[0], a)
    np.testing.assert_array_equal(m.continuous.a, a)


def test_tf_to_zpk_recovers_the_roots_of_a_tenth_order_polynomial():
    zpk = lti.tf_to_zpk(*_tf(ZEROS, POLES, GAIN))
    np.testing.assert_allclose(np.sort_complex(zpk.poles), np.sort_complex(POLES), rtol=1e-7)
    np.testing.assert_allclose(np.sort_complex(zpk.zeros), np.sort_complex(ZEROS), rtol=1e-7)
    assert zpk.gain == pytest.approx(GAIN, rel=1e-12)


@pytest.mark.parametrize('zeros, poles', [
    (ZEROS, POLES),
    ([], [-3.0, -3.0, -3.0]),                                    # repeated real pole
    ([-5 + 40j, -5 - 40j], [-1.0, -20.0, -300.0]),               # complex zeros, real poles
    ([-2.0, -7 + 1j, -7 - 1j], [-1 + 3j, -1 - 3j, -50.0]),       # biproper
    ([-10.0], [0.0, -100.0, -1 + 1e4j, -1 - 1e4j]),              # integrator, light damping
])
def test_cascade_realizes_the_zpk(zeros, poles):
    zpk = lti.Zpk(zeros, poles, 2.5)
    ss = lti.zpk_to_ss(zpk)
    assert ss.nx == len(poles)
    w = np.logspace(-1, 5, 400)
    np.testing.assert_allclose(ss.response(1j * w), zpk.response(1j * w), rtol=1e-10)
    back = lti.ss_to_zpk(ss)
    np.testing.assert_allclose(np.sort_complex(back.poles), np.sort_complex(zpk.poles),
                               rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(np.sort_complex(back.zeros), np.sort_complex(zpk.zeros),
                               rtol=1e-6)
    assert back.gain == pytest.approx(2.5, rel=1e-9)


def test_high_order_discretization_matches_the_alias_sum():
    """The 10th-order polynomials through discretize: their ZOH response equals the one the
    continuous zpk gives by the alias sum (1e-9), and Ad has the poles e^{p Ts}. The
    controllable canonical form of the same polynomials is off by more than 1 %."""
    num, den = _tf(ZEROS, POLES, GAIN)
    m = lti.discretize(num, den, TS)
    assert m.nx == 10
    zpk = lti.Zpk(ZEROS, POLES, GAIN)
    w = np.logspace(0, np.log10(0.99 * np.pi / TS), 40)
    ref = _alias_zoh(zpk, TS, w)
    np.testing.assert_allclose(_discrete_response(m, w * TS), ref, rtol=1e-9)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(m.ad)),
                               np.sort_complex(np.exp(POLES * TS)), rtol=1e-9, atol=1e-15)
    a, b, c, _ = scipy.signal.tf2ss(num, den)
    ad, bd = lti._zoh(a, b[:, 0], TS)
    canon = lti.DiscreteModel(ad, bd, c[0], 0.0, TS, num, den)
    assert np.max(np.abs(_discrete_response(canon, w * TS) / ref - 1.0)) > 0.01


def test_zpk_and_state_space_discretize_alike():
    zpk = lti.Zpk(ZEROS, POLES, GAIN)
    a = lti.discretize_model(zpk, TS)
    b = lti.discretize_model(lti.zpk_to_ss(zpk), TS)
    theta = np.linspace(0.01, 3.1, 30)
    np.testing.assert_allclose(_discrete_response(a, theta), _discrete_response(b, theta),
                               rtol=1e-12)
    # scipy's own ZOH of the balanced realization
    ss = lti.zpk_to_ss(zpk)
    ad, bd, _, _, _ = scipy.signal.cont2discrete((ss.a, ss.b[:, None], ss.c[None, :],
                                                  [[ss.d]]), TS, method='zoh')
    np.testing.assert_allclose(b.ad, ad, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(b.bd, bd[:, 0], rtol=1e-12, atol=1e-14 * np.abs(bd).max())


@pytest.mark.parametrize('frac', [0.3e-3, 0.77e-3])
def test_delay_split_matches_the_delayed_alias_sum(frac):
    """``Ad x + Bd u_new + B1 (u_old - u_new)`` with the command switching at ``frac``:
    ``C (zI - Ad)^-1 (Bd - B1 + B1 / z)`` is the ZOH response of ``G(s) e^{-s frac}``."""
    zpk = lti.Zpk(ZEROS, POLES, GAIN)
    m = lti.discretize_model(zpk, TS)
    b1 = lti.delay_split(zpk, TS, frac)
    w = np.logspace(0, np.log10(0.99 * np.pi / TS), 25)
    z = np.exp(1j * w * TS)
    got = np.array([m.cd @ np.linalg.solve(zz * np.eye(m.nx) - m.ad, m.bd - b1 + b1 / zz)
                    for zz in z])
    np.testing.assert_allclose(got, _alias_zoh(zpk, TS, w, delay=frac), rtol=1e-8)
    with pytest.raises(ValueError, match='frac'):
        lti.delay_split(zpk, TS, TS)


def test_series_and_feedback_are_the_block_algebra():
    g = lti.as_state_space(([2.0, 3.0], [1.0, 4.0, 9.0]))
    h = lti.as_state_space(([1.0, 1.0], [1.0, 5.0]))          # biproper: D = 1
    s = 1j * np.logspace(-1, 3, 50)
    gv, hv = g.response(s), h.response(s)
    np.testing.assert_allclose(lti.series(g, h).response(s), gv * hv, rtol=1e-12)
    np.testing.assert_allclose(lti.feedback(g, h).response(s), gv / (1 + gv * hv),
                               rtol=1e-12)
    np.testing.assert_allclose(lti.feedback(h).response(s), hv / (1 + hv), rtol=1e-12)
    np.testing.assert_allclose(lti.feedback(g, h, sign=1.0).response(s), gv / (1 - gv * hv),
                               rtol=1e-10)
    unit = lti.StateSpace(np.zeros((0, 0)), [], [], 1.0)
    with pytest.raises(ValueError, match='algebraic'):
        lti.feedback(unit, unit, sign=1.0)


def test_as_state_space_takes_every_form():
    num, den = [3.0], [1.0, 2.0, 5.0]
    ref = lti.as_state_space(num, den)
    s = 1j * np.array([0.1, 1.0, 10.0])
    zpk = lti.tf_to_zpk(num, den)
    for form in ((num, den), zpk, (zpk.zeros, zpk.poles, zpk.gain),
                 (ref.a, ref.b, ref.c, ref.d), ref):
        np.testing.assert_allclose(lti.as_state_space(form).response(s), ref.response(s),
                                   rtol=1e-12)
    np.testing.assert_allclose(lti.freqresp(zpk, [1.0]), ref.response(np.array([1j])),
                               rtol=1e-12)
    assert ref.dc_gain() == pytest.approx(0.6)
    with pytest.raises(TypeError, match='StateSpace'):
        lti.as_state_space('3/(s+1)')


@pytest.mark.parametrize('zeros, poles, why', [
    ([1 + 1j], [-1.0, -2.0], 'conjugate'),
    ([-1.0, -2.0, -3.0], [-1.0, -2.0], 'improper'),
    ([], [np.nan], 'finite'),
])
def test_bad_zpk(zeros, poles, why):
    with pytest.raises(ValueError, match=why):
        lti.Zpk(zeros, poles, 1.0)


def test_state_space_checks_shapes():
    with pytest.raises(ValueError, match='A \\(n, n\\)'):
        lti.StateSpace(np.eye(2), [1.0], [1.0, 0.0])
    with pytest.raises(ValueError, match='finite'):
        lti.StateSpace([[np.inf]], [1.0], [1.0])


def test_high_order_simulation_is_the_continuous_step():
    """Step of the discretized 10th-order model against scipy's continuous step of its
    balanced realization, sampled (1e-9 of the final value)."""
    zpk = lti.Zpk(ZEROS, POLES, GAIN)
    num, den = zpk.to_tf()
    m = lti.discretize(num, den, TS)
    y, _ = lti.simulate(m, np.ones(300))
    ss = lti.zpk_to_ss(zpk)
    t = np.arange(300) * TS
    _, yc = scipy.signal.step((ss.a, ss.b[:, None], ss.c[None, :], [[ss.d]]), T=t)
    np.testing.assert_allclose(y, yc, rtol=0, atol=1e-9 * abs(ss.dc_gain()))
    assert y[-1] == pytest.approx(ss.dc_gain(), rel=1e-6)


def test_the_canonical_realization_is_scipys_bit_for_bit():
    """tf_realization's controller canonical form is scipy.signal.tf2ss's, the same bits
    (the plants' state coordinates, and so every recorded lockstep run, depend on them), for
    every order it is used for, with tiny leading numerator coefficients too."""
    import warnings

    import scipy.signal
    from pmsm_identification.realization import CANONICAL_MAX_ORDER, tf_realization

    rng = np.random.default_rng(7)
    cases = [([21440.0], [1.0, 92.0, 22044.0]), ([0.0, 0.0, 21440.0], [1.0, 92.0, 22044.0]),
             ([3e-15, 2.0, 1.0], [2.0, 3.0, 1.0]), ([1.0, 3.0, 3.0], [1.0, 2.0, 1.0])]
    for order in range(1, CANONICAL_MAX_ORDER + 1):
        for _ in range(25):
            den = np.concatenate([[rng.uniform(0.1, 10.0)],
                                  rng.uniform(-1e4, 1e5, order)])
            cases.append((rng.normal(0.0, 1e4, rng.integers(1, order + 2)), den))
    for num, den in cases:
        ss = tf_realization(num, den)
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', scipy.signal.BadCoefficients)
            vn = np.trim_zeros(np.asarray(num, dtype=float), 'f')
            dn = np.asarray(den, dtype=float)
            vn = np.concatenate([np.zeros(dn.size - vn.size), vn]) / dn[0]
            a, b, c, d = scipy.signal.tf2ss(np.trim_zeros(vn, 'f'), dn / dn[0])
        assert np.array_equal(ss.a, a) and np.array_equal(ss.b, b[:, 0])
        assert np.array_equal(ss.c, c[0]) and ss.d == d[0, 0], (num, den)
