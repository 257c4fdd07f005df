"""Margins against the measured frequency response, the crossover inside the trusted band,
robust stability against the model's error bound, and the tuner that requires them."""

import math

import numpy as np
import pytest
from pmsm_acs_tuner.acs import AcsParams
from pmsm_acs_tuner.margins import loop_margins, sample_plant
from pmsm_acs_tuner.tuner import Tuner, tuner_from_parameters
from pmsm_common.drive import DRIVE

from pmsm_acs_tuner import robust
from pmsm_identification import nls

TS = DRIVE.ts
NUM = [x * DRIVE.speed_per_volt for x in DRIVE.model.num]
DEN = list(DRIVE.model.den)
TF = 0.002
GAINS = (0.0379, 5.0, 4.2e-4)


def _measurement(delay_samples=0.0, band=None, bound=0.05, w=None):
    w = np.geomspace(2.0, 0.4 * math.pi / TS, 150) if w is None else w
    h = nls.frequency_response(NUM, DEN, TS, w, delay_samples)
    band = (w[0], w[-1]) if band is None else band
    return robust.Measurement(w=w, h=h, band=band, bound=np.full(w.size, bound),
                              coherence=np.ones(w.size), ts=TS)


def test_measured_margins_equal_the_models_when_the_measurement_is_the_model():
    plant = sample_plant(NUM, DEN, TS)
    m = loop_margins(plant, *GAINS, TF)
    r = robust.check(_measurement(), plant, *GAINS, TF)
    assert r['phase_margin_deg'][0] == pytest.approx(m.phase_margin_deg, abs=0.3)
    assert r['crossover_rad_s'][0] == pytest.approx(m.gain_crossover_rad_s, rel=0.01)
    assert r['modulus_margin'][0] == pytest.approx(m.modulus_margin, abs=0.01)
    assert r['shortfall'][0] == 0.0


def test_a_measured_lag_the_model_lacks_costs_phase_and_fails_the_requirement():
    plant = sample_plant(NUM, DEN, TS)
    ok = robust.check(_measurement(0.0), plant, *GAINS, TF)
    lag = robust.check(_measurement(2.0), plant, *GAINS, TF)
    wc = ok['crossover_rad_s'][0]
    lost = ok['phase_margin_deg'][0] - lag['phase_margin_deg'][0]
    assert lost == pytest.approx(math.degrees(2 * TS * wc), rel=0.15)
    assert lag['phase_margin_deg'][0] < 45.0 and lag['shortfall'][0] > 0


def test_crossover_outside_the_band_and_a_large_error_bound_are_infeasible():
    plant = sample_plant(NUM, DEN, TS)
    narrow = robust.check(_measurement(band=(2.0, 100.0)), plant, *GAINS, TF)
    assert narrow['crossover_rad_s'][0] > 100.0 and narrow['shortfall'][0] > 0
    loose = robust.check(_measurement(bound=2.0), plant, *GAINS, TF)
    assert loose['robust_peak'][0] > 1.0 and loose['shortfall'][0] > 0
    # batched: the same figures row by row
    kp = np.array([GAINS[0], 0.5 * GAINS[0]])
    both = robust.check(_measurement(), plant, kp, [GAINS[1]] * 2, [GAINS[2]] * 2, TF)
    one = robust.check(_measurement(), plant, kp[1], GAINS[1], GAINS[2], TF)
    assert both['phase_margin_deg'][1] == pytest.approx(one['phase_margin_deg'][0])


def test_the_tuner_keeps_the_measured_margins():
    meas = _measurement(2.0, bound=0.05)
    acs = AcsParams(ants=12, iterations=15, seed=0)
    blind = Tuner(NUM, DEN, acs=acs)
    seeing = Tuner(NUM, DEN, acs=acs, measurement=meas)
    g_blind = blind.tune(pareto=False).gains
    r = seeing.tune(pareto=False)
    mb = seeing.measured_margins(list(g_blind.values()))
    mm = r.margins['measured']
    assert mm['meets_requirement'] and mm['phase_margin_deg'] >= 45.0
    assert mm['modulus_margin'] >= 0.5 and mm['robust_peak'] < 1.0
    assert mb['phase_margin_deg'] < mm['phase_margin_deg']


def test_measurement_parameters():
    assert robust.measurement_from_parameters({'model.frf.w': [0.0]}) is None
    meas = _measurement()
    vals = {'model.ts': TS, 'model.frf.w': list(meas.w), 'model.frf.re': list(meas.h.real),
            'model.frf.im': list(meas.h.imag), 'model.frf.coherence': [1.0] * meas.w.size,
            'model.band': list(meas.band), 'model.error_bound': [0.1] * meas.w.size}
    back = robust.measurement_from_parameters(vals)
    np.testing.assert_array_equal(back.h, meas.h)
    with pytest.raises(ValueError, match='model.frf.im needs'):
        robust.measurement_from_parameters({**vals, 'model.frf.im': [0.0]})
    with pytest.raises(ValueError, match='model.band'):
        robust.measurement_from_parameters({**vals, 'model.band': [1.0]})
    with pytest.raises(ValueError, match='model.ts'):
        robust.measurement_from_parameters({**vals, 'model.ts': 0.0})
    t = tuner_from_parameters({'model.num': NUM, 'model.den': DEN, 'model.delay': 0.002,
                               **vals})
    assert t.measurement is not None and t.spec.io_delay == 0.002
    with pytest.raises(ValueError, match='identify at the loop'):
        tuner_from_parameters({'model.num': NUM, 'model.den': DEN, 'loop.ts': 0.01, **vals})
