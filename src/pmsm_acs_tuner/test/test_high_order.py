"""The tuner's loop on a model of high order (10th: polynomial coefficients of 1e33), given
as a transfer function, zeros-poles-gain or state space; and the refusal of a tune in which
no candidate passed."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from pmsm_acs_tuner.acs import AcsParams
from pmsm_acs_tuner.closed_loop import ClosedLoop, LoopSpec, validate_model
from pmsm_acs_tuner.cost import CostSpec
from pmsm_acs_tuner.margins import loop_margins, sample_model, sample_plant
from pmsm_acs_tuner.scenarios import Scenario
from pmsm_acs_tuner.tuner import FAILURES, TuneError, Tuner, default_encoding
from pmsm_common.drive import DRIVE, load_profile

from pmsm_identification import lti

NUM, DEN = DRIVE.model_rad()     # Table 1 in topic units [rad/s per V]
# Table 1 behind eight lags (current loop, filters, converters) [s]: a 10th-order model
LAGS = (1e-4, 1.5e-4, 2e-4, 2.5e-4, 3e-4, 4e-4, 5e-4, 1e-3)
ZPK = lti.Zpk([], np.concatenate([np.roots(DEN), [-1.0 / t for t in LAGS]]),
              NUM[0] / DEN[0] * float(np.prod([1.0 / t for t in LAGS])))
NUM10, DEN10 = ZPK.to_tf()
GAINS = np.array([[0.05, 1.0, 1e-4], [0.1, 2.0, 0.0], [0.02, 0.5, 5e-5]])
SPEC = LoopSpec(horizon=0.4, io_delay=1.3e-3)


def _alias_delayed(zpk, ts, delay, w, k=4000):
    """ZOH response of ``G(s) e^{-s delay}`` from the continuous response alone."""
    kk = np.arange(-k, k + 1)
    out = []
    for wi in w:
        s = 1j * (wi + 2.0 * np.pi * kk / ts)
        out.append(np.sum(zpk.response(s) * np.exp(-s * delay) * (1.0 - np.exp(-s * ts))
                          / (s * ts)))
    return np.array(out)


def test_the_polynomials_are_useless_as_such():
    assert DEN10.size == 11 and DEN10.max() > 1e32


@pytest.mark.parametrize('form', ['tf', 'zpk', 'ss'])
def test_sampled_plant_with_fractional_delay_matches_the_alias_sum(form):
    """Whole period plus 0.3 ms at 1 kHz: ``P(e^{j w Ts})`` against the alias sum of the
    continuous ``G(s) e^{-1.3 ms s}`` (1e-8)."""
    model = {'tf': None, 'zpk': ZPK, 'ss': ZPK.to_ss()}[form]
    ts = 1e-3
    p = sample_plant(NUM10, DEN10, ts, 1.3e-3) if model is None else \
        sample_model(model, ts, 1.3e-3)
    assert p.whole == 1 and p.frac == pytest.approx(3e-4)
    w = np.logspace(0, np.log10(0.99 * np.pi / ts), 25)
    np.testing.assert_allclose(p.response(w * ts), _alias_delayed(ZPK, ts, 1.3e-3, w),
                               rtol=1e-8)


def test_closed_loop_is_the_same_for_every_form_and_warns_of_nothing():
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        loops = [ClosedLoop(NUM10, DEN10, SPEC), ClosedLoop(ZPK, spec=SPEC),
                 ClosedLoop(ZPK.to_ss(), spec=SPEC),
                 ClosedLoop((ZPK.zeros, ZPK.poles, ZPK.gain), spec=SPEC)]
        res = [cl.simulate(GAINS, record=True) for cl in loops]
    assert loops[0].given_as_tf and not loops[1].given_as_tf
    assert all(cl.model.nx == 10 for cl in loops)
    for r in res[1:]:
        np.testing.assert_allclose(r.y, res[0].y, rtol=1e-9, atol=1e-9)
    assert np.all(np.isfinite(res[0].y))
    settled = res[0].metrics.settled
    assert settled.any()
    summary = loops[1].model_summary()
    assert summary['order'] == 10 and len(summary['poles']) == 10 and summary['gain'] > 0


def test_margins_agree_between_forms():
    ts = SPEC.ts
    a = loop_margins(sample_plant(NUM10, DEN10, ts, SPEC.io_delay), *GAINS[2], 0.002)
    b = loop_margins(sample_model(ZPK, ts, SPEC.io_delay), *GAINS[2], 0.002)
    assert a.stable and b.stable and math.isfinite(a.phase_margin_deg)
    assert a.phase_margin_deg == pytest.approx(b.phase_margin_deg, abs=1e-6)
    assert a.gain_margin_db == pytest.approx(b.gain_margin_db, abs=1e-6)


@pytest.mark.parametrize('model, why', [
    (lti.Zpk([], [-1.0, 2.0], 1.0), 'not stable'),
    (lti.Zpk([], [-1.0, -2.0], -1.0), 'static gain'),
    (lti.Zpk([-3.0, -4.0], [-1.0, -2.0], 1.0), 'strictly proper'),
    (lti.StateSpace([[0.0]], [1.0], [1.0]), 'not stable'),
    ('1/(s+1)', 'StateSpace'),
])
def test_validate_model_checks_zpk_and_state_space(model, why):
    with pytest.raises(ValueError, match=why):
        validate_model(model)


def test_validate_model_finds_the_poles_of_a_high_order_polynomial():
    unstable = lti.Zpk([], np.concatenate([ZPK.poles[:-1], [1e3]]), ZPK.gain).to_tf()
    with pytest.raises(ValueError, match='not stable'):
        validate_model(*unstable)
    num, den = validate_model(NUM10, DEN10)
    assert den[0] == 1.0 and num.size == den.size


def test_perturbed_system_is_the_perturbed_polynomial():
    """A scenario's k, b, c on a model given as zeros-poles-gain: the same model as on its
    polynomials (Table 1, where the polynomial is exact)."""
    sc = Scenario('p', ((0.0, 60.0),), k=0.75, b=1.2, c=0.9)
    z = lti.tf_to_zpk(NUM, DEN)
    got = sc.perturbed_system(z)
    num, den = sc.perturbed_model(NUM, DEN)
    s = 1j * np.logspace(0, 4, 50)
    np.testing.assert_allclose(got.response(s), np.polyval(num, s) / np.polyval(den, s),
                               rtol=1e-10)
    assert Scenario('n', ((0.0, 60.0),)).perturbed_system(z) is z


def test_tuner_tunes_the_high_order_model_given_as_zpk():
    tu = Tuner(ZPK, loop=LoopSpec(horizon=0.5),
               acs=AcsParams(ants=10, iterations=6, seed=1))
    r = tu.tune()
    assert r.cost < tu.cost_spec.worst and r.margins['stable']
    assert r.margins['meets_requirement']
    assert r.settings['model']['order'] == 10
    ref = Tuner(NUM10, DEN10, loop=LoopSpec(horizon=0.5),
                acs=AcsParams(ants=10, iterations=6, seed=1)).tune()
    assert ref.gains == r.gains and ref.cost == pytest.approx(r.cost, rel=1e-9)


def test_a_tune_in_which_no_candidate_passed_refuses_with_the_figures():
    """The 1 kHz box at 100 Hz with 2 ms delay (every candidate unstable there): TuneError,
    one line, with the number of evaluations and the tally of what failed."""
    tu = Tuner(NUM, DEN, loop=LoopSpec.from_profile(load_profile('usb6008'), horizon=0.5),
               encoding=default_encoding('pid'),
               cost_spec=CostSpec(min_gain_margin_db=0.0, min_phase_margin_deg=0.0,
                                  min_modulus_margin=0.0),
               acs=AcsParams(ants=6, iterations=3, seed=2))
    with pytest.raises(TuneError, match='no candidate passed in 18 evaluations') as exc:
        tu.tune()
    d = exc.value.details
    assert '\n' not in str(exc.value) and 'nothing kept' in str(exc.value)
    assert d['evaluations'] == 18 and sum(d['failures'].values()) == 18
    assert set(d['failures']) == set(FAILURES) and d['most'] == 'unstable'
    assert d['failures']['unstable'] == max(d['failures'].values())
    assert d['best_cost'] >= tu.cost_spec.worst and set(d['best_gains']) == {'kp', 'ki', 'kd'}


def test_margin_failures_are_counted_as_such():
    """Margins no loop meets (60 dB): every stable candidate fails there, none counts as
    not settled."""
    tu = Tuner(NUM, DEN, loop=LoopSpec(horizon=0.3),
               cost_spec=CostSpec(min_gain_margin_db=60.0),
               acs=AcsParams(ants=6, iterations=2, seed=1))
    with pytest.raises(TuneError, match='below the margins') as exc:
        tu.tune()
    f = exc.value.details['failures']
    assert f['margins'] > 0 and f['not_settled'] == 0
    assert sum(f.values()) == exc.value.details['evaluations'] == 12
