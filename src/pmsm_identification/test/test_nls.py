"""Output-error NLS: ZOH simulation, recovery of known plants, acceptance of issue 4 item 6,
the input-delay search (issue 12) and identification at 100 Hz."""


import numpy as np
import pytest
import scipy.signal
from pmsm_common.drive import DRIVE

from pmsm_identification import excitation as ex
from pmsm_identification import lti, nls, synthetic, validation

TS = DRIVE.ts
SPV = DRIVE.speed_per_volt
TABLE1 = (list(DRIVE.model.num), list(DRIVE.model.den))     # speed-V per V


@pytest.mark.parametrize('num,den', [TABLE1, ([3.0, 1.0], [1, 5, 6]),
                                     ([2.0], [1, 3]), ([1, 2, 3], [1, 4, 5, 6])])
@pytest.mark.filterwarnings('ignore::scipy.signal.BadCoefficients')
def test_zoh_tf_matches_scipy_and_lti(num, den):
    b, a = nls.zoh_tf(num, den, TS)
    b2, a2, _ = scipy.signal.cont2discrete((num, den), TS, 'zoh')
    np.testing.assert_allclose(b, np.squeeze(b2), rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(a, a2, rtol=1e-9, atol=1e-14)
    u = ex.chirp(ex.ChirpSpec(duration=0.5), TS)
    y = nls.simulate_tf(num, den, TS, u)
    model = lti.discretize(num, den, TS)
    yl, _ = lti.simulate(model, u[None, :], model.steady_state(u[0]))
    np.testing.assert_allclose(y, yl[0], rtol=1e-7, atol=1e-9)


def test_structure_names():
    assert [nls.parse_structure(s).name for s in ('p1', 'p2', 'p2z1', 'p3', 'p2d3')] == \
        ['p1', 'p2', 'p2z1', 'p3', 'p2d3']
    assert nls.parse_structure('p2z1').n_theta == 4
    for bad in ('p0', 'p2z2', 'q2', 'p5'):
        with pytest.raises(ValueError):
            nls.parse_structure(bad)


@pytest.mark.parametrize('num,den', [([1e4], [1, 10, 1e4]), TABLE1,
                                     ([50.0], [1, 60, 500]), ([4e5], [1, 2e3, 4e5])])
def test_scaling_coefficients_1e1_to_1e5_converge_alike(num, den):
    u = ex.chirp(ex.ChirpSpec(f0=0.2, f1=100.0, duration=8.0), TS)
    y = nls.simulate_tf(num, den, TS, u)
    m = nls.fit_structure('p2', u, y, TS)
    np.testing.assert_allclose(m.den, den, rtol=1e-5)
    np.testing.assert_allclose(m.num, num, rtol=1e-5)


def _chirp_data(num, den, seed=1, duration=8.0, ts=TS, delay=0, noise_v=0.01):
    u = ex.chirp(ex.ChirpSpec.for_rate(1.0 / ts, duration=duration), ts)
    y = synthetic.measure(num, den, u, ts, noise_v=noise_v, bits=12, delay=delay,
                          rng=np.random.default_rng(seed))
    return u, y


def _validation_records(num, den, seed=2, ts=TS, delay=0, noise_v=0.01):
    rng = np.random.default_rng(seed)
    ins = {'step': ex.step(1.0, ts, 0.0, 2.0, 0.05), 'square': ex.square(2.0, ts, 1.0, 3.0, 2.0),
           'sine': ex.sine(2.0, ts, 2.5, 1.5, 5.0)}
    return {k: (u, synthetic.measure(num, den, u, ts, noise_v=noise_v, delay=delay, rng=rng))
            for k, u in ins.items()}


def test_acceptance_table1_within_half_percent():
    num, den = synthetic.table1_tf(SPV)
    u, y = _chirp_data(num, den)
    res = validation.identify(u, y, TS, _validation_records(num, den))
    m = res.model('p2')
    k, b, c = m.num[0] / SPV, m.den[1], m.den[2]
    assert k == pytest.approx(DRIVE.model.num[0], rel=5e-3)
    assert b == pytest.approx(DRIVE.model.den[1], rel=5e-3)
    assert c == pytest.approx(DRIVE.model.den[2], rel=5e-3)
    for sig, s in res.scores['p2'].items():
        assert s.fit_percent >= 95.0, sig
    assert res.best == 'p2', res.explanation      # delay 0: the search kept no delay
    assert m.delay == 0
    # standard errors: positive, and the estimates within 5 of them of the truth
    assert np.all(m.den_std[1:] > 0) and np.all(m.num_std > 0)
    assert abs(b - DRIVE.model.den[1]) < 5 * m.den_std[1] + 1e-3 * DRIVE.model.den[1]
    for mm in res.models:
        assert np.all(mm.poles().real < 0), mm.name


def test_acceptance_parasitic_pole_chooses_p3():
    num, den = synthetic.table1_tf(SPV)
    p = 300.0
    num3, den3 = np.convolve(num, [p]), np.convolve(den, [1.0, p])
    u, y = _chirp_data(num3, den3)
    res = validation.identify(u, y, TS, _validation_records(num3, den3))
    assert res.best == 'p3', res.explanation
    m = res.model('p3')
    assert m.delay == 0
    np.testing.assert_allclose(np.sort(np.abs(m.poles())), np.sort(np.abs(np.roots(den3))),
                               rtol=0.05)
    assert res.mean_fit('p3') > res.mean_fit('p2') + 0.5


# The plant of issue 12 (speed-V per V): 1.8e4 / (s^2 + 120 s + 30000) behind 2 samples of
# input delay, 20 mV of speed-volt noise, 12-bit converters.
DELAYED = ([1.8e4], [1.0, 120.0, 30000.0])


def _delayed_case(max_delay=None):
    num, den = np.asarray(DELAYED[0]) * SPV, np.asarray(DELAYED[1])
    u, y = _chirp_data(num, den, delay=2, noise_v=0.02)
    kw = {} if max_delay is None else {'max_delay': max_delay}
    return validation.identify(u, y, TS, _validation_records(num, den, delay=2, noise_v=0.02),
                               **kw)


def _kbc_errors(m):
    """Relative errors of k, b, c of a fitted p2 against DELAYED."""
    k, b, c = m.num[-1] / SPV, m.den[1], m.den[2]
    return np.abs(np.array([k / DELAYED[0][0], b / DELAYED[1][1], c / DELAYED[1][2]]) - 1.0)


def test_acceptance_delayed_plant_chooses_p2_with_its_delay():
    res = _delayed_case()                                    # the default search, 0..5
    assert res.best == 'p2d2', res.explanation
    m = res.model()
    assert m.structure.n_poles == 2 and m.structure.n_zeros == 0 and m.delay == 2
    assert np.all(_kbc_errors(m) < 0.02), _kbc_errors(m)
    assert 'p2d2' in res.explanation and 'over delay 0' in res.explanation
    # every structure was fitted at delay 0 too, and scored
    p2 = next(cs for cs in res.candidates if cs[0].name == 'p2')
    assert [c.delay for c in p2][:3] == [0, 1, 2]
    assert res.mean_fit('p2d2') > res.mean_fit('p2') + 0.5


def test_delayed_plant_without_the_search_is_misidentified():
    """The control: with no delay search the choice is not p2 with k, b, c within 2 %."""
    res = _delayed_case(max_delay=0)
    m = res.model()
    assert m.delay == 0
    assert res.best != 'p2' or np.any(_kbc_errors(m) > 0.02), res.explanation


def test_named_delay_is_kept_and_zero_searches_none():
    num, den = synthetic.table1_tf(SPV)
    u = ex.chirp(ex.ChirpSpec(duration=2.0), TS)
    y = synthetic.measure(num, den, u, TS, delay=1)
    (m,) = nls.fit_all(u, y, TS, ['p2d3'])
    assert m.name == 'p2d3'
    cands = nls.fit_candidates(u, y, TS, ['p2'], max_delay=0)
    assert [c.name for c in cands[0]] == ['p2']
    with pytest.raises(ValueError, match='max_delay'):
        nls.fit_candidates(u, y, TS, ['p2'], max_delay=-1)


def test_identification_at_100_hz_with_one_sample_delay():
    """At 100 Hz (the USB-6008 profile's rate) the default chirp is refused (60 Hz > 40 Hz),
    the rate's default (ChirpSpec.for_rate: 25 Hz) and the validation defaults fit, and the
    drive profile's model behind one sample of delay is recovered."""
    ts = 0.01
    with pytest.raises(ValueError, match='at most 40 Hz'):
        ex.chirp(ex.ChirpSpec(), ts)
    assert ex.ChirpSpec.for_rate(100.0).f1 == 25.0
    num, den = synthetic.table1_tf(SPV)
    u, y = _chirp_data(num, den, ts=ts, delay=1)
    res = validation.identify(u, y, ts, _validation_records(num, den, ts=ts, delay=1))
    assert res.best == 'p2d1', res.explanation
    m = res.model()
    k, b, c = m.num[0] / SPV, m.den[1], m.den[2]
    assert k == pytest.approx(DRIVE.model.num[0], rel=0.01)
    assert b == pytest.approx(DRIVE.model.den[1], rel=0.01)
    assert c == pytest.approx(DRIVE.model.den[2], rel=0.01)
    assert res.ts == ts


def test_input_delay_found():
    num, den = synthetic.table1_tf(SPV)
    u = ex.chirp(ex.ChirpSpec(duration=4.0), TS)
    y = synthetic.measure(num, den, u, TS, delay=3)
    (m,) = nls.fit_all(u, y, TS, ['p2'], max_delay=5)
    assert m.name == 'p2d3' and m.delay == 3
    np.testing.assert_allclose(m.den, den, rtol=5e-3)


def test_check_data_errors():
    u = ex.chirp(ex.ChirpSpec(duration=1.0), TS)
    with pytest.raises(ValueError, match='too few samples'):
        nls.fit_all(u[:50], u[:50], TS)
    with pytest.raises(ValueError, match='too little excitation'):
        nls.fit_all(np.full(1000, 2.5), np.linspace(0, 1, 1000), TS)
    with pytest.raises(ValueError, match='lengths differ'):
        nls.fit_all(u, u[:-1], TS)
    with pytest.raises(ValueError, match='non-finite'):
        y = u.copy()
        y[3] = np.nan
        nls.fit_all(u, y, TS)
    with pytest.raises(ValueError, match='does not move'):
        nls.fit_all(u, np.ones_like(u), TS)


def _fake(name, n_params_struct):
    st = nls.parse_structure(n_params_struct)
    return nls.FittedModel(st, np.ones(1), np.ones(2), np.zeros(1), np.zeros(2), TS, 0.0, 0.0,
                           0, np.zeros(1), 1.0)


@pytest.mark.parametrize('fits,best', [
    ({'p1': 90.0, 'p2': 99.0, 'p2z1': 99.2, 'p3': 99.3}, 'p2'),
    ({'p1': 90.0, 'p2': 96.0, 'p2z1': 97.0, 'p3': 99.5}, 'p3'),
    ({'p1': 99.0, 'p2': 99.4, 'p2z1': 98.0, 'p3': 98.0}, 'p1'),
    ({'p1': 50.0, 'p2': 95.0, 'p2z1': 99.0, 'p3': 97.0}, 'p2z1'),
])
def test_parsimony_rule(fits, best):
    models = [_fake(n, n) for n in fits]
    scores = {n: {'step': validation.Score('step', f, 0.0, np.zeros(1))} for n, f in fits.items()}
    name, why = validation.choose_model(models, scores, tol=0.5)
    assert name == best
    assert name in why and '0.5' in why


def test_fit_percent_and_sae():
    y = np.array([0.0, 1.0, 2.0, 3.0])
    assert validation.fit_percent(y, y) == 100.0
    assert validation.fit_percent(y, np.full(4, 1.5)) == pytest.approx(0.0)
    assert validation.sum_abs_error(y, y + 0.5) == pytest.approx(2.0)


@pytest.mark.parametrize('scale', [1e-3, 0.3, 5.0, 300.0, 2e4])
def test_small_expm_matches_scipy(scale):
    import scipy.linalg
    rng = np.random.default_rng(3)
    a = rng.standard_normal((4, 4)) * scale
    a -= np.eye(4) * 2 * scale      # keep it stable-ish so entries stay representable
    ref = scipy.linalg.expm(a)
    np.testing.assert_allclose(nls._expm_small(a), ref, rtol=1e-9,
                               atol=1e-12 * max(1.0, np.abs(ref).max()))
