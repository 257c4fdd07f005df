"""Discrete margins with the I/O delay, cross-checked with python-control and the continuous
plant's frequency response."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from pmsm_acs_tuner.closed_loop import ClosedLoop, LoopSpec
from pmsm_common.drive import DRIVE

from pmsm_acs_tuner import margins

NUM, DEN = DRIVE.model_rad()     # Table 1 in topic units [rad/s per V]
TF = 0.002                       # derivative filter [s]


def _control_loop(kp, ki, kd, ts, whole):
    """``C(z) P(z) z^-whole`` with python-control (c2d ZOH) and the law's discrete PID."""
    import control

    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        p = control.c2d(control.tf(NUM, DEN), ts, method='zoh')
        z = control.tf([1.0, 0.0], [1.0], ts)
        a = ts / (TF + ts)
        c = kp + ki * ts / (z - 1)
        if kd:
            c = c + kd * (a / ts) * (z - 1) / (z - (1 - a))
        loop = c * p
        for _ in range(whole):
            loop = loop / z
    return loop


@pytest.mark.parametrize('ts, whole, gains', [
    (1e-3, 0, (0.15, 4.0, 8e-4)),
    (1e-3, 0, (0.05, 1.0, 0.0)),
    (1e-3, 2, (0.05, 1.0, 1e-4)),
    (0.01, 1, (0.02, 0.5, 0.0)),
    (0.01, 0, (0.04, 1.0, 1e-4)),
])
def test_margins_match_python_control(ts, whole, gains):
    import control

    loop = _control_loop(*gains, ts, whole)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        gm, pm, wpc, wgc = control.margin(loop)
        poles = control.poles(control.feedback(loop, 1))
    plant = margins.sample_plant(NUM, DEN, ts, whole * ts)
    assert (plant.whole, plant.frac) == (whole, 0.0)
    m = margins.loop_margins(plant, *gains, TF)
    assert m.gain_margin == pytest.approx(gm, rel=1e-6)
    assert m.phase_margin_deg == pytest.approx(pm, abs=1e-4)
    assert m.phase_crossover_rad_s == pytest.approx(wpc, rel=1e-6)
    assert m.gain_crossover_rad_s == pytest.approx(wgc, rel=1e-6)
    assert m.max_pole_magnitude == pytest.approx(np.max(np.abs(poles)), rel=1e-8)
    assert m.stable == bool(np.max(np.abs(poles)) < 1.0)
    # the modulus margin: min |1 + L| on a dense grid of python-control's response
    w = np.linspace(1e-3, math.pi / ts, 200001)
    resp = loop(np.exp(1j * w * ts))
    assert m.modulus_margin == pytest.approx(np.min(np.abs(1 + resp)), rel=1e-5)
    assert m.modulus_margin <= np.min(np.abs(1 + resp)) + 1e-12


def test_sampled_plant_transfer_function_matches_c2d():
    import control

    for ts, whole in ((1e-3, 0), (0.01, 3)):
        p = margins.sample_plant(NUM, DEN, ts, whole * ts)
        num, den = p.transfer_function()
        ref = control.c2d(control.tf(NUM, DEN), ts, method='zoh')
        th = np.linspace(0.01, 3.1, 50)
        z = np.exp(1j * th)
        got = np.polyval(num, z) / np.polyval(den, z)
        np.testing.assert_allclose(got, ref(z) * z ** (-whole), rtol=1e-9)
        np.testing.assert_allclose(p.response(th), got, rtol=1e-9)


def _zoh_delay_response(ts, delay, theta, n_alias=40000):
    """``P(e^{j w ts})`` of the continuous plant with ``e^{-s delay}`` behind a ZOH:
    ``(1/ts) sum_k G(j w_k) e^{-j w_k delay} (1 - e^{-j w_k ts}) / (j w_k)``,
    ``w_k = w + 2 pi k / ts`` (the sampled impulse response's spectrum)."""
    w = np.asarray(theta) / ts
    k = np.arange(-n_alias, n_alias + 1)
    wk = w[:, None] + 2 * math.pi * k[None, :] / ts
    s = 1j * wk
    g = np.polyval(NUM, s) / np.polyval(DEN, s)
    terms = g * np.exp(-s * delay) * (1 - np.exp(-s * ts)) / s
    return terms.sum(axis=1) / ts


@pytest.mark.parametrize('ts, delay', [(0.01, 0.002), (0.01, 0.0137), (1e-3, 0.0004)])
def test_fractional_delay_response_matches_the_continuous_plant(ts, delay):
    p = margins.sample_plant(NUM, DEN, ts, delay)
    assert p.frac > 0.0
    th = np.array([0.02, 0.3, 1.0, 2.0, 3.0])
    ref = _zoh_delay_response(ts, delay, th)
    got = p.response(th)
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-8 * np.max(np.abs(ref)))


def test_fractional_delay_sits_between_its_whole_periods():
    ts = 0.01
    kp, ki, kd = 0.01, 0.3, 0.0          # one gain and one phase crossover
    m = [margins.loop_margins(margins.sample_plant(NUM, DEN, ts, d), kp, ki, kd, TF)
         for d in (0.0, 0.004, 0.01)]
    assert m[0].phase_margin_deg > m[1].phase_margin_deg > m[2].phase_margin_deg
    assert m[0].gain_margin_db > m[1].gain_margin_db > m[2].gain_margin_db
    # the phase of the plant itself lies between the whole-period ones at every frequency
    th = np.linspace(0.05, 3.0, 30)
    ph = [np.unwrap(np.angle(margins.sample_plant(NUM, DEN, ts, d).response(th)))
          for d in (0.0, 0.004, 0.01)]
    assert np.all(ph[0] > ph[1]) and np.all(ph[1] > ph[2])


def test_poles_match_a_long_unclamped_simulation_with_delay():
    spec = LoopSpec(horizon=3.0, ts=0.01, io_delay=0.002, u_min=-1e9, u_max=1e9,
                    i_min=-math.inf, i_max=math.inf)
    cl = ClosedLoop(NUM, DEN, spec)
    for g in ([0.02, 0.5, 0.0], [0.2, 5.0, 0.0], [0.04, 1.0, 1e-4]):
        rho = float(margins.spectral_radius(cl.plant, *g, spec.d_filter_tau)[0])
        y = cl.simulate([g], record=True).y[0]
        settled = abs(y[-1] - spec.reference) < 1e-6 * spec.reference
        assert (rho < 1.0) == settled, (g, rho)


def test_ultimate_gain_matches_python_control_with_delay():
    import control

    for ts, whole in ((1e-3, 0), (0.01, 1)):
        p = margins.sample_plant(NUM, DEN, ts, whole * ts)
        ku, tu = margins.ultimate_gain(p)
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')
            loop = control.c2d(control.tf(NUM, DEN), ts) * control.tf([1], [1] + [0] * whole,
                                                                       ts)
            gm, _, wg, _ = control.margin(loop)
        assert ku == pytest.approx(gm, rel=1e-6)
        assert tu == pytest.approx(2 * math.pi / wg, rel=1e-6)


def test_delay_lowers_the_ultimate_gains():
    ku0, _ = margins.ultimate_gain(margins.sample_plant(NUM, DEN, 0.01, 0.0))
    ku1, _ = margins.ultimate_gain(margins.sample_plant(NUM, DEN, 0.01, 0.002))
    ki0 = margins.integral_ultimate_gain(margins.sample_plant(NUM, DEN, 0.01, 0.0))
    ki1 = margins.integral_ultimate_gain(margins.sample_plant(NUM, DEN, 0.01, 0.002))
    assert 0 < ku1 < ku0 < math.inf and 0 < ki1 < ki0 < math.inf
    p = margins.sample_plant(NUM, DEN, 0.01, 0.002)
    assert margins.spectral_radius(p, 0.0, 0.99 * ki1, 0.0, 0.0)[0] < 1.0
    assert margins.spectral_radius(p, 0.0, 1.01 * ki1, 0.0, 0.0)[0] > 1.0


def test_grid_margins_screen_like_the_refined_ones():
    p = margins.sample_plant(NUM, DEN, 0.01, 0.002)
    g = np.array([[0.02, 0.5, 0.0], [0.04, 1.0, 1e-4], [0.01, 0.3, 0.0]])
    gm, pm = margins.grid_margins(p, g[:, 0], g[:, 1], g[:, 2], TF, n=4000)
    for i, row in enumerate(g):
        m = margins.loop_margins(p, *row, TF)
        assert gm[i] == pytest.approx(m.gain_margin_db, abs=0.05)
        assert pm[i] == pytest.approx(m.phase_margin_deg, abs=0.2)


def test_analysis_dict_is_json_safe_and_bad_input_refused():
    import json

    d = margins.pid_loop_analysis(NUM, DEN, 0.02, 0.5, 0.0, 0.01, TF, io_delay=0.002)
    json.dumps(d)
    assert d['io_delay'] == 0.002 and d['stable'] and d['gain_margin_db'] > 0
    assert d['phase_margin_deg'] > 0 and 0 < d['modulus_margin'] < 1.0
    with pytest.raises(ValueError, match='io_delay'):
        margins.sample_plant(NUM, DEN, 0.01, -1.0)
    with pytest.raises(ValueError, match='finite'):
        margins.loop_margins(margins.sample_plant(NUM, DEN, 0.01), math.nan, 1.0, 0.0, TF)


def test_margins_module_imports_without_rclpy():
    import subprocess
    import sys

    code = ('import sys; import pmsm_acs_tuner.margins, pmsm_acs_tuner.closed_loop; '
            'sys.exit(1 if "rclpy" in sys.modules else 0)')
    assert subprocess.run([sys.executable, '-c', code]).returncode == 0
