"""The period mean of a clocked AI task (pmsm_daq_bridge.ai_average) and the fake device that
samples the speed signal at the AI rate: less noise, and a component above the loop's Nyquist
frequency attenuated instead of folded down."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pmsm_daq_bridge.ai_average import ai_clock_rate, average_delay, period_mean
from pmsm_daq_bridge.backends import FakeBackend

RATE = 100.0
TS = 1.0 / RATE


def test_period_mean_takes_the_last_n():
    assert period_mean([1.0, 2.0, 3.0, 4.0], 2) == (3.5, 2)
    assert period_mean([1.0, 2.0], 5) == (1.5, 2)          # fewer than n: all of them
    v, n = period_mean([], 3)
    assert math.isnan(v) and n == 0
    with pytest.raises(ValueError, match='n must be >= 1'):
        period_mean([1.0], 0)


def test_delay_and_clock():
    assert average_delay(1, TS) == 0.0
    assert average_delay(10, TS) == pytest.approx(0.0045, abs=1e-15)
    assert ai_clock_rate(1, RATE) == 0.0 and ai_clock_rate(10, RATE) == 1000.0


def _reads(n_over: int, reads: int, u: float = 0.0, **kw) -> np.ndarray:
    b = FakeBackend(ts=TS, ai_oversample=n_over, **kw)
    b.open()
    b.write_voltage(u)
    out = np.array([b.read_speed_volts() for _ in range(reads)])
    assert b.ai_samples == max(n_over, 1)
    return out


def test_oversampled_fake_is_the_same_plant():
    # the model at ts / N is the same continuous plant: the same step response at the reads,
    # but for the mean's own delay (a step is well settled after 2 s)
    one, ten = _reads(1, 200, u=2.0), _reads(10, 200, u=2.0)
    assert ten[-1] == pytest.approx(one[-1], rel=1e-9)
    assert one[0] == 0.0


def test_averaging_lowers_white_noise_by_sqrt_n():
    s1 = _reads(1, 4000, noise_std=0.05, seed=3).std()
    s10 = _reads(10, 4000, noise_std=0.05, seed=3).std()
    assert s1 == pytest.approx(0.05, rel=0.05)
    assert s10 / s1 == pytest.approx(1.0 / math.sqrt(10.0), rel=0.1)


def _boxcar_gain(f: float, n: int) -> float:
    x = math.pi * f * TS
    return abs(math.sin(x) / (n * math.sin(x / n)))


@pytest.mark.parametrize('f', [90.0, 130.0, 170.0])
def test_averaging_rejects_a_component_above_nyquist(f):
    # a 0.2 V ripple at f > 50 Hz (the loop's Nyquist frequency): one sample a period folds
    # it down to |f - k rate| at full amplitude; the period mean passes it with the boxcar's
    # gain only (0.11 to 0.2 here)
    amp, reads = 0.2, 1000
    one = _reads(1, reads, ripple_amplitude=amp, ripple_hz=f)
    ten = _reads(10, reads, ripple_amplitude=amp, ripple_hz=f)
    alias = abs(f - round(f / RATE) * RATE)
    spec = np.abs(np.fft.rfft(one)) * 2.0 / reads
    freqs = np.fft.rfftfreq(reads, TS)
    assert freqs[np.argmax(spec)] == pytest.approx(alias)
    assert spec.max() == pytest.approx(amp, rel=0.02)          # folded at full amplitude
    rms1, rms10 = np.sqrt(np.mean(one**2)), np.sqrt(np.mean(ten**2))
    assert rms1 == pytest.approx(amp / math.sqrt(2.0), rel=0.02)
    assert rms10 / rms1 == pytest.approx(_boxcar_gain(f, 10), rel=0.05)
    assert rms10 < 0.25 * rms1


def test_a_ripple_at_the_loop_rate_averages_out():
    ten = _reads(10, 300, ripple_amplitude=0.2, ripple_hz=RATE)
    np.testing.assert_allclose(ten, 0.0, atol=1e-12)


def test_fake_refuses_bad_arguments():
    for kw in ({'noise_std': -1.0}, {'read_delay': math.nan}, {'ripple_hz': -5.0}):
        with pytest.raises(ValueError, match='must be >= 0'):
            FakeBackend(**kw)
