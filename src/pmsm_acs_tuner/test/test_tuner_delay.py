"""The tuner at the drive profile's rate and I/O delay: search bounds, margins, refusal."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from pmsm_acs_tuner.acs import AcsParams
from pmsm_acs_tuner.closed_loop import LoopSpec
from pmsm_acs_tuner.cost import CostSpec
from pmsm_acs_tuner.tuner import (
    BOUND_FACTORS,
    TuneError,
    Tuner,
    bounded_encoding,
    default_encoding,
    search_bounds,
    tuner_from_parameters,
    up_125,
)
from pmsm_common.drive import DRIVE, load_profile

from pmsm_acs_tuner import margins

NUM, DEN = DRIVE.model_rad()     # Table 1 in topic units [rad/s per V]
USB = load_profile('usb6008')
FAST = load_profile('fast_daq')
MARGIN_KEYS = {'gain_margin_db', 'phase_margin_deg', 'modulus_margin', 'max_pole_magnitude',
               'stable', 'rate_hz', 'io_delay'}


def _usb_tuner(target='pid', seed=0, **kw):
    return Tuner(NUM, DEN, loop=LoopSpec.from_profile(USB), target=target,
                 acs=AcsParams(seed=seed), **kw)


@pytest.mark.parametrize('target', ['pid', 'fstpid'])
@pytest.mark.parametrize('seed', [0, 1, 3])
def test_usb6008_tune_returns_stable_gains_with_positive_margins(target, seed):
    tu = _usb_tuner(target, seed)
    assert tu.spec.ts == USB.ts and tu.spec.io_delay == USB.timing.io_delay_s
    res = tu.tune()
    m = res.margins
    assert MARGIN_KEYS <= set(m)
    assert m['rate_hz'] == pytest.approx(USB.rate_hz) and m['io_delay'] == USB.timing.io_delay_s
    assert m['stable'] and m['max_pole_magnitude'] < 1.0
    assert m['gain_margin_db'] > 0 and m['phase_margin_deg'] > 0 and m['modulus_margin'] > 0
    assert res.cost < tu.cost_spec.worst
    # the margins are those of the returned gains on the sampled, delayed plant
    plant = margins.sample_plant(NUM, DEN, USB.ts, USB.timing.io_delay_s)
    again = margins.loop_margins(plant, *tu.linear_gains(list(res.gains.values())),
                                 tu.spec.d_filter_tau)
    assert again.max_pole_magnitude == pytest.approx(m['max_pole_magnitude'], rel=1e-12)
    d = res.to_dict()
    json.dumps(d)
    assert d['margins'] == m


def test_usb6008_box_follows_the_ultimate_gains_of_the_delayed_plant():
    tu = _usb_tuner()
    plant = margins.sample_plant(NUM, DEN, USB.ts, USB.timing.io_delay_s)
    ku, tu_period = margins.ultimate_gain(plant)
    kiu = margins.integral_ultimate_gain(plant)
    top = tu.encoding.max_value
    span = top + tu.encoding.resolution
    want = [up_125(BOUND_FACTORS['kp'] * ku), up_125(BOUND_FACTORS['ki'] * kiu),
            up_125(BOUND_FACTORS['kd'] * ku * tu_period)]
    np.testing.assert_allclose(span, want, rtol=1e-12)
    assert np.all(top < default_encoding('pid').max_value)
    # every candidate of the box at or above the ultimate gains is cut away by at most 2x
    assert ku < span[0] <= 2 * BOUND_FACTORS['kp'] * ku
    assert tu.settings()['search_max'] == dict(zip(('kp', 'ki', 'kd'), top.tolist(),
                                                   strict=True))


def test_fast_daq_keeps_its_box_and_its_gains():
    """At 1 kHz without delay the bounds lie beyond the decimal ranges: the same encoding,
    hence the same search and the same gains as with the plain default encoding."""
    loop = LoopSpec.from_profile(FAST)
    tu = Tuner(NUM, DEN, loop=loop)
    plain = default_encoding('pid')
    assert tu.encoding == plain
    bounds = search_bounds(tu.loop.plant)
    assert all(bounds[k] > v for k, v in zip(('kp', 'ki', 'kd'), plain.max_value, strict=True))
    ref = Tuner(NUM, DEN, loop=loop, encoding=plain).tune()
    res = tu.tune()
    assert res.gains == ref.gains and res.cost == ref.cost
    assert res.margins['stable'] and res.margins['rate_hz'] == pytest.approx(1000.0)
    assert res.margins['io_delay'] == 0.0


@pytest.mark.parametrize('seed', [1, 3, 4])
def test_the_1khz_box_at_100hz_gives_unstable_gains_and_they_are_refused(seed):
    # no margin requirement: it would steer the search to stable gains; the graph ants alone
    # (no archive, no restart: with them the search finds stable gains in this box). Every
    # candidate of the 1 kHz box is unstable there, and the tune refuses, saying so
    tu = Tuner(NUM, DEN, loop=LoopSpec.from_profile(USB), encoding=default_encoding('pid'),
               acs=AcsParams(seed=seed, archive=0, restart=0),
               cost_spec=CostSpec(min_gain_margin_db=0.0, min_phase_margin_deg=0.0,
                                  min_modulus_margin=0.0))
    with pytest.raises(TuneError, match='no candidate passed in 1000 evaluations at 100 Hz '
                       'with 2 ms I/O delay \\(unstable small-signal loop 1000') as exc:
        tu.tune()
    assert '\n' not in str(exc.value)
    assert exc.value.details['most'] == 'unstable'


def test_check_stable_refuses_the_1khz_gains_at_the_usb6008_rate():
    tu = _usb_tuner()
    gains = [0.1597, 3.997, 9.3e-4]        # what the 1 kHz tune gives (issue 12)
    with pytest.raises(TuneError, match='max \\|pole\\|'):
        tu.check_stable(gains)
    fast = Tuner(NUM, DEN, loop=LoopSpec.from_profile(FAST))
    assert fast.check_stable(gains)['stable']
    s = tu.summary([gains])
    assert not s['margins']['stable'] and s['linear_spectral_radius'] > 1.0


def test_parameters_bound_by_default_and_keep_explicit_scales():
    vals = {'model.num': NUM, 'model.den': DEN, 'loop.ts': USB.ts,
            'loop.io_delay': USB.timing.io_delay_s}
    auto = tuner_from_parameters(vals)
    # the Kp, Ki, Kd lines shrunk; b's line (tuned by default) is [0, 1) as it is
    full = default_encoding('pid', setpoint_weight=True)
    assert np.all(auto.encoding.max_value[:3] < full.max_value[:3])
    assert auto.encoding.max_value[3] == full.max_value[3]
    assert auto.encoding == Tuner(NUM, DEN, loop=LoopSpec.from_profile(
        USB, tune_setpoint_weight=True)).encoding
    fixed = tuner_from_parameters({**vals, 'encoding.scales': [1.0, 1.0, 1.0]})
    assert fixed.encoding == full


def test_bounded_encoding_never_widens():
    plant = margins.sample_plant(NUM, DEN, USB.ts, USB.timing.io_delay_s)
    narrow = default_encoding('pid')
    narrow = type(narrow)(points=narrow.points, scales=(1e-3, 1e-3, 1e-3),
                          digits=narrow.digits)
    assert bounded_encoding(narrow, ('kp', 'ki', 'kd'), plant) == narrow


@pytest.mark.parametrize('x, want', [(0.0583, 0.1), (4.32, 5.0), (1.63e-4, 2e-4), (0.556, 1.0),
                                     (5.0, 5.0), (2.0000000001, 5.0), (1.0, 1.0),
                                     (math.inf, math.inf)])
def test_up_125(x, want):
    assert up_125(x) == pytest.approx(want, rel=1e-12)
