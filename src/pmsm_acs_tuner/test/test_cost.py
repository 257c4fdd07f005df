"""J1 of eq. (4) and the alternatives, including the degenerate cases."""

from __future__ import annotations

import numpy as np
import pytest
from pmsm_acs_tuner.cost import CostSpec, cost, j1_paper
from pmsm_acs_tuner.metrics import StepMetrics


def _m(rise, mp, ts, ess, iae=0.01):
    a = lambda v: np.atleast_1d(np.asarray(v, dtype=float))  # noqa: E731
    return StepMetrics(rise_time=a(rise), overshoot_percent=a(mp), settling_time=a(ts),
                       steady_state_error=a(ess), steady_state_error_percent=a(ess),
                       iae=a(iae), ise=a(iae), itae=a(iae))


SPEC = CostSpec(c1=10.0, c2=0.1, c3=10.0, c4=1.0, t_rd=0.01, m_pd=1.0, t_sd=0.03, e_ssd=0.1,
                c_tie=1.0)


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
