"""Report, time-optimal bound, margins and experiment definitions (pure cores, no ROS)."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pmsm_bringup.experiments import Trace, experiment_metrics, make_experiment, report
from pmsm_bringup.experiments import time_optimal as timeopt
from pmsm_bringup.experiments.phases import new_run_dir
from pmsm_common.drive import DRIVE

from pmsm_bringup import experiments

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / 'pmsm_bags' / 'test'))
from bagkit import parameters_bag  # noqa: E402

SPV = DRIVE.speed_per_volt
NUM, DEN = DRIVE.model_rad()
PMSM = [sys.executable, '-m', 'pmsm_bringup.cli']


# -- experiments ---------------------------------------------------------------------------
def test_tests_as_in_the_paper():
    e1, e2, e3 = (make_experiment(n) for n in (1, 2, 3))
    assert e1.segments == ((0.0, 2 * SPV, experiments.NORMAL_LOAD),)
    assert e1.t_step == 0.0 and e1.y0 == 0.0
    assert e2.reference == pytest.approx(2.5 * SPV) and e2.t_step == 1.5
    assert e2.segments[-1][2] < e2.segments[0][2]          # load falls
    assert e3.reference == pytest.approx(1.5 * SPV)
    assert e3.segments[-1][2] > e3.segments[0][2]          # load rises
    assert e2.reference_at([1.0, 1.5, 2.9]).tolist() == [2 * SPV, 2.5 * SPV, 2.5 * SPV]


@pytest.mark.parametrize('bad', [0, 4, -1, 2.5])
def test_unknown_test_refused(bad):
    with pytest.raises(ValueError, match='unknown test'):
        make_experiment(bad)


def test_metrics_after_the_last_step():
    exp = make_experiment(2)
    t = np.arange(3000) * 1e-3
    tau = 0.02
    y = np.where(t < 1.5, exp.y0,
                 exp.reference - (exp.reference - exp.y0) * np.exp(-(t - 1.5) / tau))
    m = experiment_metrics(exp, t, y)
    # first-order step: 10-90 % rise tau ln 9, 2 % settling tau ln 50, IAE = A tau
    assert m['rise_time'] == pytest.approx(tau * math.log(9), rel=2e-2)
    assert m['settling_time'] == pytest.approx(tau * math.log(50), rel=2e-2)
    assert m['overshoot_percent'] == 0.0
    assert m['iae'] == pytest.approx((exp.reference - exp.y0) * tau, rel=3e-2)
    assert m['steady_state_error'] < 1e-9
    assert m['samples'] == 1500


def test_never_settling_is_none():
    exp = make_experiment(1)
    t = np.arange(3000) * 1e-3
    y = exp.reference * (1 + 0.1 * np.sin(50 * t))
    assert experiment_metrics(exp, t, y)['settling_time'] is None


def test_trace_round_trip(tmp_path):
    t = np.arange(5) * 1e-3
    tr = Trace(t, t * 2, t * 3, t * 4, t * 5, {'kp_eff': t * 6})
    tr.to_npz(tmp_path / 'x.npz')
    back = Trace.from_npz(tmp_path / 'x.npz')
    np.testing.assert_array_equal(back.u, tr.u)
    np.testing.assert_array_equal(back.state['kp_eff'], tr.state['kp_eff'])


# -- time-optimal bound ------------------------------------------------------------------
def test_timeopt_first_order_closed_form():
    """G = K / (tau s + 1), u <= u_max: full drive until y enters the band, then hold.
    Minimum time t* = -tau ln(1 - (r - b) / (K u_max)); the ZOH LP finds it to one sample."""
    k, tau, ts, r = 10.0, 0.05, 1e-3, 20.0
    res = timeopt.time_optimal_settling([k], [tau, 1.0], ts, r, 0.0, (0.0, 5.0), band=0.02)
    t_star = -tau * math.log(1 - (r - 0.02 * r) / (k * 5.0))
    assert abs(res.settling_time - t_star) <= ts + 1e-12
    assert np.all(res.u >= -1e-9) and np.all(res.u <= 5.0 + 1e-9)
    n = int(round(res.settling_time / ts))
    assert np.all(np.abs(res.y[n:] - r) <= 0.02 * r + 1e-6)


def test_timeopt_is_a_lower_bound_of_a_pid():
    from pmsm_acs_tuner.metrics import step_metrics
    from pmsm_identification.lti import discretize

    res = timeopt.time_optimal_settling(NUM, DEN, 1e-3, 2 * SPV, 0.0)
    assert 0 < res.settling_time < 0.05
    # a PI loop on the same model, simulated with saturation, settles no faster
    m = discretize(NUM, DEN, 1e-3)
    x = m.initial_state(1)
    i, ys = 0.0, []
    for _ in range(1500):
        y = float(m.output(x, 0.0)[0])
        e = 2 * SPV - y
        u = min(max(0.05 * e + i, 0.0), 5.0)
        i += 1.0 * e * 1e-3
        ys.append(y)
        _, x = m.step(x, np.array([u]))
    st = step_metrics(np.array(ys), 2 * SPV, 1e-3).settling_time[0]
    assert st >= res.settling_time


def test_timeopt_unreachable_reference_is_inf():
    res = timeopt.time_optimal_settling(NUM, DEN, 1e-3, 200 * SPV, 0.0, t_max=0.1)
    assert math.isinf(res.settling_time)


def test_timeopt_bad_input():
    with pytest.raises(ValueError):
        timeopt.time_optimal_settling(NUM, DEN, 1e-3, 1.0, 1.0)
    with pytest.raises(ValueError):
        timeopt.time_optimal_settling(NUM, DEN, 1e-3, 1.0, 0.0, u_limits=(5.0, 0.0))


# -- margins -------------------------------------------------------------------------------
def test_paper_gains_unstable_at_1khz_but_stable_continuous():
    kp, ki, kd = (report.TABLE2[k] / SPV for k in ('kp', 'ki', 'kd'))
    la = report.loop_analysis(NUM, DEN, kp, ki, kd, 1e-3, 0.002)
    assert not la['stable'] and la['max_pole_magnitude'] > 1.5
    assert np.all(report.continuous_poles(NUM, DEN, kp, ki, kd).real < 0)


def test_small_pi_loop_has_positive_margins():
    la = report.loop_analysis(NUM, DEN, 0.05, 1.0, 0.0, 1e-3, 0.002)
    assert la['stable'] and la['gain_margin_db'] > 0 and la['phase_margin_deg'] > 0


def test_margins_command(tmp_path):
    p = subprocess.run([*PMSM, 'margins', '--paper', '--json'], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 1, p.stderr
    out = json.loads(p.stdout)
    assert out['continuous_stable'] is True and out['stable'] is False
    p = subprocess.run([*PMSM, 'margins', '--gains', '1,2'], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2 and 'Traceback' not in p.stderr


# -- the report ----------------------------------------------------------------------------
GAINS = {'kp': 0.02, 'ki': 0.9, 'kd': 0.0001}
CONTROLLER = {'mode': 'pid', **GAINS, 'ke': 0.05, 'kde': 0.002, 'rate_hz': 1000.0,
              'd_filter_tau': 0.002, 'u_min': 0.0, 'u_max': 5.0}


def _fake_run(tmp_path: Path, pid_settles_faster: bool, controller: dict | None = None,
              bags: bool = True) -> Path:
    """A run folder with simulated first-order traces (no ROS); each experiment's bag holds
    only the controller's parameters (``controller``, as a recorder's snapshot)."""
    run = tmp_path / 'run'
    run.mkdir()
    (run / 'run.json').write_text(json.dumps({'clock': 'lockstep', 'speed_per_volt': SPV,
                                              'phases': {'identify': 1.0}, 'seconds': 3}))
    (run / 'identify.json').write_text(json.dumps({
        'best': 'p2', 'num': [2.15e4 * SPV], 'den': [1.0, 91.0, 22000.0],
        'mean_fit_percent': {'p2': 99.7}, 'explanation': 'p2 chosen'}))
    hist = [{'iteration': i, 'best_cost': 10.0 / (i + 1)} for i in range(5)]
    (run / 'tune_pid.json').write_text(json.dumps({
        'gains': GAINS, 'cost': 1.5, 'evaluations': 100,
        'seconds': 0.5, 'history': hist}))
    taus = {'pid': 0.03, 'fstpid': 0.02} if not pid_settles_faster else \
        {'pid': 0.02, 'fstpid': 0.03}
    for n in (1, 2, 3):
        exp = make_experiment(n)
        t = np.arange(3000) * 1e-3
        for v, tau in taus.items():
            y = np.where(t < exp.t_step, exp.y0, exp.reference - (exp.reference - exp.y0)
                         * np.exp(-(t - exp.t_step) / tau))
            d = run / 'experiments' / f'test{n}_{v}'
            d.mkdir(parents=True)
            Trace(t, y, exp.reference_at(t), np.full_like(t, 2.5), np.ones_like(t)).to_npz(
                d / 'trace.npz')
            m = experiment_metrics(exp, t, y)
            (d / 'result.json').write_text(json.dumps({'metrics': m, 'test': n}))
            if bags:
                params = {**(controller or CONTROLLER), 'mode': v}
                parameters_bag(d / 'bag', '/pmsm/fstpid_controller', params)
    return run


@pytest.mark.parametrize('fuzzy_wins', [True, False])
def test_report_marks_and_checks_the_claim(tmp_path, fuzzy_wins):
    run = _fake_run(tmp_path, pid_settles_faster=not fuzzy_wins)
    path = report.write_report(run, timeopt=fuzzy_wins)
    text = path.read_text()
    for head in ('## 1. Identified model', '## 2. ACS tuning', '## 3. Gain and phase margins',
                 '## 4. Tests 1-3', "## 5. The paper's claim"):
        assert head in text
    assert '| b | 91 | 92 |' in text                        # vs Table 1
    assert ('Time-optimal settling bound' in text) == fuzzy_wins
    for n in (1, 2, 3):
        assert (run / 'figures' / f'test{n}_speed.png').stat().st_size > 1000
        assert (run / 'figures' / f'test{n}_u.png').stat().st_size > 1000
    assert (run / 'figures' / 'acs_convergence.png').exists()
    assert (run / 'figures' / 'time_optimal.png').exists() == fuzzy_wins
    # the fake runs: first-order responses, tau 20 vs 30 ms: the faster one is better in
    # rise, settling and delay time, both have no overshoot; so it has the lower J (the
    # tune's cost on the test), Pareto-dominates, and the claim is met exactly when FSTOPID
    # is the faster one
    claim = text[text.index("## 5. The paper's claim"):]
    assert claim.count('**met**') == (3 if fuzzy_wins else 0)
    assert claim.count('**not met**') == (0 if fuzzy_wins else 3)
    assert claim.count('it dominates the ACS-PID' if fuzzy_wins
                       else 'it is dominated by the ACS-PID') == 3
    assert claim.count(': **FSTOPID (default Ke, Kde)** lower by' if fuzzy_wins
                       else ': **ACS-PID** lower by') == 3
    assert ("FSTOPID (default Ke, Kde): the paper's claim met in test(s) "
            + ('1, 2, 3' if fuzzy_wins else 'none') + ' of 1, 2, 3') in claim
    # every criterion of the paper with its weight in J; what the tune does not weigh says so
    for row in ('| rise time [ms] | c1 10 beyond 10 ms |',
                '| delay time [ms] | c7 10 beyond 10 ms |',
                '| error removal (1 %) [ms] | not weighed by the tune |'):
        assert row in claim
    assert 'removes the steady-state error faster' in claim
    # a failed claim on a criterion the tune does not weigh says so
    assert ('not better in settling time, error removal (1 %) (not weighed by the tune)'
            in claim) != fuzzy_wins


def test_report_shows_the_fronts_and_the_held_out_verdict(tmp_path):
    run = _fake_run(tmp_path, pid_settles_faster=False)

    def tune(gains, st, iae):
        front = [{'gains': gains, 'cost': 1.0, 'settling_time_max': st, 'iae_sum': iae},
                 {'gains': gains, 'cost': 1.2, 'settling_time_max': st * 1.5,
                  'iae_sum': iae * 0.8}]
        held = {'step_3v': {'cost': 1.0, 'settling_time': st, 'iae': iae,
                            'overshoot_percent': 1.0},
                'load_step': {'cost': 1.0, 'settling_time': None, 'iae': iae,
                              'overshoot_percent': 0.0}}
        return {'gains': gains, 'cost': 1.0, 'evaluations': 1000, 'seconds': 0.5,
                'margins': {'gain_margin_db': 12.0, 'phase_margin_deg': 60.0},
                'scenarios': {'set': 'paper', 'combine': 'sum', 'cost': 1.0,
                              'scenarios': {'test1': held['step_3v']}},
                'held_out': {'set': 'held_out', 'cost': 2.0, 'scenarios': held},
                'pareto': {'objectives': ['settling_time_max', 'iae_sum'], 'candidates': 50,
                           'front': front, 'chosen': front[0]}}

    (run / 'tune_pid.json').write_text(json.dumps(tune(GAINS, 0.05, 1.0)))
    (run / 'tune_fstpid.json').write_text(json.dumps(
        tune({**GAINS, 'ke': 0.05, 'kde': 0.002}, 0.04, 1.2)))
    text = report.write_report(run).read_text()
    assert (run / 'figures' / 'acs_pareto.png').stat().st_size > 1000
    assert '| ACS-PID | 50 | 2 | 50.0 / 1 |' in text
    assert 'On the held-out scenarios' in text
    # J equal (1 / 1): a tie on the tune's objective; on the criteria FSTOPID settles sooner
    # with the same overshoot: it dominates
    assert '| step_3v | 1 / 1 | 40 / 50 | n/a / n/a | 1 / 1 | tie | FSTOPID dominates |' in text
    assert 'lower J on 0 and Pareto-dominates on 1 of 2 held-out scenarios' in text


def test_report_reads_the_recorded_rate_filter_and_gains(tmp_path):
    ctl = {**CONTROLLER, 'rate_hz': 500.0, 'd_filter_tau': 0.001, 'kp': 0.03, 'u_max': 4.0}
    run = _fake_run(tmp_path, pid_settles_faster=False, controller=ctl)
    assert report.recorded_controllers(run)['test2_pid'] == {**ctl, 'mode': 'pid'}
    text = report.write_report(run).read_text()
    assert 'Discrete loop at 500 Hz' in text and 'derivative filter of 1 ms' in text
    assert 'kp = 0.03' in text and 'differ from the tuner' in text
    la = report.loop_analysis([2.15e4 * SPV], [1.0, 91.0, 22000.0], 0.03, 0.9, 0.0001,
                              1 / 500, 0.001)
    assert f'{la["max_pole_magnitude"]:.4f}' in text
    assert 'Time-optimal settling bound under 0..4 V at 500 Hz' in text
    assert '| test1_fstpid | fstpid | 0.03 |' in text


def test_report_without_recorded_parameters_assumes_nothing(tmp_path):
    run = _fake_run(tmp_path, pid_settles_faster=False, bags=False)
    text = report.write_report(run).read_text()
    assert 'Needs both the model and the controller\'s parameters recorded' in text
    assert 'No controller parameters recorded' in text
    assert 'Discrete loop at' not in text and 'Time-optimal settling bound' not in text


def test_report_of_an_empty_run_says_what_is_missing(tmp_path):
    run = tmp_path / 'empty'
    run.mkdir()
    text = report.write_report(run).read_text()
    assert 'No identification result' in text and 'No tuning result' in text


def test_report_command_bad_folder(tmp_path):
    p = subprocess.run([*PMSM, 'report', str(tmp_path / 'nope')], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 2 and 'no such run folder' in p.stderr


def test_run_folders_never_overwritten(tmp_path):
    a, b = new_run_dir(tmp_path), new_run_dir(tmp_path)
    assert a != b and a.is_dir() and b.is_dir()


def test_measured_rate_from_stamps_and_the_mismatch_line():
    from pmsm_bringup.experiments.report import measured_rate_hz
    from pmsm_bringup.experiments.report.markdown import recorded_table

    rng = np.random.default_rng(0)
    t = np.cumsum(0.01 + rng.uniform(-1e-3, 1e-3, 500))
    assert measured_rate_hz(t) == pytest.approx(100.0, rel=0.03)
    assert measured_rate_hz([0.0]) is None

    class Tr:
        def __init__(self, t):
            self.t = t

    lines = []
    rec = {'test1_pid': {'mode': 'pid', 'rate_hz': 1000.0},
           'test2_pid': {'mode': 'pid', 'rate_hz': 100.0}}
    recorded_table(lines.append, rec, {'test1_pid': (None, Tr(t)), 'test2_pid': (None, Tr(t))})
    text = '\n'.join(lines)
    assert 'measured rate [Hz]' in text
    assert 'Rate mismatch:** test1_pid ran at 98' in text and 'test2_pid ran' not in text


def test_report_margins_at_the_runs_rate_and_io_delay(tmp_path):
    ctl = {**CONTROLLER, 'rate_hz': 100.0, 'kp': 0.005, 'ki': 1.0, 'kd': 3e-5}
    run = _fake_run(tmp_path, pid_settles_faster=False, controller=ctl)
    meta = json.loads((run / 'run.json').read_text())
    num, den = [2.15e4 * SPV], [1.0, 91.0, 22000.0]
    for delay in (0.002, 0.0):
        prof = {'name': 'rig', 'rate_hz': 100.0, 'io_delay_ms': delay * 1e3}
        (run / 'run.json').write_text(json.dumps({**meta, 'profile': prof}))
        text = report.write_report(run).read_text()
        assert f'Discrete loop at 100 Hz with {delay * 1e3:g} ms I/O delay' in text
        la = report.loop_analysis(num, den, 0.005, 1.0, 3e-5, 0.01, CONTROLLER['d_filter_tau'],
                                  delay)
        assert f'{la["max_pole_magnitude"]:.4f}' in text
    # the same function as the tuner's check
    from pmsm_acs_tuner.margins import pid_loop_analysis
    assert la == pid_loop_analysis(num, den, 0.005, 1.0, 3e-5, 0.01,
                                   CONTROLLER['d_filter_tau'], 0.0)
    # a profile named without its delay: the packaged profile's
    (run / 'run.json').write_text(json.dumps({**meta, 'profile': {'name': 'usb6008'}}))
    assert report.run_io_delay(json.loads((run / 'run.json').read_text())) == 0.002
    assert 'with 2 ms I/O delay' in report.write_report(run).read_text()


def test_margins_command_takes_the_io_delay():
    base = ['margins', '--gains', '0.005,1,3e-5', '--rate', '100', '--json']
    r0, r2 = (subprocess.run([*PMSM, *base, '--io-delay', d], capture_output=True, text=True,
                             timeout=120) for d in ('0', '0.002'))
    a, b = json.loads(r0.stdout), json.loads(r2.stdout)
    assert a['io_delay'] == 0.0 and b['io_delay'] == 0.002
    assert b['phase_margin_deg'] < a['phase_margin_deg']
    assert b['ultimate_gain'] < a['ultimate_gain']
    bad = subprocess.run([*PMSM, *base, '--io-delay', '-1'], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2 and '--io-delay' in bad.stderr and 'Traceback' not in bad.stderr


def test_report_links_every_bag_of_the_run(tmp_path):
    run = _fake_run(tmp_path, pid_settles_faster=False)
    parameters_bag(run / 'identification' / 'bag', '/pmsm/identification', {'x': 1.0})
    text = report.write_report(run).read_text()
    links = re.findall(r'\]\(([^)]+)\)', text)
    mcaps = [x for x in links if x.endswith('.mcap')]
    want = {f'experiments/test{n}_{v}/bag/bag_0.mcap' for n in (1, 2, 3)
            for v in ('pid', 'fstpid')} | {'identification/bag/bag_0.mcap'}
    assert want <= set(mcaps), mcaps
    for x in links:                      # every link resolves from the report's folder
        if not x.startswith(('http', '#')):
            assert (run / x).exists(), x
    assert '## Bags of this run' in text and 'PlotJuggler' in text
    assert '| test1_pid | pid |' in text and 'bag_0.mcap](experiments/test1_pid/bag/' in text
    assert 'The chirp experiment is recorded in `identification/bag`' in text
    assert report.run_bags(tmp_path / 'nothing') == []


def test_report_compares_the_run_with_the_same_job_at_another_profile(tmp_path):
    slow_ctl = {**CONTROLLER, 'rate_hz': 100.0, 'kp': 0.005, 'ki': 1.0, 'kd': 3e-5}
    run = _fake_run(tmp_path, pid_settles_faster=True, controller=slow_ctl)
    other_root = tmp_path / 'other'
    other_root.mkdir()
    other = _fake_run(other_root, pid_settles_faster=False)
    (run / 'compare').mkdir()
    other = other.rename(run / 'compare' / 'fast')
    meta = json.loads((run / 'run.json').read_text())
    meta.update(profile={'name': 'usb6008', 'rate_hz': 100.0, 'io_delay_ms': 2.0},
                compare='compare/fast')
    (run / 'run.json').write_text(json.dumps(meta))
    om = json.loads((other / 'run.json').read_text())
    om['profile'] = {'name': 'fast_daq', 'rate_hz': 1000.0, 'io_delay_ms': 0.0}
    (other / 'run.json').write_text(json.dumps(om))
    text = report.write_report(run, timeopt=False).read_text()
    sec = text[text.index('## 6. The same job at another drive profile'):]
    assert 'usb6008 (100 Hz, 2 ms)' in sec and 'fast_daq (1000 Hz, 0 ms)' in sec
    a, b = report.run_summary(run, SPV, False), report.run_summary(other, SPV, False)
    st_a = a['tests']['test1_pid']['settling_time']
    st_b = b['tests']['test1_pid']['settling_time']
    assert f'| test1_pid | {st_a * 1e3:.1f} | {st_b * 1e3:.1f} |' in sec
    # the margins of each loop at its own rate and delay, as loop_analysis gives them
    assert a['margins'] == report.loop_analysis(
        [2.15e4 * SPV], [1.0, 91.0, 22000.0], 0.005, 1.0, 3e-5, 0.01,
        CONTROLLER['d_filter_tau'], 0.002)
    assert f'{a["margins"]["max_pole_magnitude"]:.4f}' in sec
    assert f'{b["margins"]["max_pole_magnitude"]:.4f}' in sec
    assert f'test 1 ACS-PID {(st_a - st_b) * 1e3:+.1f}' in sec
    # a comparison folder that went missing is said, not a crash
    meta['compare'] = 'compare/gone'
    (run / 'run.json').write_text(json.dumps(meta))
    assert 'is missing' in report.write_report(run, timeopt=False).read_text()


def test_report_puts_both_tunes_scenario_costs_and_held_out_side_by_side(tmp_path):
    run = _fake_run(tmp_path, pid_settles_faster=False)

    def sets(c):
        return {'scenarios': {'set': 'paper', 'combine': 'sum', 'cost': c, 'scenarios': {
                    'test1': {'cost': c, 'settling_time': 0.05, 'overshoot_percent': 8.0}}},
                'held_out': {'set': 'held_out', 'combine': 'sum', 'cost': 2 * c, 'scenarios': {
                    'load_step': {'cost': 2 * c, 'settling_time': None,
                                  'overshoot_percent': 0.0}}},
                'margins': {'gain_margin_db': 15.3, 'phase_margin_deg': 45.5,
                            'modulus_margin': 0.6, 'max_pole_magnitude': 0.97}}

    tp = json.loads((run / 'tune_pid.json').read_text())
    (run / 'tune_pid.json').write_text(json.dumps({**tp, **sets(1.5)}))
    (run / 'tune_fstpid.json').write_text(json.dumps({**tp, **sets(0.75),
                                                      'gains': {**GAINS, 'ke': 0.05}}))
    text = report.write_report(run, timeopt=False).read_text()
    assert 'scenario set **paper**' in text
    assert '| tuned | test1 | 1.5 / 50.0 / 8 | 0.75 / 50.0 / 8 |' in text
    assert '| held-out | load_step | 3 / not settled / 0 | 1.5 / not settled / 0 |' in text
    assert '| held-out | **all** | **3** | **1.5** |' in text
    assert text.count('| 15.3 dB | 45.5 deg |') == 2


# -- variants from the controller registry, the modules' imports ---------------------------
def test_variants_and_labels_from_the_registry():
    from pmsm_bringup.experiments import variants

    assert list(variants.VARIANTS) == ['pid', 'fstpid', 'fstpid_acs']
    assert variants.LABELS == {'pid': 'ACS-PID', 'fstpid': 'FSTOPID (default Ke, Kde)',
                               'fstpid_acs': 'FSTOPID (ACS-tuned Ke, Kde)'}
    assert [variants.tune_label(t) for t in variants.tune_types()] == [
        'ACS-PID (Kp, Ki, Kd)', 'ACS-FSTOPID (Kp, Ki, Kd, Ke, Kde)']
    assert variants.tuned_variant('fstpid').name == 'fstpid_acs'
    assert variants.VARIANTS['fstpid'].tune == 'pid'


_NEW_TYPE = r'''
import sys
from pmsm_controller import controllers as c
c.GAINS['lam'] = c.Gain('lam', 1.0, 0.0, 10.0, '-', 'sliding gain', 0, symbol='Lam')
c.TYPES['smc'] = c.ControllerType('smc', 7, ('kp', 'ki', 'lam'), 'SMC', 'sliding mode')
from pmsm_bringup.experiments.report import write_report
print(write_report(sys.argv[1], timeopt=False).read_text())
'''


def test_a_new_controller_type_reaches_the_report(tmp_path):
    """A type registered in pmsm_controller.controllers (and its run in the folder) shows in
    the report's tables and its tune in the tuning section, with no edit of the report."""
    import shutil

    run = _fake_run(tmp_path, pid_settles_faster=False)
    for v in ('smc', 'smc_acs'):
        shutil.copytree(run / 'experiments' / 'test1_fstpid', run / 'experiments' / f'test1_{v}')
    (run / 'tune_smc.json').write_text(json.dumps({
        'gains': {'kp': 0.01, 'ki': 0.5, 'lam': 2.0}, 'cost': 1.0,
        'history': [{'iteration': 0, 'best_cost': 2.0}]}))
    p = subprocess.run([sys.executable, '-c', _NEW_TYPE, str(run)], capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    text = p.stdout
    test1 = text[text.index('### Test 1'):text.index('### Test 2')]
    for label in ('ACS-PID', 'FSTOPID (default Ke, Kde)', 'SMC (default Lam)',
                  'SMC (ACS-tuned Lam)'):
        assert f'| {label} |' in test1
    assert 'SMC tune: kp = 0.01, ki = 0.5, lam = 2 (cost 1).' in text
    assert '- SMC (default Lam): verdict 1' in text       # the claim's verdicts too


def test_the_report_modules_import_no_circle():
    """experiments/ (the report package included) imports without a cycle: sim_gap takes
    nothing from the report, the report nothing from sim_gap."""
    import ast

    root = Path(experiments.__file__).parent
    files = {'.'.join(f.relative_to(root).with_suffix('').parts).removesuffix('__init__')
             .rstrip('.'): f for f in root.rglob('*.py')}
    graph = {}
    for mod, f in files.items():
        pkg = mod if f.name == '__init__.py' else mod.rpartition('.')[0]
        deps = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if not (isinstance(node, ast.ImportFrom) and node.level):
                continue
            parts = pkg.split('.') if pkg else []
            base = '.'.join(parts[:len(parts) - node.level + 1] + [node.module or ''])
            base = base.strip('.')
            for alias in node.names:
                sub = f'{base}.{alias.name}'.strip('.')
                deps.add(sub if sub in files else base)
        graph[mod] = deps - {mod}
    assert 'sim_gap' in graph and 'report.markdown' in graph
    assert not any(d.startswith('report') for d in graph['sim_gap'])
    assert not any(d.startswith('sim_gap') for m, ds in graph.items() if m.startswith('report')
                   for d in ds)

    def reach(m, seen):
        for d in graph.get(m, ()):
            if d not in seen:
                seen.add(d)
                reach(d, seen)
        return seen

    assert [m for m in graph if m in reach(m, set())] == []


def test_report_has_the_selftune_section_when_the_run_has_the_trial(tmp_path):
    run = _fake_run(tmp_path, pid_settles_faster=False, bags=False)
    assert '## 7. Where self-tuning' not in report.write_report(run, timeopt=False).read_text()

    def row(c, st):
        return {'cost': c, 'settling_time': st, 'delay_time': 0.01, 'overshoot_percent': 0.0,
                'peak_deviation_percent': 5.0, 'recovery_time': 0.05}

    held = {'pid': {'j0.5_load1': row(2.0, 0.05), 'j4_load1': row(3.0, 0.09)},
            'fstpid': {'j0.5_load1': row(1.5, 0.04), 'j4_load1': row(3.3, 0.1)}}
    tunes = {f'{t}_acs': {'gains': {'kp': 0.03}, 'cost': 1.0,
                          'held_out': {'cost': sum(r['cost'] for r in h.values()) / 2,
                                       'scenarios': h}} for t, h in held.items()}
    trial = {'plant': 'lti', 'tune_set': {'scenarios': [{'name': 'j2_load1'}]},
             'held_out_set': {'scenarios': [{'name': n} for n in held['pid']]},
             'tunes': tunes, 'verdicts': {'acs': {
                 'cost': [2.4, 2.5], 'ratio': 0.96, 'tuned_ratio': 1.0, 'scenarios': {
                     'j0.5_load1': {'cost': [1.5, 2.0], 'fstpid_lower': True, 'pareto': 'a'},
                     'j4_load1': {'cost': [3.3, 3.0], 'fstpid_lower': False,
                                  'pareto': 'b'}}}}}
    (run / 'selftune.json').write_text(json.dumps([trial]))
    text = report.write_report(run, timeopt=False).read_text()
    sec = text[text.index('## 7. Where self-tuning'):]
    assert ('beats the fixed PID (ACS, lti): j0.5_load1 (-25 %); where not: j4_load1 (+10 %)'
            in sec)
    assert '= **0.96**' in sec and '| j4_load1 | 3.3 / 3 |' in sec
