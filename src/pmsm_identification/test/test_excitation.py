"""Excitation signals: eq. (1) against scipy, DAC range, validation inputs."""

import math

import numpy as np
import pytest
import scipy.signal

from pmsm_identification import excitation as ex


@pytest.mark.parametrize('f0,f1,T,phi0', [(0.2, 60.0, 8.0, 0.0), (1.0, 20.0, 2.0, 0.7),
                                          (50.0, 5.0, 4.0, -1.2)])
def test_chirp_is_scipy_logarithmic(f0, f1, T, phi0):
    ts = 1e-3
    spec = ex.ChirpSpec(f0=f0, f1=f1, duration=T, amplitude=1.5, offset=2.5, phi0=phi0)
    u = ex.chirp(spec, ts)
    t = np.arange(u.size) * ts
    ref = 2.5 + 1.5 * scipy.signal.chirp(t, f0, T, f1, method='logarithmic',
                                         phi=math.degrees(phi0) - 90.0)
    np.testing.assert_allclose(u, ref, atol=1e-9)
    # eq. (1) written out with k
    k = (f1 / f0) ** (1 / T)
    np.testing.assert_allclose(
        u, 2.5 + 1.5 * np.sin(phi0 + 2 * math.pi * f0 * (k ** t - 1) / math.log(k)), atol=1e-9)
    assert u.size == round(T / ts)


def test_chirp_frequency_sweeps_exponentially():
    spec = ex.ChirpSpec(f0=1.0, f1=16.0, duration=4.0)
    assert spec.k == pytest.approx(2.0)


@pytest.mark.parametrize('kw,msg', [
    (dict(amplitude=3.0, offset=2.5), 'outside the DAC range'),
    (dict(offset=-0.1, amplitude=0.0), 'outside the DAC range'),
    (dict(f1=600.0), 'Nyquist'),
    (dict(f0=0.0), 'f0 must be positive'),
    (dict(f1=0.2, f0=0.2), 'differ'),
    (dict(amplitude=float('nan')), 'finite'),
])
def test_chirp_rejects_bad_specs(kw, msg):
    with pytest.raises(ValueError, match=msg):
        ex.chirp(ex.ChirpSpec(**kw), 1e-3)


def test_validation_inputs_within_dac_range():
    ts = 1e-3
    s = ex.step(1.0, ts, 0.0, 2.0, t_step=0.1)
    assert s[:100].max() == 0.0 and s[100:].min() == 2.0 and s.size == 1000
    q = ex.square(1.0, ts, 1.0, 3.0, 2.0)
    assert set(np.unique(q)) == {1.0, 3.0}
    assert q[0] == 3.0 and q[250] == 1.0 and q[500] == 3.0
    w = ex.sine(1.0, ts, 2.5, 1.5, 5.0)
    assert w.min() >= 1.0 - 1e-12 and w.max() <= 4.0 + 1e-12
    np.testing.assert_allclose(w[50], 4.0)
    for bad in (lambda: ex.step(1.0, ts, 0.0, 5.5), lambda: ex.square(1.0, ts, -1.0, 2.0),
                lambda: ex.sine(1.0, ts, 4.0, 2.0), lambda: ex.step(0.0, ts),
                lambda: ex.sine(1.0, 0.0)):
        with pytest.raises(ValueError):
            bad()


@pytest.mark.parametrize('rate', [100.0, 1000.0])
def test_band_limits_at_the_rate(rate):
    """Refused above 0.4 of the rate (one line with the highest allowed value), warned
    between 0.25 and 0.4, silent below."""
    assert ex.band_limit(0.2 * rate, rate, 'chirp f1') is None
    w = ex.band_limit(0.3 * rate, rate, 'chirp f1')
    assert w and 'chirp f1' in w and '0.25' in w and '\n' not in w
    with pytest.raises(ValueError, match=f'at most {0.4 * rate:g} Hz') as e:
        ex.band_limit(0.41 * rate, rate, 'chirp f1')
    assert '\n' not in str(e.value)
    ts = 1.0 / rate
    with pytest.raises(ValueError, match='chirp f1'):
        ex.chirp(ex.ChirpSpec(f1=0.45 * rate, duration=2.0), ts)
    with pytest.raises(ValueError, match='chirp f0'):
        ex.chirp(ex.ChirpSpec(f0=0.45 * rate, f1=1.0, duration=2.0), ts)
    with pytest.raises(ValueError, match='sine frequency'):
        ex.sine(1.0, ts, frequency=0.45 * rate)
    assert ex.chirp(ex.ChirpSpec(f1=0.4 * rate, duration=2.0), ts).size == round(2.0 * rate)


def test_default_chirp_follows_the_rate():
    assert ex.ChirpSpec.for_rate(1000.0).f1 == 60.0          # the paper's sweep at 1 kHz
    assert ex.ChirpSpec.for_rate(100.0).f1 == 25.0           # 0.25 of 100 Hz
    assert ex.ChirpSpec.for_rate(100.0, f1=30.0).f1 == 30.0
    assert ex.band_limit(ex.ChirpSpec.for_rate(100.0).f1, 100.0) is None
    with pytest.raises(ValueError, match='at most 40 Hz'):
        ex.chirp(ex.ChirpSpec(), 0.01)                         # 60 Hz at 100 Hz


@pytest.mark.parametrize('rate', [100.0, 1000.0])
def test_validation_defaults_fit_the_rate(rate):
    """The identification node's validation defaults (step at 0.05 s, square 2 Hz, sine
    5 Hz) hold each level at least MIN_HOLD_SAMPLES samples at 100 Hz and 1 kHz."""
    ts = 1.0 / rate
    s = ex.step(2.0, ts, 0.0, 2.0, 0.05)
    assert np.count_nonzero(s == 0.0) >= ex.MIN_HOLD_SAMPLES
    q = ex.square(2.0, ts, 1.0, 3.0, 2.0)
    runs = np.diff(np.flatnonzero(np.diff(q) != 0))
    assert runs.min() >= ex.MIN_HOLD_SAMPLES
    ex.sine(2.0, ts, 2.5, 1.5, 5.0)
    assert ex.band_limit(5.0, rate) is None


def test_validation_signals_too_fast_for_100_hz_are_refused():
    ts = 0.01
    with pytest.raises(ValueError, match='square at 20 Hz: a hold of 2 samples'):
        ex.square(1.0, ts, 1.0, 3.0, 20.0)
    with pytest.raises(ValueError, match='step: a hold of 2 samples'):
        ex.step(1.0, ts, 0.0, 2.0, t_step=0.02)
    with pytest.raises(ValueError, match='after the step'):
        ex.step(0.5, ts, 0.0, 2.0, t_step=0.47)
    # the same signals fit 1 kHz
    ex.square(1.0, 1e-3, 1.0, 3.0, 20.0)
    ex.step(1.0, 1e-3, 0.0, 2.0, t_step=0.02)


def test_input_band_of_a_chirp():
    ts = 1e-3
    u = ex.chirp(ex.ChirpSpec(f0=0.2, f1=60.0, duration=8.0), ts)
    assert 50.0 < ex.input_band(u, ts) < 62.0
    fast = 2.5 + 2.0 * np.sin(2 * math.pi * 0.45 / ts * np.arange(4000) * ts)
    with pytest.raises(ValueError, match='above 0.4'):
        ex.band_limit(ex.input_band(fast, ts), 1 / ts)
