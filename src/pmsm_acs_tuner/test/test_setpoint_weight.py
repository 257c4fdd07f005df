"""The setpoint weight b tuned with the gains (a two-degree-of-freedom PID): where it is tuned,
what it costs the margins (nothing), and what it buys on the paper's Tests on Table 1."""

from dataclasses import replace

import numpy as np
import pytest
from pmsm_acs_tuner.closed_loop import ClosedLoop, LoopSpec
from pmsm_acs_tuner.tuner import (
    specs_from_parameters,
    tune_setpoint_weight,
    tuner_from_parameters,
)
from pmsm_common.drive import DRIVE
from pmsm_common.paper_tests import NORMAL_LOAD, make_experiment

SPV = DRIVE.speed_per_volt
NUM = [x * SPV for x in DRIVE.model.num]
DEN = list(DRIVE.model.den)
# The LTI demo's PID Tests 1-3 [ms] before the commissioning work (bench_physical.LTI_BEFORE_MS)
BEFORE_MS = (56.21, 48.95, 50.15)


def _paper(**kw) -> dict:
    """The tuner's parameters on Table 1 with the paper's Tests 1-3 as scenarios (the load at
    the command, as the LTI plant has it)."""
    return {'target': 'pid', 'model.num': NUM, 'model.den': DEN, 'loop.ts': DRIVE.ts,
            'model.delay': float(DRIVE.timing.io_delay_s),
            'loop.reference': float(make_experiment(1, SPV).reference),
            'loop.load_time': 0.0, 'loop.load_torque': NORMAL_LOAD,
            'loop.volts_per_newton_metre': DRIVE.load_gain, **kw}


def test_auto_tunes_b_where_the_load_is_at_the_command():
    assert tune_setpoint_weight('auto', 0.7) and not tune_setpoint_weight('auto', 0.0)
    assert tune_setpoint_weight('true', 0.0) and not tune_setpoint_weight('false', 0.7)
    assert tune_setpoint_weight(True, 0.0) and not tune_setpoint_weight(False, 0.7)
    with pytest.raises(ValueError, match='auto, true, false'):
        tune_setpoint_weight('yes', 0.7)
    lti = specs_from_parameters(_paper())['loop']
    drive = specs_from_parameters(_paper(**{'loop.volts_per_newton_metre': 0.0}))['loop']
    assert lti.gain_names == ('kp', 'ki', 'kd', 'setpoint_weight')
    assert drive.gain_names == ('kp', 'ki', 'kd')
    # a three-line encoding given for the PID gets b's default line
    t = tuner_from_parameters(_paper(**{'encoding.points': [0, 1, -3]}))
    assert t.encoding.n_gains == 4 and t.encoding.points[-1] == 0


def test_b_reaches_the_law_and_leaves_the_margins_alone():
    spec = LoopSpec(reference=float(make_experiment(1, SPV).reference), horizon=0.3)
    tuned = ClosedLoop(NUM, DEN, replace(spec, tune_setpoint_weight=True))
    g = [0.03, 4.0, 2.4e-4]
    for b in (0.0, 0.3, 1.0):
        fixed = ClosedLoop(NUM, DEN, replace(spec, setpoint_weight=b))
        a = tuned.simulate(np.array([[*g, b]]), record=True)
        c = fixed.simulate(np.array([g]), record=True)
        assert np.array_equal(a.y, c.y) and np.array_equal(a.u, c.u)
    t = tuner_from_parameters(_paper())
    m0, m1 = t.margins([*g, 0.0]), t.margins([*g, 1.0])
    for k in ('gain_margin_db', 'phase_margin_deg', 'modulus_margin', 'max_pole_magnitude'):
        assert m0[k] == m1[k]
    assert t.at_search_edge([*g, 0.99999]) == []      # [0, 1] is b's whole range


def test_the_two_degree_of_freedom_tune_is_no_slower_than_before_in_any_test():
    """#25's line for the LTI demo: with b tuned, Tests 1-3 on the tuner's loop settle within
    5 % of what the demo gave before the commissioning work; with b fixed at 1 the optimum of
    the same objective trades Test 1 (about 114 ms) for Tests 2-3."""
    def tests_ms(t, r):
        g = np.array([[r.gains[k] for k in t.gain_names]])
        _, per = t.evaluate_scenarios(g)
        return [1e3 * float(wm['step'].settling_time[0]) for _, wm in per]

    two = tuner_from_parameters(_paper())
    r2 = two.tune(pareto=False)
    assert 0.0 <= r2.gains['setpoint_weight'] < 1.0
    assert r2.margins['meets_requirement']
    st2 = tests_ms(two, r2)
    assert all(s <= 1.05 * b for s, b in zip(st2, BEFORE_MS, strict=True)), st2
    # and it holds off its tune set: every held-out scenario settles (a 3 V step, the
    # perturbed plant's Tests 2-3 need more integral than the clamp about 0 gave with b < 1)
    held = r2.held_out['scenarios']
    assert set(held) >= {'step_3v', 'test2_perturbed'}
    assert all(row['settling_time'] is not None for row in held.values()), held
    one = tuner_from_parameters(_paper(**{'loop.tune_setpoint_weight': 'false'}))
    r1 = one.tune(pareto=False)
    st1 = tests_ms(one, r1)
    assert st1[0] > 1.05 * BEFORE_MS[0], st1
    assert r2.cost < r1.cost
