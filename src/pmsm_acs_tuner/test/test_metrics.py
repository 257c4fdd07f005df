"""Step metrics against python-control's step_info on the same traces."""

from __future__ import annotations

import control
import numpy as np
import pytest
from pmsm_acs_tuner.metrics import step_metrics

TS = 1e-3


def _traces():
    """Step responses of a few second-order loops (some overshooting), reference 2.5."""
    t = np.arange(2000) * TS
    out = []
    for wn, zeta in ((40.0, 0.3), (60.0, 0.7), (25.0, 1.2), (80.0, 0.15)):
        sys = control.tf([wn**2], [1, 2 * zeta * wn, wn**2])
        _, y = control.step_response(sys, t)
        out.append(2.5 * y)
    return t, np.array(out)


def test_sample_based_metrics_equal_step_info():
    t, y = _traces()
    m = step_metrics(y, 2.5, TS, interpolate=False)
    for i in range(y.shape[0]):
        ref = control.step_info(y[i], t, yfinal=2.5)
        assert m.rise_time[i] == pytest.approx(ref['RiseTime'], abs=1e-12)
        assert m.settling_time[i] == pytest.approx(ref['SettlingTime'], abs=1e-12)
        assert m.overshoot_percent[i] == pytest.approx(ref['Overshoot'], abs=1e-9)


def test_interpolated_metrics_within_one_sample_of_step_info():
    t, y = _traces()
    m = step_metrics(y, 2.5, TS)
    for i in range(y.shape[0]):
        ref = control.step_info(y[i], t, yfinal=2.5)
        # step_info takes the first sample beyond each limit; interpolation moves each
        # crossing back by less than one period.
        assert abs(m.rise_time[i] - ref['RiseTime']) < TS
        assert ref['SettlingTime'] - TS <= m.settling_time[i] <= ref['SettlingTime']


def test_integral_criteria_and_steady_state_error():
    y = np.array([[0.0, 0.5, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
    m = step_metrics(y, 1.0, 0.1)
    np.testing.assert_allclose(m.iae, [0.1 * 1.5, 0.4], rtol=1e-12)
    np.testing.assert_allclose(m.ise, [0.1 * 1.25, 0.4], rtol=1e-12)
    np.testing.assert_allclose(m.itae, [0.1 * (0.0 + 0.1 * 0.5), 0.1 * 0.6], rtol=1e-12)
    np.testing.assert_allclose(m.steady_state_error, [0.0, 1.0])
    assert np.isinf(m.rise_time[1]) and np.isinf(m.settling_time[1])
    assert m.settled.tolist() == [True, False]


def test_rise_interpolation_exact_on_a_ramp():
    y = np.linspace(0.0, 2.0, 201)[None, :]   # y = t on t in [0, 2] with Ts = 0.01
    m = step_metrics(y, 1.0, 0.01)
    assert m.rise_time[0] == pytest.approx(0.8, abs=1e-12)
    assert m.delay_time[0] == pytest.approx(0.5, abs=1e-12)    # the paper's delay time
    assert step_metrics(y, 1.0, 0.01, interpolate=False).delay_time[0] == \
        pytest.approx(0.5, abs=1e-12)
    assert step_metrics(y[:, :40], 1.0, 0.01).delay_time[0] == np.inf   # never at half


def test_negative_step_and_bad_input():
    y = -np.array([[0.0, 0.6, 0.95, 1.0, 1.0]])
    m = step_metrics(y, -1.0, 0.1)
    assert np.isfinite(m.rise_time[0]) and m.overshoot_percent[0] == 0.0
    with pytest.raises(ValueError, match='amplitude'):
        step_metrics(y, 0.0, 0.1)
    with pytest.raises(ValueError, match='ts'):
        step_metrics(y, 1.0, 0.0)
    with pytest.raises(ValueError, match='shape'):
        step_metrics(np.zeros((2, 0)), 1.0, 0.1)


def test_non_finite_trace_scores_infinite():
    y = np.array([[0.0, 0.5, np.nan, 1.0]])
    m = step_metrics(y, 1.0, 0.1)
    assert np.isinf(m.iae[0]) and not m.settled[0]
