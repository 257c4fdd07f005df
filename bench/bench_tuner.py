"""Benchmarks of pmsm_acs_tuner, all side by side in one run (``make bench BENCH_ARGS=tuner``).

* Search quality at the same number of cost evaluations (the default budget: 333 per searched
  gain, 1000 for PID, 2680 for the eight FSTOPID gains), same cost (J1 default, 6 dB / 45 deg
  margins required), same box: ACS against scipy.optimize.differential_evolution (and uniform
  random search) on every tune target: PID and FSTOPID, on the single step and on the paper
  scenarios, on Table 1 and on a third-order plant of the tests (Table 1 with a parasitic pole
  at 300 rad/s); median cost over held-out seeds, as ratios.
* Closed-loop evaluation speed of the jitted loop (the controller's law inside one numba
  loop) at batch 1000 and at the colony size, against the same loop in plain numpy
  (``law.step_numpy`` vectorized over the batch) and against the naive python-control loop a
  user would write first (c2d, feedback, step_response, step_info per candidate).
* A paper-sized tune (20 ants x 50 iterations, 1 s horizon at 1 kHz) in a warm process, and
  the ``pmsm tune`` command end to end in a fresh process (imports and numba cache loads
  included).
"""

from __future__ import annotations

import math
import subprocess
import time
import warnings
from dataclasses import replace

import numpy as np
from benchkit import VENV_BIN, best_thread_time, best_time, fig, load_note, main, median_time
from pmsm_acs_tuner.acs import acs_minimize
from pmsm_acs_tuner.tuner import Tuner
from pmsm_common.drive import DRIVE
from pmsm_common.jit import njit

NUM, DEN = DRIVE.model_rad()      # the nominal model (Table 1) in rad/s per V
# The third-order plant of the tests (pmsm_identification test_nls: Table 1 and a pole at
# 300 rad/s, same static gain).
P3_POLE = 300.0
NUM3, DEN3 = list(np.convolve(NUM, [P3_POLE])), list(np.convolve(DEN, [1.0, P3_POLE]))
# Seeds other than the 0..9 the ACS defaults were chosen on (doc/tuner.md).
SEEDS = (10, 11, 12, 13, 14)


def _gains(rng, tuner: Tuner, b: int) -> np.ndarray:
    return rng.random((b, 3)) * tuner.encoding.max_value[None, :]


def _de(tuner: Tuner, evaluations: int, seed: int):
    """scipy's differential evolution on the encoding's box with about ``evaluations``
    evaluations (popsize 15 per gain; the initial population and whole generations)."""
    import scipy.optimize as so

    box = [(0.0, float(v)) for v in tuner.encoding.max_value]
    pop = 15 * len(box)
    before = tuner.evaluations
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        res = so.differential_evolution(lambda g: tuner.cost_fn(g.T), box, seed=seed,
                                        maxiter=max(1, round(evaluations / pop) - 1),
                                        popsize=15, tol=0.0, polish=False, vectorized=True,
                                        updating='deferred')
    return float(res.fun), tuner.evaluations - before


def quality(tuner: Tuner, suffix: str = '', what: str = '', random: bool = True) -> dict:
    """The tuner's ACS (its default budget, the margin requirement as a constraint) against
    differential evolution (and uniform random search) at the same number of evaluations,
    per held-out seed."""
    acs, rnd, de, t_acs, t_de = [], [], [], [], []
    evals = evals_de = 0
    for s in SEEDS:
        t0 = time.perf_counter()
        r = acs_minimize(tuner.cost_fn, tuner.encoding, replace(tuner.acs, seed=s),
                         feasible_below=tuner.cost_spec.worst)
        t_acs.append(time.perf_counter() - t0)
        acs.append(r.cost)
        evals = r.evaluations
        if random:
            rng = np.random.default_rng(s)
            rnd.append(float(tuner.cost_fn(rng.random((evals, tuner.encoding.n_gains))
                                           * tuner.encoding.max_value[None, :]).min()))
        t0 = time.perf_counter()
        d, evals_de = _de(tuner, evals, s)
        t_de.append(time.perf_counter() - t0)
        de.append(d)
    a, d = np.median(acs), np.median(de)
    costs = (f'ACS {np.round(acs, 5).tolist()} ({np.round(t_acs, 2).tolist()} s), DE '
             f'{np.round(de, 5).tolist()} ({np.round(t_de, 2).tolist()} s)'
             + (f', random {np.round(rnd, 5).tolist()}' if random else ''))
    out = {
        f'acs_over_de_cost_ratio{suffix}': fig(
            a / d, 'ratio', f'median J1 cost over seeds {list(SEEDS)}{what}, ACS {evals} evals '
            f'({tuner.acs.ants} ants x {tuner.acs.iterations}) vs differential_evolution '
            f'({evals_de} evals); goal <= 1.05; {costs}; {load_note()}'),
        f'acs_cost_median{suffix}': fig(a, 'cost', f'median best J1 cost of the ACS over '
                                                   f'seeds{what}'),
    }
    if random:
        out[f'acs_over_random_cost_ratio{suffix}'] = fig(
            a / np.median(rnd), 'ratio', f'median J1 cost{what}, ACS {evals} evals vs {evals} '
            'uniform random candidates in the same box')
    return out


def python_control_baseline(tuner: Tuner, n: int = 30) -> float:
    """Evaluations per second of the naive per-candidate python-control loop."""
    import control

    ts = tuner.spec.ts
    t = np.arange(tuner.spec.n_samples) * ts
    plant = control.c2d(control.tf(NUM, DEN), ts)
    z = control.tf([1, 0], [1], ts)
    rng = np.random.default_rng(0)
    g = _gains(rng, tuner, n)
    t0 = time.perf_counter()
    for kp, ki, kd in g:
        tf = tuner.spec.d_filter_tau
        a = ts / (tf + ts)
        # The law's PID: backward-Euler integral, filtered backward difference.
        c = kp + ki * ts * z / (z - 1) + kd * (a / ts) * (z - 1) / (z - (1 - a))
        loop = control.feedback(c * plant, 1)
        _, y = control.step_response(loop, t)
        try:
            control.step_info(tuner.spec.reference * y, t, yfinal=tuner.spec.reference)
        except (IndexError, ValueError):
            pass
    return n / (time.perf_counter() - t0)


@njit
def _lean_pid_loop(ad, bd, cd, gains, r, ts, tf, tt, umin, umax, iae_out):
    """The law's PID equations (derivative on the measurement, filtered; back-calculation;
    integral clamp [umin, umax]) written inline for a second-order plant: a yardstick of
    what the loop costs without the general kernel's overhead. Not used by the tuner."""
    a = ts / (tf + ts)
    g = min(ts / tt, 1.0)
    for b in range(gains.shape[0]):
        kp, ki, kd = gains[b, 0], gains[b, 1], gains[b, 2]
        x0 = 0.0
        x1 = 0.0
        integ = 0.0
        df = 0.0
        sp = 0.0
        iae = 0.0
        for k in range(r.shape[0]):
            y = cd[0] * x0 + cd[1] * x1
            e = r[k] - y
            if k > 0:
                df += a * ((-y - sp) / ts - df)
            sp = -y
            v = kp * e + integ + kd * df
            u = min(max(v, umin), umax)
            integ = min(max(integ + ki * e * ts + g * (u - v), umin), umax)
            n0 = bd[0] * u + ad[0, 0] * x0 + ad[0, 1] * x1
            x1 = bd[1] * u + ad[1, 0] * x0 + ad[1, 1] * x1
            x0 = n0
            iae += abs(e)
        iae_out[b] = iae * ts


def lean_pid(tuner: Tuner, g: np.ndarray) -> float:
    """Evaluations per second of :func:`_lean_pid_loop`, checked against the real loop."""
    m, sp, loop = tuner.loop.model, tuner.spec, tuner.loop
    out = np.empty(g.shape[0])

    def go():
        _lean_pid_loop(m.ad, m.bd, m.cd, g, loop.r, m.ts, sp.d_filter_tau, sp.tracking_tau,
                       sp.u_min, sp.u_max, out)

    # Same results as the law on settled loops (limit cycles amplify rounding differences).
    check = np.array([[0.15, 4.0, 8e-4], [0.1, 2.0, 5e-4], [0.05, 1.0, 0.0]])
    ref = loop.simulate(check).metrics.iae
    got = np.empty(check.shape[0])
    _lean_pid_loop(m.ad, m.bd, m.cd, check, loop.r, m.ts, sp.d_filter_tau, sp.tracking_tau,
                   sp.u_min, sp.u_max, got)
    if not np.allclose(got, ref, rtol=1e-9, atol=1e-12):
        raise AssertionError('lean PID loop disagrees with the law')
    go()
    return g.shape[0] / best_time(go)


def speed(tuner: Tuner) -> dict:
    rng = np.random.default_rng(1)
    g1000 = _gains(rng, tuner, 1000)
    g20 = g1000[:20]
    loop = tuner.loop
    for th in (0, 1, 2):
        loop.simulate(g20, threads=th)   # load the jitted code
    t1000 = best_time(lambda: loop.simulate(g1000, threads=1))
    c1000 = best_thread_time(lambda: loop.simulate(g1000, threads=1))
    t1000_2 = best_time(lambda: loop.simulate(g1000, threads=2))
    t1000_serial = best_time(lambda: loop.simulate(g1000, threads=0))
    t1000_exit = best_time(lambda: loop.simulate(g1000, threads=1, exit_hold=0.1))
    t20 = best_time(lambda: loop.simulate(g20, threads=1), repeat=20)
    # FSTOPID candidates (same gains, the default fuzzy normalizing gains).
    fz = Tuner(NUM, DEN, target='fstpid')
    extra = {'ke': fz.spec.ke, 'kde': fz.spec.kde}        # the scaling gains at 1: the rules
    gf = np.hstack([g1000, *(np.full((1000, 1), extra.get(n, 1.0))
                             for n in fz.gain_names[3:])])
    fz.loop.simulate(gf[:20])
    tf1000 = best_time(lambda: fz.loop.simulate(gf, threads=1))
    tf1000_2 = best_time(lambda: fz.loop.simulate(gf, threads=2))
    g200 = g1000[:200]
    tnp = best_time(lambda: loop.simulate_numpy(g200), repeat=1)
    t20np = best_time(lambda: loop.simulate_numpy(g20), repeat=1)
    pc = python_control_baseline(tuner)
    lean = lean_pid(tuner, g1000)
    n = tuner.spec.n_samples
    jit1000 = 1000 / t1000
    ns = 1e9 / (1000 * n)
    load = load_note()
    return {
        'acs_evals_per_s_batch1000': fig(
            jit1000, 'evals/s', f'jitted closed loop (law.law_core inlined in the prange '
            f'kernel), ONE thread, mode pid, 1 s horizon at 1 kHz ({n} samples), goal 1e5; '
            f'{t1000 * ns:.1f} ns per candidate-sample wall, {c1000 * ns:.1f} ns CPU; '
            f'best of 3; {load}'),
        'acs_evals_per_s_batch1000_cpu': fig(
            1000 / c1000, 'evals/s', 'the same from the thread CPU time (what one core '
            'delivers when it is not shared)'),
        'acs_evals_per_s_batch1000_2threads': fig(
            1000 / t1000_2, 'evals/s', f'the same on 2 threads (numba.prange over candidates); '
            f'{load}'),
        'acs_evals_per_s_batch1000_serial_kernel': fig(
            1000 / t1000_serial, 'evals/s', 'closed_loop_kernel (plain loop, no prange, same '
            'bits): slower, its arrays may alias so the law state is reloaded every sample'),
        'acs_evals_per_s_batch1000_early_exit': fig(
            1000 / t1000_exit, 'evals/s', 'one thread, candidates still outside the band '
            'after 90% of the horizon end there (what the tuner runs; same costs)'),
        'acs_evals_per_s_batch20': fig(20 / t20, 'evals/s', 'one thread at the colony size'),
        'acs_fstpid_evals_per_s_batch1000': fig(
            1000 / tf1000, 'evals/s', f'mode fstpid (3 exact centroids per sample), one '
            f'thread; {tf1000 * ns:.0f} ns per candidate-sample'),
        'acs_fstpid_evals_per_s_batch1000_2threads': fig(1000 / tf1000_2, 'evals/s',
                                                         'mode fstpid, 2 threads'),
        'numpy_closed_loop_evals_per_s_batch200': fig(
            200 / tnp, 'evals/s', 'the same loop in plain numpy (law.step_numpy vectorized '
            'over the batch, Python loop over time), batch 200'),
        'numpy_closed_loop_evals_per_s_batch20': fig(20 / t20np, 'evals/s',
                                                     'plain numpy at the colony size'),
        'numba_over_numpy_closed_loop': fig(jit1000 / (200 / tnp), 'ratio',
                                            'jitted batch 1000 (one thread) over numpy '
                                            'batch 200'),
        'lean_pid_loop_evals_per_s_batch1000': fig(
            lean, 'evals/s', 'yardstick, not used by the tuner: the same PID equations '
            'inline in a plain loop (checked equal to the law to 1e-9), batch 1000'),
        'python_control_evals_per_s': fig(
            pc, 'evals/s', 'naive baseline per candidate: c2d, feedback, step_response, '
            'step_info (linear, no clamp)'),
    }


def tune_time(tuner: Tuner) -> dict:
    tuner.tune()
    t_one, r = median_time(tuner.tune, 5)
    two = Tuner(NUM, DEN, threads=2)
    two.tune()
    t_two, r2 = median_time(two.tune, 5)
    same = r2.gains == r.gains and r2.cost == r.cost
    fz = Tuner(NUM, DEN, target='fstpid')
    fz.tune()
    t_fz, rf = median_time(fz.tune, 3)
    t0 = time.perf_counter()
    proc = subprocess.run([str(VENV_BIN / 'pmsm'), 'tune', '--json'], capture_output=True,
                          text=True, timeout=300)
    cli = time.perf_counter() - t0
    ok = proc.returncode == 0
    return {
        'acs_tune_s_paper_size': fig(
            t_one, 's', f'20 ants x 50 iterations, 1 s horizon at 1 kHz, '
            f'{r.evaluations} evaluations, warm process, ONE thread, median of 5; goal <= 1 s; '
            f'{load_note()}'),
        'acs_tune_s_paper_size_2threads': fig(
            t_two, 's', 'the same on 2 threads (same result: '
            f'{"yes" if same else "NO"})'),
        'acs_tune_s_paper_size_fstpid': fig(
            t_fz, 's', f'target fstpid ({fz.encoding.n_lines}-line graph, '
            f'{rf.evaluations} evaluations), one thread, median of 3'),
        'pmsm_tune_cli_s': fig(cli if ok else math.nan, 's',
                               'pmsm tune --json in a fresh process (imports and numba cache '
                               'loads included)'),
    }


def scenario_tune() -> dict:
    """The tune on the paper's Tests 1-3 as scenarios (the ``~/tune`` default): its time on one
    thread and on two, and the held-out cost ratios."""
    from pmsm_acs_tuner.scenarios import held_out_scenarios, paper_scenarios

    out = {}
    for target, reps in (('pid', 5), ('fstpid', 3)):
        t = Tuner(NUM, DEN, target=target, scenarios=paper_scenarios(),
                  held_out=held_out_scenarios())
        t.tune()
        t_med, r = median_time(t.tune, reps)
        bare = best_time(lambda t=t: t.tune(pareto=False), 1)
        two = Tuner(NUM, DEN, target=target, scenarios=paper_scenarios(),
                    held_out=held_out_scenarios(), threads=2)
        two.tune()
        t_two, r2 = median_time(two.tune, reps)
        same = r2.gains == r.gains and r2.cost == r.cost
        sfx = '' if target == 'pid' else '_fstpid'
        goal = 2.0 if target == 'pid' else 5.0
        what = (f'target {target}, the default colony ({t.acs.ants} ants x {t.acs.iterations} '
                f'iterations, {r.evaluations} evaluations) on the paper set (Tests 1-3, 1 s each '
                f'at 1 kHz) with the margin requirement, the held-out set scored and the Pareto '
                f'front of the archive')
        out[f'acs_tune_s_paper_scenarios{sfx}'] = fig(
            t_med, 's', f'{what}, ONE thread, median of {reps}; without the '
            f'archive {bare:.2f} s; {load_note()}')
        out[f'acs_tune_s_paper_scenarios{sfx}_2threads'] = fig(
            t_two, 's', f'the same on 2 threads (same result: '
            f'{"yes" if same else "NO"}), median of {reps}; goal <= {goal:g} s on 2 cores; '
            f'{load_note()}')
        ho = r.held_out
        out[f'acs_held_out_cost_ratio_{target}'] = fig(
            ho.get('cost_ratio') if ho.get('cost_ratio') is not None else math.nan, 'ratio',
            f'target {target}: cost on the tuned paper set ({r.cost:.4g}) over the cost on the '
            f'held-out set ({ho.get("cost", math.nan):.4g}, never seen by the search: '
            + ', '.join(ho.get('scenarios', {})) + '); below 1: the held-out scenarios cost '
            'more')
    return out


def search_quality() -> dict:
    """ACS against differential evolution on every tune target, margins required: PID and
    FSTOPID, single step and paper scenarios, Table 1 and the third-order plant."""
    from pmsm_acs_tuner.cost import CostSpec
    from pmsm_acs_tuner.scenarios import paper_scenarios

    out = {}
    margins = '6 dB / 45 deg margins required'
    for plant, (num, den), psfx in (('Table 1', (NUM, DEN), ''),
                                    (f'third-order: Table 1 x {P3_POLE:g} / (s + {P3_POLE:g})',
                                     (NUM3, DEN3), '_p3')):
        for target in ('pid', 'fstpid'):
            tsfx = '' if target == 'pid' else '_fstpid'
            for scen, ssfx in ((None, ''), (paper_scenarios(), '_scenarios')):
                tuner = Tuner(num, den, target=target, scenarios=scen, threads=2)
                cost = 'paper scenarios Tests 1-3' if scen else 'single step'
                what = f' ({target}, {plant}, {cost}, {margins})'
                out.update(quality(tuner, ssfx + psfx + tsfx, what,
                                   random=target == 'pid' and not psfx))
    free = Tuner(NUM, DEN, cost_spec=CostSpec(min_gain_margin_db=0.0, min_phase_margin_deg=0.0),
                 threads=2)
    out.update(quality(free, '_no_margins', ' (pid, Table 1, single step, no margin '
                                            'requirement)'))
    return out


def run() -> dict:
    tuner = Tuner(NUM, DEN)
    out = {}
    out.update(scenario_tune())
    out.update(speed(tuner))
    out.update(tune_time(tuner))
    out.update(search_quality())
    return out


if __name__ == '__main__':
    main(run)
