"""Measured frequency response (H1 with coherence), trusted band, error bound, implied delay,
fractional input delays, and the structure choice that weighs the measurement."""

import math

import numpy as np
import pytest
import scipy.signal

from pmsm_identification import excitation as ex
from pmsm_identification import frequency, nls, synthetic, validation

TS = 1e-3
SPV = 10 * math.pi
NUM = [21440.0 * SPV]
DEN = [1.0, 92.0, 22044.0]


def _chirp(ts=TS, duration=3.0, amplitude=0.5, tail=0.3, f1=None):
    spec = ex.ChirpSpec.for_rate(1.0 / ts, duration=duration, amplitude=amplitude,
                                 **({'f1': f1} if f1 else {}))
    u = ex.chirp(spec, ts)
    return spec, np.concatenate([u, np.full(int(round(tail / ts)), u[0])])


def _lsim_delayed(num, den, ts, u, delay_s, sub=50):
    """Independent reference: the continuous plant driven by the held command that reaches
    it ``delay_s`` late, integrated by scipy.signal.lsim on a fine grid, sampled at k ts."""
    n = u.size
    t = np.arange(n * sub) * (ts / sub)
    k = np.floor((t - delay_s) / ts + 1e-9).astype(int)
    uf = np.where(k >= 0, u[np.clip(k, 0, n - 1)], u[0])
    x0 = None
    sys = scipy.signal.StateSpace(*scipy.signal.tf2ss(num, den))
    xs = np.linalg.solve(-sys.A, sys.B[:, 0]) * u[0]       # at rest under u[0]
    x0 = xs
    _, y, _ = scipy.signal.lsim(sys, uf, t, X0=x0)
    return y[::sub]


@pytest.mark.parametrize('delay', [0.0, 0.3, 1.0, 1.7, 2.5])
def test_fractional_delay_simulation_matches_the_continuous_plant(delay):
    u = ex.chirp(ex.ChirpSpec(duration=0.4, f1=60.0), TS)
    y = nls.simulate_tf(NUM, DEN, TS, u, delay)
    ref = _lsim_delayed(NUM, DEN, TS, u, delay * TS)
    np.testing.assert_allclose(y, ref, rtol=0, atol=2e-3 * np.ptp(ref))


def test_fractional_delay_response_is_continuous_in_the_delay():
    w = np.geomspace(1.0, 2000.0, 50)
    for d in (0.0, 1.0, 2.0):
        lo = nls.frequency_response(NUM, DEN, TS, w, d - 1e-7 if d else 0.0)
        hi = nls.frequency_response(NUM, DEN, TS, w, d + 1e-7)
        np.testing.assert_allclose(lo, hi, rtol=1e-5)
    # a whole delay is the z^-m shift, bit for bit the same arithmetic as before
    h0 = nls.frequency_response(NUM, DEN, TS, w, 0.0)
    h2 = nls.frequency_response(NUM, DEN, TS, w, 2.0)
    np.testing.assert_allclose(h2, h0 * np.exp(-2j * w * TS), rtol=1e-12)


def test_h1_estimate_recovers_the_sampled_response_with_high_coherence():
    spec, u = _chirp()
    y = nls.simulate_tf(NUM, DEN, TS, u, 1.4)
    frf = frequency.estimate_frf(u, y, TS, (spec.f0, spec.f1))
    truth = nls.frequency_response(NUM, DEN, TS, frf.w, 1.4)
    err = np.abs(frf.h / truth - 1.0)
    # the bias of averaging over +-8 % of the frequency where the response turns (a few %
    # at the top, where the delay turns its phase fastest)
    assert np.median(err) < 3e-3 and err.max() < 0.05, err.max()
    assert frf.coherence.min() > 0.98
    assert frf.w[0] >= 2 * math.pi * spec.f0 * 0.999 and frf.w[-1] <= 2 * math.pi * spec.f1


def test_h1_standard_error_covers_the_noise():
    spec, u = _chirp()
    y = synthetic.measure(NUM, DEN, u, TS, noise_v=0.05, rng=np.random.default_rng(3))
    frf = frequency.estimate_frf(u, y, TS, (spec.f0, spec.f1))
    truth = nls.frequency_response(NUM, DEN, TS, frf.w)
    err = np.abs(frf.h / truth - 1.0)
    assert np.mean(err <= 3.0 * frf.rel_std + 0.01) >= 0.9
    assert frf.coherence.min() < 0.999                   # the noise shows


def test_welch_on_stationary_noise_matches_the_response():
    rng = np.random.default_rng(0)
    u = 2.5 + 0.5 * rng.standard_normal(60000)
    u = np.clip(u, 0.0, 5.0)
    y = nls.simulate_tf(NUM, DEN, TS, u)
    frf = frequency.estimate_frf(u, y, TS, (1.0, 100.0), method='welch', nperseg=2048)
    truth = nls.frequency_response(NUM, DEN, TS, frf.w)
    assert np.median(np.abs(frf.h / truth - 1.0)) < 0.02
    assert frf.n_avg[0] > 20


def test_trusted_band_error_bound_and_implied_delay_of_a_model_missing_a_delay():
    spec, u = _chirp()
    d_true = 2.3                                   # samples: the drive's lag the model lacks
    y = synthetic.measure(NUM, DEN, u, TS, noise_v=0.01, bits=12,
                          rng=np.random.default_rng(1)) if False else \
        nls.simulate_tf(NUM, DEN, TS, u, d_true)
    frf = frequency.estimate_frf(u, y, TS, (spec.f0, spec.f1))
    model = nls.frequency_response(NUM, DEN, TS, frf.w, 0.0)
    band = frequency.trusted_band(frf, model, max_error=0.3)
    assert band is not None
    err = frequency.relative_error(frf, model)
    # the error of a missing delay tau is |e^{-j w tau} - 1| = 2 sin(w tau / 2)
    np.testing.assert_allclose(err, 2 * np.abs(np.sin(frf.w * d_true * TS / 2)), atol=0.05)
    w_cut = 2 * math.asin(0.15) / (d_true * TS)
    assert band[1] == pytest.approx(w_cut, rel=0.1)
    bound = frequency.error_bound(frf, model)
    assert np.all(bound >= err - 1e-12)
    tau = frequency.implied_delay(frf, model)
    assert tau == pytest.approx(d_true * TS, rel=0.02)


def test_round_trip_and_bad_input():
    spec, u = _chirp(duration=1.0)
    y = nls.simulate_tf(NUM, DEN, TS, u)
    frf = frequency.estimate_frf(u, y, TS, (spec.f0, spec.f1), points=30)
    back = frequency.FrequencyResponse.from_dict(frf.to_dict())
    np.testing.assert_array_equal(back.h, frf.h)
    np.testing.assert_array_equal(back.w, frf.w)
    with pytest.raises(ValueError, match='not a frequency response'):
        frequency.FrequencyResponse.from_dict({'w': [1, 2]})
    with pytest.raises(ValueError, match='increasing'):
        frequency.FrequencyResponse.from_dict({**frf.to_dict(), 'w': list(frf.w[::-1])})
    for bad, msg in (((u[:10], y[:10]), 'too few'), ((u, y[:-1]), 'lengths differ'),
                     ((np.full(500, 2.0), np.zeros(500)), 'does not move'),
                     ((np.where(np.arange(u.size) == 5, np.nan, u), y), 'non-finite')):
        with pytest.raises(ValueError, match=msg):
            frequency.estimate_frf(*bad, TS)
    with pytest.raises(ValueError, match='method'):
        frequency.estimate_frf(u, y, TS, method='magic')


def test_fitted_fractional_delay_is_recovered():
    spec, u = _chirp(duration=4.0, amplitude=1.0)
    for d_true in (0.4, 1.6):
        y = synthetic.measure(NUM, DEN, u, TS, noise_v=0.01, rng=np.random.default_rng(2)) \
            if d_true == 0 else nls.simulate_tf(NUM, DEN, TS, u, d_true) + \
            0.01 * SPV * np.random.default_rng(2).standard_normal(u.size)
        cands = nls.fit_candidates(u, y, TS, ['p2'], max_delay=3)[0]
        frac = [m for m in cands if not m.structure.whole_delay]
        assert frac, [m.name for m in cands]
        assert frac[0].delay == pytest.approx(d_true, abs=0.05)
        np.testing.assert_allclose(frac[0].den, DEN, rtol=0.01)


def test_the_measurement_rules_out_candidates_without_the_delay():
    """A lag of 1.6 samples: with the measured response the delay-free fit is inconsistent
    (its phase near the crossover is off by more than 5 deg) and the fitted fractional delay
    is chosen, consistent, with the band over the whole sweep."""
    spec, u = _chirp(duration=3.0, amplitude=0.5)
    rng = np.random.default_rng(5)
    d_true = 1.6

    def meas(x):
        return nls.simulate_tf(NUM, DEN, TS, x, d_true) + 0.01 * SPV * rng.standard_normal(x.size)

    y = meas(u)
    val = {'step': (s := ex.step(0.5, TS, 2.0, 2.5, 0.05), meas(s)),
           'square': (q := ex.square(0.5, TS, 2.25, 2.75), meas(q)),
           'sine': (n := ex.sine(0.5, TS, 2.5, 0.4, 5.0), meas(n))}
    frf = frequency.estimate_frf(u, y, TS, (spec.f0, spec.f1))
    res = validation.identify(u, y, TS, val, structures=['p2'], max_delay=3, frf=frf)
    m = res.model()
    assert m.delay == pytest.approx(d_true, abs=0.1), res.explanation
    assert res.checks[m.name].consistent and not res.checks['p2'].consistent
    assert 'agree with the measured frequency response' in res.explanation
    assert res.trust['band'][1] >= 0.9 * frf.w[-1]
    assert res.trust['implied_delay_s'] == pytest.approx(d_true * TS, rel=0.1)
