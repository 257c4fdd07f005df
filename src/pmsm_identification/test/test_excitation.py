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
