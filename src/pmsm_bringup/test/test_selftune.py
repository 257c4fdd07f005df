"""Where self-tuning should pay (pmsm_bringup.experiments.selftune): the inertia and load
scenario sets, the held-out split, the physical judge, and a small trial end to end."""

from __future__ import annotations

import numpy as np
import pytest
from pmsm_acs_tuner.acs import AcsParams
from pmsm_bringup.experiments import selftune
from pmsm_common.paper_tests import NORMAL_LOAD


def test_the_sets_split_inertia_and_load_in_a_checkerboard():
    tune, held = set(selftune.TUNE_SET), set(selftune.HELD_OUT_SET)
    assert not tune & held
    for i in (0, 1):
        assert {p[i] for p in tune} == {p[i] for p in held}      # every value on both sides
    assert {p[0] for p in tune} == set(selftune.INERTIA) == {0.5, 2.0, 4.0}
    assert max(selftune.LOAD_STEPS) == NORMAL_LOAD == 1.0       # the rated 1 N m (Table 3)
    s = selftune.scenario_set(selftune.TUNE_SET, 'lti')
    assert [sc.name for sc in s.scenarios] == ['j0.5_load0.5', 'j2_load1', 'j4_load0.5']
    for sc, (m, tl) in zip(s.scenarios, selftune.TUNE_SET, strict=True):
        assert (sc.k, sc.b, sc.c) == (1 / m, 1 / m, 1 / m)       # inertia x m: k, b, c / m
        assert sc.load == ((0.0, 0.0), (selftune.T_LOAD, tl))
        assert sc.t_disturbance == selftune.T_LOAD
    with pytest.raises(ValueError, match='plant'):
        selftune.scenario_set(selftune.TUNE_SET, 'hydraulic')
    # the Pareto verdict reads the paper's five criteria and the two of the load step
    from pmsm_acs_tuner.cost import CRITERIA

    assert selftune.PARETO_KEYS[:5] == tuple(c.key for c in CRITERIA)


def test_physical_scenarios_carry_the_drive_at_their_inertia():
    from pmsm_daq_bridge.physical import load_physical_drive

    s = selftune.scenario_set(((0.5, 1.0), (4.0, 1.0)), 'physical')
    base = load_physical_drive().inertia
    for sc, m in zip(s.scenarios, (0.5, 4.0), strict=True):
        assert sc.nominal and sc.system is not None
        assert selftune._drive(m).inertia == pytest.approx(m * base)
    # more inertia: a slower small-signal loop (its slowest pole nearer the origin)
    p = [min(abs(np.real(sc.system.zpk().poles))) for sc in s.scenarios]
    assert p[1] < p[0]


def test_the_physical_judge_runs_the_law_on_the_drive():
    """FSTOPID with its output scales at 0 is the PID on the nonlinear drive too; the same
    gains settle the light drive and not the heavy one (whose cost is then the worst)."""
    held = selftune.scenario_set(((0.5, 1.0), (4.0, 1.0)), 'physical')
    pid = {'kp': 0.02, 'ki': 1.0, 'kd': 0.0}
    a = selftune.judge_physical(pid, 'pid', held)
    b = selftune.judge_physical({**pid, 'ke': 0.02, 'kde': 1e-3, 'kp1_scale': 0.0,
                                 'ki1_scale': 0.0, 'kd1_scale': 0.0}, 'fstpid', held)
    assert a == b
    rows = a['scenarios']
    assert set(rows) == {'j0.5_load1', 'j4_load1'}
    assert rows['j0.5_load1']['settling_time'] < 0.5 < rows['j4_load1']['settling_time']
    assert rows['j0.5_load1']['peak_deviation_percent'] > 0
    assert rows['j0.5_load1']['cost'] < a['cost'] == rows['j4_load1']['cost'] == 1e6
    fz = selftune.judge_physical({**pid, 'ke': 0.02, 'kde': 1e-3, 'kp1_scale': 1.0,
                                  'ki1_scale': 1.0, 'kd1_scale': 1.0}, 'fstpid', held)
    assert fz['scenarios'] != rows


def test_a_small_trial_on_the_lti_plant():
    res = selftune.run_trial('lti', acs=AcsParams(ants=8, iterations=5, seed=1), threads=1)
    t = res['tunes']
    assert set(t) == {'pid_acs', 'fstpid_acs', 'pid_de', 'fstpid_de'}
    # FSTOPID seeded from this PID: never worse on the set both were tuned on
    assert t['fstpid_acs']['cost'] <= t['pid_acs']['cost']
    assert t['fstpid_acs']['seed']['cost'] == t['pid_acs']['cost']
    v = res['verdicts']['acs']
    ho_f, ho_p = t['fstpid_acs']['held_out'], t['pid_acs']['held_out']
    assert v['cost'] == [ho_f['cost'], ho_p['cost']]
    assert v['ratio'] == pytest.approx(ho_f['cost'] / ho_p['cost'])
    assert set(ho_f['scenarios']) == {'j0.5_load1', 'j2_load0.5', 'j4_load1'}
    for n, c in v['scenarios'].items():
        assert c['fstpid_lower'] == (ho_f['scenarios'][n]['cost'] < ho_p['scenarios'][n]['cost'])
        assert c['pareto'] in ('a', 'b', 'equal', 'neither')
    # the report's text of it says where FSTOPID wins and where not
    from pmsm_bringup.experiments.report.selftune import write_trials

    lines = []
    write_trials(lines.append, [res])
    text = '\n'.join(lines)
    assert 'Where the fuzzy self-tuner beats the fixed PID (ACS, lti)' in text
    assert '| j4_load1 |' in text
