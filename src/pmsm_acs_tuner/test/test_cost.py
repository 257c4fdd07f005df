"""J1 of eq. (4) and the alternatives, including the degenerate cases."""

from __future__ import annotations

import numpy as np
import pytest
from pmsm_acs_tuner.cost import (
    CRITERIA,
    CostSpec,
    cost,
    criteria_cost,
    dominance,
    j1_paper,
    weighed,
)
from pmsm_acs_tuner.metrics import StepMetrics


def _m(rise, mp, ts, ess, iae=0.01, td=0.005):
    a = lambda v: np.atleast_1d(np.asarray(v, dtype=float))  # noqa: E731
    return StepMetrics(rise_time=a(rise), overshoot_percent=a(mp), settling_time=a(ts),
                       steady_state_error=a(ess), steady_state_error_percent=a(ess),
                       iae=a(iae), ise=a(iae), itae=a(iae), delay_time=a(td))


SPEC = CostSpec(c1=10.0, c2=0.1, c3=10.0, c4=1.0, t_rd=0.01, m_pd=1.0, t_sd=0.03, e_ssd=0.1,
                c_tie=1.0, c7=10.0, t_dd=0.01)


def test_delay_time_is_the_fifth_criterion():
    # a delay time beyond its target costs c7 per second, one within it nothing; the
    # published J1 of eq. (4) has no delay term and does not change
    on = _m(0.02, 5.0, 0.05, 0.3, td=0.01)
    late = _m(0.02, 5.0, 0.05, 0.3, td=0.03)
    assert cost(late, 1.0, SPEC)[0] - cost(on, 1.0, SPEC)[0] == pytest.approx(10.0 * 0.02)
    assert cost(_m(0.02, 5.0, 0.05, 0.3, td=0.0), 1.0, SPEC)[0] == cost(on, 1.0, SPEC)[0]
    assert j1_paper(late, SPEC)[0] == j1_paper(on, SPEC)[0]
    free = CostSpec(c7=0.0)
    assert cost(late, 1.0, free)[0] == cost(on, 1.0, free)[0]
    assert not weighed(free, 'delay_time') and weighed(SPEC, 'delay_time')


@pytest.mark.parametrize('row', [(0.02, 5.0, 0.05, 0.3, 0.2, 0.03), (0.005, 0.0, 0.02, 0.0,
                                                                     0.01, 0.002),
                                 (0.02, 1.0, np.inf, 0.3, 0.2, 0.03)])
def test_criteria_cost_is_the_tune_cost(row):
    """The verdict's cost of measured criteria is the tune's J, term for term."""
    rise, mp, ts, ess, iae, td = row
    m = _m(rise, mp, ts, ess, iae=iae, td=td)
    amp = 2.0
    got = criteria_cost({**m.row(0), 'steady_state_error_percent': ess}, amp, SPEC)
    assert got['cost'] == pytest.approx(cost(m, amp, SPEC)[0], rel=1e-12)
    assert got['settled'] == bool(np.isfinite(ts))
    if got['settled']:
        assert sum(got['terms'].values()) == pytest.approx(got['cost'])
    # None (not settled, as a result.json writes it) scores worst
    assert criteria_cost({**m.row(0), 'settling_time': None}, amp, SPEC)['cost'] == SPEC.worst
    # the error in signal units is read as a percentage of the step
    alt = {k: v for k, v in m.row(0).items() if k != 'steady_state_error_percent'}
    alt['steady_state_error'] = ess * amp / 100.0
    assert criteria_cost(alt, amp, SPEC)['cost'] == pytest.approx(got['cost'])


def test_dominance_over_the_criteria():
    a = {'rise_time': 0.01, 'overshoot_percent': 0.0, 'settling_time': 0.02,
         'steady_state_error_percent': 0.0, 'delay_time': 0.005}
    assert dominance(a, a) == 'equal'
    worse = {**a, 'settling_time': 0.03}
    assert dominance(a, worse) == 'a' and dominance(worse, a) == 'b'
    trade = {**worse, 'overshoot_percent': -1.0}
    assert dominance(a, trade) == 'neither'
    assert dominance(a, {**a, 'settling_time': None}) == 'a'
    assert [c.key for c in CRITERIA] == ['rise_time', 'overshoot_percent', 'settling_time',
                                         'steady_state_error_percent', 'delay_time']


def test_j1_terms_above_targets_match_the_published_denominator():
    m = _m(0.02, 5.0, 0.05, 0.3)
    d = 10 * 0.01 + 0.1 * 4.0 + 10 * 0.02 + 1.0 * 0.2
    assert cost(m, 1.0, SPEC)[0] == pytest.approx(d + 0.01)
    assert j1_paper(m, SPEC)[0] == pytest.approx(1.0 / d)


def test_beating_a_target_earns_nothing_and_cannot_cancel_another_miss():
    # Rise time far better than desired, overshoot worse: the published denominator
    # c1 (-0.009) + c2 (0.9) ... would be reduced by the good rise time; here it is not.
    good_rise = _m(0.001, 1.9, 0.02, 0.0)
    on_target = _m(0.01, 1.9, 0.02, 0.0)
    assert cost(good_rise, 1.0, SPEC)[0] == pytest.approx(cost(on_target, 1.0, SPEC)[0])


def test_all_targets_met_is_finite_and_ordered_by_iae():
    a = _m(0.005, 0.0, 0.02, 0.0, iae=0.02)
    b = _m(0.005, 0.0, 0.02, 0.0, iae=0.03)
    ca, cb = cost(a, 2.0, SPEC)[0], cost(b, 2.0, SPEC)[0]
    assert ca == pytest.approx(0.01) and cb == pytest.approx(0.015) and ca < cb
    # The published J1 is infinite or negative there; it is reported as inf.
    assert np.isinf(j1_paper(a, SPEC)[0])


def test_exactly_zero_denominator():
    m = _m(0.01, 1.0, 0.03, 0.1, iae=0.0)
    assert cost(m, 1.0, SPEC)[0] == 0.0
    assert np.isinf(j1_paper(m, SPEC)[0])


def test_unsettled_unstable_and_nan_score_worst():
    m = _m([0.01, np.inf, 0.01, 0.01], [1.0, 0.0, 1.0, np.nan], [np.inf, 0.1, 0.05, 0.05],
           [0.0, 0.0, 0.0, 0.0])
    c = cost(m, 1.0, SPEC)
    assert c[0] == SPEC.worst and c[1] == SPEC.worst and c[3] == SPEC.worst
    assert c[2] < SPEC.worst


def test_late_settling_counts_as_unsettled_with_a_horizon():
    m = _m(0.01, 1.0, [0.5, 0.95], 0.0)
    c = cost(m, 1.0, SPEC, horizon=1.0)
    assert c[0] < SPEC.worst and c[1] == SPEC.worst


@pytest.mark.parametrize('kind, expect', [('iae', 0.5), ('ise', 0.25), ('itae', 0.5)])
def test_integral_criteria_normalized_by_amplitude(kind, expect):
    m = _m(0.01, 0.0, 0.05, 0.0, iae=1.0)
    assert cost(m, 2.0, CostSpec(kind=kind))[0] == pytest.approx(expect)


@pytest.mark.parametrize('kw', [{'kind': 'foo'}, {'c1': -1.0}, {'worst': 0.0},
                                {'t_rd': float('nan')}, {'hold': 1.0}])
def test_bad_spec_refused(kw):
    with pytest.raises(ValueError):
        CostSpec(**kw)
