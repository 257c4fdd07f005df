"""Scenario cost of the tuner: scenarios, their combination, the margin requirement."""

import numpy as np
import pytest
from pmsm_acs_tuner.closed_loop import LoopSpec
from pmsm_acs_tuner.cost import CostSpec
from pmsm_acs_tuner.scenarios import (
    Scenario,
    ScenarioSet,
    from_experiment,
    held_out_scenarios,
    load_scenarios,
    paper_scenarios,
    resolve_scenarios,
)
from pmsm_acs_tuner.tuner import Tuner
from pmsm_common.drive import DRIVE
from pmsm_common.paper_tests import TESTS, make_experiment

NUM = [x * DRIVE.speed_per_volt for x in DRIVE.model.num]
DEN = list(DRIVE.model.den)
GAINS = np.array([[0.15, 4.0, 0.0009], [0.05, 1.0, 0.0], [0.3, 8.0, 0.002],
                  [0.02, 0.5, 0.0001], [0.9, 9.0, 0.0]])
NO_MARGINS = CostSpec(min_gain_margin_db=0.0, min_phase_margin_deg=0.0, min_modulus_margin=0.0)


@pytest.mark.parametrize('torque', [0.0, 1.0])
@pytest.mark.parametrize('combine', ['sum', 'worst'])
def test_one_scenario_set_cost_equals_single_run_cost(torque, combine):
    spec = LoopSpec(horizon=0.4, load_time=0.0 if torque else -1.0, load_torque=torque)
    single = Tuner(NUM, DEN, loop=spec, cost_spec=NO_MARGINS)
    sc = Scenario('step', ((0.0, spec.reference),), ((0.0, torque),), spec.horizon)
    multi = Tuner(NUM, DEN, loop=spec, cost_spec=NO_MARGINS,
                  scenarios=ScenarioSet((sc,), combine))
    c1, m1 = single.evaluate(GAINS)
    c2, m2 = multi.evaluate(GAINS)
    assert (c1 < NO_MARGINS.worst).any() and (c1 == NO_MARGINS.worst).any()
    np.testing.assert_array_equal(c2, c1)
    for k, v in m1.as_arrays().items():
        np.testing.assert_array_equal(getattr(m2, k), v)
    np.testing.assert_array_equal(multi.cost_fn(GAINS), single.cost_fn(GAINS))


def test_paper_set_is_the_experiments_tests():
    s = paper_scenarios(duration=3.0, t_step=1.5)
    for sc, t in zip(s.scenarios, TESTS, strict=True):
        exp = make_experiment(t)
        assert sc.r_final == exp.reference and sc.y0 == exp.y0 and sc.t_measure == exp.t_step
        r, d = sc.profile(1e-3)
        tt = np.arange(r.size) * 1e-3
        np.testing.assert_array_equal(r, exp.reference_at(tt))
        load = np.array([[seg[2] for seg in exp.segments if seg[0] <= x + 1e-12][-1]
                         for x in tt[::100]])
        np.testing.assert_allclose(-d[::100] / DRIVE.load_gain, load, rtol=1e-15)


def test_weighted_sum_and_worst_case_combine():
    tu = Tuner(NUM, DEN, cost_spec=NO_MARGINS, scenarios=paper_scenarios())
    c, per = tu.evaluate_scenarios(GAINS)
    cs = np.stack([p[0] for p in per])
    fine = (cs < NO_MARGINS.worst).all(axis=0)
    assert fine.any()
    np.testing.assert_allclose(c[fine], cs[:, fine].mean(axis=0), rtol=1e-12)
    assert np.all(c[~fine] == NO_MARGINS.worst)
    w = Tuner(NUM, DEN, cost_spec=NO_MARGINS, scenarios=paper_scenarios(combine='worst'))
    cw, _ = w.evaluate_scenarios(GAINS)
    np.testing.assert_array_equal(cw[fine], cs[:, fine].max(axis=0))


def test_disturbance_terms_count():
    sc = held_out_scenarios().scenarios[2]
    assert sc.t_disturbance is not None
    tu = Tuner(NUM, DEN, cost_spec=NO_MARGINS, scenarios=ScenarioSet((sc,)))
    c, per = tu.evaluate_scenarios(GAINS[:1])
    wm = per[0][1]
    assert wm['peak_deviation_percent'][0] > 0 and wm['recovery_time'][0] > 0
    off = Tuner(NUM, DEN, scenarios=ScenarioSet((sc,)),
                cost_spec=CostSpec(c5=0.0, c6=0.0, min_gain_margin_db=0.0,
                                   min_phase_margin_deg=0.0, min_modulus_margin=0.0))
    assert off.evaluate_scenarios(GAINS[:1])[0][0] < c[0]


def test_margin_violating_candidate_is_rejected():
    spec = CostSpec(min_gain_margin_db=6.0, min_phase_margin_deg=45.0, min_modulus_margin=0.0)
    tu = Tuner(NUM, DEN, cost_spec=spec, scenarios=paper_scenarios())
    free = Tuner(NUM, DEN, cost_spec=NO_MARGINS, scenarios=paper_scenarios())
    c_free = free.cost_fn(GAINS)
    c = tu.cost_fn(GAINS)
    pm = np.array([tu.margins(g)['phase_margin_deg'] for g in GAINS])
    gm = np.array([tu.margins(g)['gain_margin_db'] for g in GAINS])
    bad = (pm < 44.0) | (gm < 5.9)
    good = (pm > 46.0) & (gm > 6.1)
    # a settled candidate with too little margin: scored worst only because of it
    assert (bad & (c_free < spec.worst)).any()
    assert np.all(c[bad] >= spec.worst) and np.all(tu.margin_shortfall(GAINS)[bad] > 0)
    np.testing.assert_array_equal(c[good], c_free[good])


def test_modulus_margin_violating_candidate_is_rejected():
    spec = CostSpec(min_gain_margin_db=0.0, min_phase_margin_deg=0.0, min_modulus_margin=0.5)
    tu = Tuner(NUM, DEN, cost_spec=spec, scenarios=paper_scenarios())
    free = Tuner(NUM, DEN, cost_spec=NO_MARGINS, scenarios=paper_scenarios())
    c_free, c = free.cost_fn(GAINS), tu.cost_fn(GAINS)
    mm = np.array([tu.margins(g)['modulus_margin'] for g in GAINS])
    bad, good = mm < 0.49, mm > 0.51
    assert (bad & (c_free < spec.worst)).any() and good.any()
    assert np.all(c[bad] >= spec.worst) and np.all(tu.margin_shortfall(GAINS)[bad] > 0)
    np.testing.assert_array_equal(c[good], c_free[good])


def test_scenario_file(tmp_path):
    f = tmp_path / 's.yaml'
    f.write_text('combine: worst\nscenarios:\n  - paper: 2\n    t_step: 0.5\n    duration: 1.0\n'
                 '  - name: mine\n    duration: 0.5\n    reference: [[0.0, 40.0]]\n'
                 '    load: [[0.0, 0.0], [0.25, 0.5]]\n    model: {k: 0.9}\n    weight: 2\n')
    s = load_scenarios(f)
    assert s.combine == 'worst' and [x.name for x in s.scenarios] == ['test2', 'mine']
    assert s.scenarios[0] == from_experiment(make_experiment(2, duration=1.0, t_step=0.5))
    assert s.scenarios[1].k == 0.9 and s.scenarios[1].weight == 2.0
    assert resolve_scenarios(str(f)) == s
    assert resolve_scenarios('paper') == paper_scenarios()
    assert resolve_scenarios('none') is None


@pytest.mark.parametrize('text, msg', [
    ('scenarios: 3\n', 'needs a "scenarios:" list'),
    ('scenarios:\n  - name: a\n', 'needs a reference'),
    ('scenarios:\n  - name: a\n    reference: [[0.1, 3.0]]\n', 'first pair must be at t = 0'),
    ('scenarios:\n  - name: a\n    reference: [[0, 3.0]]\n    weight: -1\n', 'weight'),
    ('scenarios:\n  - paper: 4\n', 'unknown test'),
    ('scenarios:\n  - name: a\n    reference: [[0, 3.0]]\n    color: red\n', 'unknown key'),
    ('combine: best\nscenarios:\n  - paper: 1\n', 'combine must be one of'),
    (':\n  - [', 'cannot read'),
])
def test_bad_scenario_file_is_one_line_error(tmp_path, text, msg):
    f = tmp_path / 'bad.yaml'
    f.write_text(text)
    with pytest.raises(ValueError, match=msg) as exc:
        load_scenarios(f)
    assert '\n' not in str(exc.value)


def test_bad_scenario_name():
    with pytest.raises(ValueError, match='neither a set'):
        resolve_scenarios('no_such_file.yaml')


def test_fuzzy_output_scaling_reaches_the_law():
    from pmsm_controller.speed_controller import SpeedController

    tu = Tuner(NUM, DEN, target='fstpid', cost_spec=NO_MARGINS, scenarios=paper_scenarios())
    assert tu.gain_names[-3:] == ('kp1_scale', 'ki1_scale', 'kd1_scale')
    base = [0.05, 2.0, 2e-4, 0.03, 1e-3]
    g = np.array([base + [1.0, 1.0, 1.0], base + [0.3, 1.0, 1.0], base + [1.0, 0.3, 1.0],
                  base + [1.0, 1.0, 0.3]])
    y = tu._scenario_loop(tu.scenarios.scenarios[1]).simulate(g, record=True).y
    for i in (1, 2, 3):          # each scaling changes the response
        assert np.max(np.abs(y[i] - y[0])) > 1e-3
    c, _ = tu.evaluate_scenarios(g)
    assert len(set(c.tolist())) == 4
    # the controller node's law takes the same parameters: its multipliers are 1 + s (m - 1)
    out = []
    for s in (1.0, 0.4):
        ctl = SpeedController({'mode': 'fstpid', 'kp': 0.05, 'ki': 2.0, 'kd': 2e-4,
                               'ke': 0.03, 'kde': 1e-3, 'kp1_scale': s, 'ki1_scale': s,
                               'kd1_scale': s})
        ctl.on_reference(40.0)
        ctl.on_sample(0.0, 0.0, 0.0)
        ctl.on_sample(1e-3, 5.0, 1e-3)
        t = ctl.last_terms
        out.append(np.array([t.kp1, t.ki1, t.kd1]))
    np.testing.assert_allclose(out[1], 1.0 + 0.4 * (out[0] - 1.0), rtol=1e-12)
    assert np.any(np.abs(out[0] - 1.0) > 1e-3)


@pytest.mark.parametrize('bad', [1.5, -0.1])
def test_fuzzy_output_scaling_is_validated(bad):
    from pmsm_controller.speed_controller import check_settings

    assert 'kp1_scale' in check_settings({'kp1_scale': bad})
    assert check_settings({'kp1_scale': 0.0, 'ki1_scale': 0.0, 'kd1_scale': 0.0}) is None


def test_fstpid_with_scales_zero_costs_what_the_pid_costs():
    """On the tuner's closed loops too: FSTOPID with its output scales at 0 is the PID (every
    scenario's trace and the combined cost equal, bit for bit, margins and all)."""
    pid = Tuner(NUM, DEN, scenarios=paper_scenarios())
    fz = Tuner(NUM, DEN, target='fstpid', scenarios=paper_scenarios())
    g = GAINS[:4]
    gf = np.hstack([g, np.tile([0.03, 1e-3, 0.0, 0.0, 0.0], (g.shape[0], 1))])
    np.testing.assert_array_equal(fz.cost_fn(gf), pid.cost_fn(g))
    for sc in pid.scenarios.scenarios:
        y_pid = pid._scenario_loop(sc).simulate(g, record=True).y
        y_fz = fz._scenario_loop(sc).simulate(gf, record=True).y
        np.testing.assert_array_equal(y_fz, y_pid)
    for a, b in zip(g, gf, strict=True):
        assert fz.margins(b) == pid.margins(a)


@pytest.mark.parametrize('seed', [0, 3])
def test_fstpid_tune_is_never_worse_than_the_pid_tune(seed):
    """The FSTOPID tune starts from the best PID of the same settings (scales 0), so on the
    cost both minimize it is never worse."""
    from pmsm_acs_tuner.acs import AcsParams

    acs = AcsParams(ants=8, iterations=4, seed=seed)
    pid = Tuner(NUM, DEN, acs=acs, scenarios=paper_scenarios()).tune(pareto=False)
    fz = Tuner(NUM, DEN, target='fstpid', acs=acs, scenarios=paper_scenarios())
    r = fz.tune(pareto=False)
    assert r.seed['from'] == 'pid' and r.seed['cost'] == pid.cost
    assert {k: r.seed['gains'][k] for k in pid.gains} == pid.gains
    assert [r.seed['gains'][f'{o}1_scale'] for o in ('kp', 'ki', 'kd')] == [0.0] * 3
    assert r.cost <= pid.cost
    assert r.evaluations == acs.ants * acs.iterations     # the PID's are its own
    assert r.to_dict()['seed'] == r.seed
    off = Tuner(NUM, DEN, target='fstpid', acs=acs, scenarios=paper_scenarios(),
                seed_from_pid=False)
    assert off.pid_seed() != {} and not off.seed_from_pid


def _objectives(tuner, g):
    _c, per = tuner.evaluate_scenarios(np.atleast_2d(g))
    ts = max(float(wm['step'].settling_time[0]) for _, wm in per)
    iae = sum(float(wm['step'].iae[0]) + float(wm.get('disturbance_iae', [0.0])[0])
              for _, wm in per)
    return ts, iae


def test_pareto_front_of_an_archive():
    t = Tuner(NUM, DEN, cost_spec=NO_MARGINS, scenarios=paper_scenarios(duration=0.6,
                                                                        t_step=0.3))
    costs = t.evaluate(GAINS)[0]
    assert (costs == NO_MARGINS.worst).any() and (costs < NO_MARGINS.worst).sum() >= 2
    # duplicates count once; failing candidates never enter
    archive = np.vstack([GAINS, GAINS[:2]])
    p = t.pareto_front(archive, np.concatenate([costs, costs[:2]]), chosen=GAINS[0])
    passing = GAINS[costs < NO_MARGINS.worst]
    assert p['candidates'] == len(passing)
    assert p['objectives'] == ['settling_time_max', 'iae_sum']
    pts = {tuple(g): _objectives(t, g) for g in passing}
    front = [(q['settling_time_max'], q['iae_sum']) for q in p['front']]
    assert front == sorted(front)
    for q in p['front']:
        g = tuple(q['gains'][k] for k in t.gain_names)
        ts, iae = pts[g]
        assert q['settling_time_max'] == pytest.approx(ts) and q['iae_sum'] == pytest.approx(iae)
        # nothing in the archive dominates a front point ...
        assert not any(a <= ts and b <= iae and (a, b) != (ts, iae) for a, b in pts.values())
    # ... and every passing candidate off the front is dominated by a front point
    for ts, iae in pts.values():
        if (ts, iae) not in front:
            assert any(a <= ts and b <= iae for a, b in front)
    assert p['chosen']['cost'] == pytest.approx(costs[0])


def test_tune_carries_the_front_of_its_archive():
    from pmsm_acs_tuner.acs import AcsParams

    sset = paper_scenarios(duration=0.6, t_step=0.3)
    t = Tuner(NUM, DEN, acs=AcsParams(ants=20, iterations=20, seed=3), scenarios=sset)
    r = t.tune()
    p = r.to_dict()['pareto']
    assert p['front'] and p['candidates'] >= len(p['front'])
    assert all(q['cost'] < t.cost_spec.worst for q in p['front'])
    assert p['chosen']['cost'] == pytest.approx(r.cost)
    assert p['chosen']['gains'] == r.gains
    assert 'pareto' not in t.tune(pareto=False).to_dict()
    plain = Tuner(NUM, DEN, cost_spec=NO_MARGINS, acs=AcsParams(ants=8, iterations=6, seed=3))
    assert 'pareto' not in plain.tune().to_dict()


def test_uncertainty_suffix_adds_the_perturbed_plants():
    base = resolve_scenarios('paper')
    s = resolve_scenarios('paper+uncertainty', combine='worst')
    assert len(s) == 3 * len(base) and s.combine == 'worst'
    ks = sorted({sc.k for sc in s.scenarios})
    assert ks == pytest.approx([0.8, 1.0, 1.2])
    t = Tuner(NUM, DEN, cost_spec=NO_MARGINS, scenarios=s)
    c, per = t.evaluate_scenarios(GAINS[:1])
    assert len(per) == 9 and np.isfinite(c).all()
    with pytest.raises(ValueError, match='no set'):
        resolve_scenarios('none+uncertainty')
