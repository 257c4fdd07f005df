"""Physical drive figures: the cost of one loop period of the physical model (batch 1, the
float path sim_plant runs) beside the LTI plant's and gym-electric-motor's in the same run, the
model's small-signal fit to Table 1, sim_plant's wall-clock period with each model, and, when
``PMSM_BENCH_PHYSICAL_DEMO`` is not 0, the method on it (``pmsm demo --plant physical``:
identified fit, Tests 1-3 settling on the physical plant and with the same gains on the
identified model).

Run: ``make bench BENCH_ARGS=physical`` (inside scripts/isolated: the demo starts ROS nodes).
gym-electric-motor is measured when it is installed (it is pinned in requirements.txt).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import scipy.signal
from benchkit import ROOT, VENV_BIN, best_time, fig, load_note, main

RUN_DEMO = os.environ.get('PMSM_BENCH_PHYSICAL_DEMO', '1') != '0'
BATCH = 100     # periods per timed batch of the float path


def core_figures() -> dict:
    from pmsm_common.drive import DRIVE
    from pmsm_daq_bridge.physical import PhysicalPlant, load_physical_drive
    from pmsm_daq_bridge.plant import Plant

    drive = load_physical_drive()
    phys = PhysicalPlant(drive, ts=DRIVE.ts)
    lti = Plant(DRIVE.model.num, DRIVE.model.den, DRIVE.ts)
    n = 20000
    u = np.random.default_rng(1).uniform(0.0, 5.0, n)

    def float_path(p, state):
        # the fastest of many short batches: a shared machine's load lands on some of them
        def run():
            x = state()
            for k in range(BATCH):
                a, _ = p.command_scalar(u[k])
                uin = p.input_scalar(a, 1.0)
                p.measure_scalar(x, uin)
                x = p.advance_scalar(x, uin)
        return run

    phys.simulate(u[:10])   # load the compiled kernels
    phys.advance_scalar(phys.scalar_state(), (0.0, 0.0))
    phys.advance_scalar([0.0] * phys.nx, (0.0, 0.0))
    reps = n // BATCH
    t_phys = best_time(float_path(phys, phys.scalar_state), reps) / BATCH
    t_list = best_time(float_path(phys, lambda: [0.0] * phys.nx), reps) / BATCH
    t_lti = best_time(float_path(lti, lti.scalar_state), reps) / BATCH
    t_sim1 = best_time(lambda: phys.simulate(u[:BATCH], 1.0), reps) / BATCH
    b, m = 1000, 1000
    ub = np.random.default_rng(2).uniform(0.0, 5.0, (b, m))
    t_b = best_time(lambda: phys.simulate(ub, 1.0), 1)
    n_in = int(round(DRIVE.ts * drive.inner_rate_hz))
    figs = {
        'physical_plant_period_us': {
            'value': t_phys * 1e6, 'unit': 'us',
            'note': f'physical model, batch 1, one {DRIVE.ts * 1e3:g} ms loop period '
                    f'({n_in} inner periods at {drive.inner_rate_hz / 1e3:g} kHz: current '
                    f'loop, speed loop every {drive.decimation}, RK4 motor) on the float path '
                    f'sim_plant runs (the state array advanced in place by one numba kernel '
                    f'call, nothing allocated); the fastest of {n // BATCH} batches of '
                    f'{BATCH} periods; {load_note()}'},
        'physical_plant_period_us_list_state': {
            'value': t_list * 1e6, 'unit': 'us',
            'note': 'the same with the state as a list of floats (copied into an array and '
                    'out again each period: the node\'s float path before), same run'},
        'physical_plant_period_us_lti': {
            'value': t_lti * 1e6, 'unit': 'us',
            'note': 'the LTI (Table 1) plant, same float path, same run'},
        'physical_plant_period_us_simulate': {
            'value': t_sim1 * 1e6, 'unit': 'us',
            'note': f'PhysicalPlant.simulate, batch 1, {BATCH} periods in one call (the '
                    f'kernel alone)'},
        'physical_plant_periods_per_s_batch1000': {
            'value': b * m / t_b, 'unit': 'periods/s',
            'note': 'PhysicalPlant.simulate (1000, 1000), USB-6008 converters'},
    }
    figs.update(gem_figures(drive, n_in, t_phys))
    figs.update(fit_figures(drive))
    return figs


def gem_figures(drive, n_in: int, t_phys: float) -> dict:
    try:
        from pmsm_daq_bridge.gem_reference import gem_motor_system
    except ImportError:
        return {}
    try:
        import gym_electric_motor  # noqa: F401
    except ImportError:
        return {}
    out = {}
    for solver, periods in (('euler', 200), ('dopri5', 100)):
        system, _ = gem_motor_system(drive, solver)
        system.reset()
        act = np.array([0.0, 60.0 / (drive.dc_link / 2)])
        rng = np.random.default_rng(0)
        acts = act + rng.uniform(-0.02, 0.02, (periods * n_in, 2))

        def run(system=system, acts=acts):
            for a in acts:
                system.simulate(a)

        t = best_time(run, 3) / periods
        out[f'physical_gem_period_us_{solver}'] = {
            'value': t * 1e6, 'unit': 'us',
            'note': f'gym-electric-motor 3.0.3 SynchronousMotorSystem ({solver}), the motor '
                    f'alone (no drive loops), {n_in} steps of {drive.dt * 1e6:.1f} us = one '
                    f'loop period; {t / t_phys:.0f}x the physical model with its loops; '
                    f'{"cannot" if t > 0.5e-3 else "could barely"} keep a 1 kHz wall loop '
                    f'(the node needs the rest of the period); {load_note()}'}
    return out


def fit_figures(drive) -> dict:
    from pmsm_common.drive import DRIVE
    from pmsm_daq_bridge.physical import PhysicalPlant, fit_speed_loop
    from pmsm_daq_bridge.plant import Plant

    with warnings.catch_warnings():
        warnings.simplefilter('ignore', scipy.signal.BadCoefficients)
        plant = PhysicalPlant(drive, profile=None)
        u = np.full(1000, 2.0)
        u[500:] += 0.1
        y = plant.simulate(u, load=1.0).speed_volts
        dy = (y[500:] - y[499]) / 0.1
        ref = Plant(DRIVE.model.num, DRIVE.model.den, DRIVE.ts, profile=None,
                    speed_per_volt=1.0).simulate(np.ones(dy.size)).speed_volts
        fit = 100.0 * (1.0 - np.linalg.norm(dy - ref) / np.linalg.norm(ref - ref.mean()))
        _, info = fit_speed_loop(drive)
    # the identification chirp of the demo (3 s, 0.2..60 Hz, 2.5 +- 2 V) against the limit
    from pmsm_identification import excitation

    u = excitation.chirp(excitation.ChirpSpec(duration=3.0, amplitude=2.0, offset=2.5),
                         DRIVE.ts)
    x = plant.simulate(np.full(500, u[0])).x_final
    limited = 0
    for k in range(u.size):
        x = plant.advance(x, plant.command(u[k])[0], 0.0)
        limited += abs(x[0, 7]) >= 0.999 * drive.current_limit
    return {
        'physical_chirp_current_limited_percent': {
            'value': 100.0 * limited / u.size, 'unit': '%',
            'note': f'share of the loop periods of the demo\'s identification chirp (3 s, '
                    f'0.2..60 Hz, 2.5 +- 2 V) in which the drive\'s speed controller asks for '
                    f'its {drive.current_limit:g} A current limit (offline, no load)'},
        'physical_small_signal_fit_percent': {
            'value': fit, 'unit': '%',
            'note': f'NRMSE fit of the physical model\'s 0.1 V step response at 2 V, 1 N m, '
                    f'to Table 1 (analytic small-signal model: {info["fit_percent"]:.1f} %; '
                    f'the reduced-model design before the fit: '
                    f'{info["fit_percent_reduced_design"]:.1f} %)'},
    }


def paper_tuner(model=None, load_gain: float | None = None, setpoint_weight: str = 'auto'):
    """The PID tuner with its default settings on the paper's Tests 1-3 (Test 1's step under
    the normal load, fast_daq's period and I/O delay), on ``model`` (None: Table 1), the load
    at the command through ``load_gain`` (None: the drive profile's); ``setpoint_weight``:
    ``loop.tune_setpoint_weight`` ('auto': b tuned where the load is at the command)."""
    from pmsm_acs_tuner.tuner import tuner_from_parameters
    from pmsm_common.drive import DRIVE
    from pmsm_common.paper_tests import NORMAL_LOAD, make_experiment

    spv = DRIVE.speed_per_volt
    p = {'target': 'pid', 'loop.ts': DRIVE.ts,
         'loop.reference': float(make_experiment(1, spv).reference), 'loop.load_time': 0.0,
         'loop.load_torque': NORMAL_LOAD, 'model.delay': float(DRIVE.timing.io_delay_s),
         'loop.volts_per_newton_metre': DRIVE.load_gain if load_gain is None else load_gain,
         'loop.tune_setpoint_weight': setpoint_weight}
    if model is None:
        p.update({'model.num': [x * spv for x in DRIVE.model.num],
                  'model.den': list(DRIVE.model.den)})
    return tuner_from_parameters(p, model=model)


def settling_ms(st) -> float | None:
    """A settling time [s] in ms; None when not settled."""
    return 1e3 * st if st is not None and math.isfinite(st) else None


def pid_tests(plant, gains: dict, tests=(1, 2, 3), **kw) -> dict[int, dict]:
    """The paper's Tests ``tests`` on ``plant`` from rest with the PID at ``gains`` (the
    controller's defaults otherwise): each one's metrics
    (:func:`pmsm_bringup.experiments.commissioning.paper_test`; ``kw`` to it)."""
    from pmsm_bringup.experiments.commissioning import paper_test
    from pmsm_controller.speed_controller import SpeedController

    values = {**SpeedController().values, **gains, 'mode': 'pid'}
    return {n: paper_test(plant, values, n, **kw) for n in tests}


def oracle_figures() -> dict:
    """Tests 1-3 with PID gains the tuner finds knowing the drive exactly: its model is the
    physical drive's own small-signal model (order 9, the profile's I/O delay), as no
    identification can do better on the command-to-speed path. Beside it, in the same run,
    the LTI plant (Table 1) tuned on its own model and tested on itself, and those LTI gains
    on the physical drive; the tuner's default settings (the paper's Tests 1-3 as its
    scenarios, the margin requirement), fast_daq (1 kHz). The drive's own speed loop takes
    the load up (``pmsm_common.drive.plant_load_path``): the oracle's model has no load at the
    command; ``physical_oracle_load_at_command`` is the same tune with the LTI plant's load
    path (what the demo assumed before), and ``lti_same_tuner_reference_only`` the LTI plant's
    Tests 2-3 with the load left unchanged at the step (the reference alone)."""
    from pmsm_common.drive import DRIVE
    from pmsm_common.paper_tests import TESTS
    from pmsm_daq_bridge.physical import PhysicalPlant, load_physical_drive, small_signal_zpk
    from pmsm_daq_bridge.plant import Plant
    from pmsm_identification.realization import Zpk

    spv, ts, io = DRIVE.speed_per_volt, DRIVE.ts, float(DRIVE.timing.io_delay_s)
    drive = load_physical_drive(None)
    zpk = small_signal_zpk(drive)
    lti_num, den = list(DRIVE.model.num), list(DRIVE.model.den)

    def tune(model=None, load_gain=None):
        return paper_tuner(model, load_gain).tune(pareto=False).gains

    def settling(plant, gains, tests=TESTS, **kw) -> dict[int, float | None]:
        return {n: settling_ms(m['settling_time'])
                for n, m in pid_tests(plant, gains, tests, **kw).items()}

    with warnings.catch_warnings():
        warnings.simplefilter('ignore', scipy.signal.BadCoefficients)
        phys = PhysicalPlant(drive, ts, speed_per_volt=spv, io_delay=io)
        lti = Plant(lti_num, den, ts, speed_per_volt=spv, io_delay=io)
        exact = Zpk(zpk.zeros, zpk.poles, zpk.gain * spv)
        g_or = tune(exact, 0.0)
        g_cmd = tune(exact)
        g_lti = tune()
        rows = {'physical_oracle': settling(phys, g_or),
                'physical_oracle_load_at_command': settling(phys, g_cmd),
                'lti_same_tuner': settling(lti, g_lti),
                'lti_same_tuner_reference_only': settling(lti, g_lti, (2, 3), load_step=0.0),
                'physical_with_lti_gains': settling(phys, g_lti)}
    gains = {'physical_oracle': g_or, 'physical_oracle_load_at_command': g_cmd,
             'lti_same_tuner': g_lti, 'lti_same_tuner_reference_only': g_lti,
             'physical_with_lti_gains': g_lti}
    what = {'physical_oracle': 'the physical drive, PID tuned on its own small-signal model '
                               '(no load at the command: the drive takes it up)',
            'physical_oracle_load_at_command': 'the physical drive, PID tuned on its own '
                                               'small-signal model with the load at the '
                                               'command (the LTI plant\'s load path)',
            'lti_same_tuner': 'the LTI plant (Table 1), PID tuned on Table 1',
            'lti_same_tuner_reference_only': 'the LTI plant (Table 1), PID tuned on Table 1, '
                                             'the load unchanged at the step (the reference '
                                             'alone)',
            'physical_with_lti_gains': 'the physical drive with the LTI tune\'s gains'}
    out = {}
    for key, row in rows.items():
        g = ', '.join(f'{k} {v:.4g}' for k, v in gains[key].items())
        for n, v in row.items():
            out[f'{key}_test{n}_settling_ms_pid'] = {
                'value': v, 'unit': 'ms',
                'note': f'Test {n} settling (2 % band) on {what[key]} ({g}); 1 kHz, '
                        f'{io * 1e3:g} ms I/O delay, the tuner\'s defaults; null: not settled'}
    return out


LTI_BEFORE_MS = (56.21, 48.95, 50.15)
"""The LTI demo's PID Tests 1-3 [ms] before the commissioning work (the constrained ACS, the
modulus margin, the margins on the measurement, the verification): bench/results.json's
``fast_daq_test{1,2,3}_settling_ms_pid`` of 20 Dec (37c0407), which ``pmsm demo`` at 0706e9b
gives again (56.2/49.0/50.2 ms, with :data:`BEFORE_GAINS`)."""

BEFORE_GAINS = {'kp': 0.03786, 'ki': 5.0015, 'kd': 0.00042205}
"""The PID gains of that demo (``pmsm demo`` at 0706e9b, fast_daq): Tests 1-3 overshoot 8.4 /
18.6 / 18.8 %."""


def pid_grid(kp_max: float, n_kp: int, ki_max: float) -> np.ndarray:
    """PID gains ``(B, 3)``: kp 0..``kp_max`` (``n_kp`` steps), ki 0.3..``ki_max`` (30,
    geometric), kd 0 and 2e-5..2e-3 (9, geometric)."""
    kp = np.linspace(0.0, kp_max, n_kp)
    ki = np.geomspace(0.3, ki_max, 30)
    kd = np.concatenate([[0.0], np.geomspace(2e-5, 2e-3, 9)])
    return np.array(np.meshgrid(kp, ki, kd, indexing='ij')).reshape(3, -1).T


def lti_trade_off_figures() -> dict:
    """What the LTI demo's Test 1 costs: the PID gains of a grid (kp 0..0.3, ki 0.3..12, kd
    0 and 2e-5..2e-3) that meet the margin requirement, on the tuner's own loop (Table 1 at
    fast_daq, Tests 1-3 as its scenarios): the fastest Test 1 among them, and among those no
    slower than :data:`LTI_BEFORE_MS` by more than 5 % in any test the lowest J, beside the J
    of the tune's own optimum (ACS, same settings: the setpoint weight b tuned with the gains,
    where the grid and the earlier gains have b = 1)."""
    t = paper_tuner(setpoint_weight='false')
    grid = pid_grid(0.3, 31, 12.0)
    feas = grid[t.margins_ok(grid)]
    j, per = t.evaluate_scenarios(feas)
    st = 1e3 * np.stack([wm['step'].settling_time for _, wm in per])
    ov = np.stack([wm['step'].overshoot_percent for _, wm in per])
    t2 = paper_tuner()
    best = t2.tune(pareto=False)
    g = np.array([[best.gains[k] for k in t2.gain_names]])
    jb, perb = t2.evaluate_scenarios(g)
    stb = [1e3 * float(wm['step'].settling_time[0]) for _, wm in perb]
    where = (f'{feas.shape[0]} of {grid.shape[0]} grid gains meet the margins (6 dB, 45 deg, '
             f'modulus 0.5); the tuner\'s loop (Table 1, fast_daq, Tests 1-3 as scenarios); '
             f'b = 1 for the grid; the ACS optimum, b tuned with the gains '
             f'(b {best.gains.get("setpoint_weight", 1.0):.3g}), J {float(jb[0]):.3f}, settles '
             f'{stb[0]:.0f}/{stb[1]:.0f}/{stb[2]:.0f} ms on it')

    def row(i) -> str:
        return (f'kp {feas[i, 0]:.3g}, ki {feas[i, 1]:.3g}, kd {feas[i, 2]:.3g}: Tests 1-3 '
                f'{st[0, i]:.0f}/{st[1, i]:.0f}/{st[2, i]:.0f} ms, overshoot '
                f'{ov[0, i]:.1f}/{ov[1, i]:.1f}/{ov[2, i]:.1f} %, J {float(j[i]):.3f}')

    i1 = int(np.argmin(np.where(np.isfinite(st[0]), st[0], np.inf)))
    ok = np.all(st <= 1.05 * np.array(LTI_BEFORE_MS)[:, None], axis=0)
    out = {'lti_test1_fastest_with_margins_ms': {
        'value': float(st[0, i1]), 'unit': 'ms',
        'note': f'the fastest Test 1 of the grid gains that meet the margins ({row(i1)}); '
                f'{where}'}}
    if ok.any():
        i2 = int(np.flatnonzero(ok)[np.argmin(j[ok])])
        out['lti_no_slower_than_before_best_j'] = {
            'value': float(j[i2]), 'unit': '',
            'note': f'the lowest J of the grid gains that meet the margins and are no slower '
                    f'than before ({"/".join(f"{x:g}" for x in LTI_BEFORE_MS)} ms, 0706e9b) '
                    f'by more than 5 % in any test ({row(i2)}; {int(ok.sum())} such gains); '
                    f'{where}'}
    out['lti_tuned_j'] = {'value': float(jb[0]), 'unit': '',
                          'note': f'J of the ACS tune on the same loop ({best.gains}); {where}'}
    g0 = np.array([[BEFORE_GAINS[k] for k in t.gain_names]])
    j0, per0 = t.evaluate_scenarios(g0)
    st0 = [1e3 * float(wm['step'].settling_time[0]) for _, wm in per0]
    ov0 = [float(wm['step'].overshoot_percent[0]) for _, wm in per0]
    out['lti_before_gains_j'] = {
        'value': float(j0[0]), 'unit': '',
        'note': f'J of the PID gains the LTI demo had before the commissioning work '
                f'({BEFORE_GAINS}, 0706e9b; margins met: {bool(t.margins_ok(g0)[0])}) on the '
                f'same loop and objective: Tests 1-3 {st0[0]:.0f}/{st0[1]:.0f}/{st0[2]:.0f} ms, '
                f'overshoot {ov0[0]:.1f}/{ov0[1]:.1f}/{ov0[2]:.1f} %; the ACS now finds J '
                f'{float(jb[0]):.3f}; {where}'}
    return out


def drive_test2_figures(screen: int = 150) -> dict:
    """How fast a PID can make the paper's Test 2 on the physical drive (fast_daq): the grid
    PIDs (kp 0..1, ki 0.3..30, kd 0 and 2e-5..2e-3) that meet the margin requirement on the
    drive's own small-signal model, the ``screen`` of them with the fastest Test 2 on that
    model run through Tests 1-3 on the drive. Beside it the LTI plant's Test 2 with its own
    tune (the 1.5x line), and how many of the drive's runs meet it."""
    from pmsm_common.drive import DRIVE
    from pmsm_daq_bridge.physical import PhysicalPlant, load_physical_drive, small_signal_zpk
    from pmsm_daq_bridge.plant import Plant
    from pmsm_identification.realization import Zpk

    spv, ts, io = DRIVE.speed_per_volt, DRIVE.ts, float(DRIVE.timing.io_delay_s)
    drive = load_physical_drive(None)
    zpk = small_signal_zpk(drive)

    def st_ms(m) -> float:          # not settled: last in the ordering
        v = settling_ms(m['settling_time'])
        return math.inf if v is None else v

    with warnings.catch_warnings():
        warnings.simplefilter('ignore', scipy.signal.BadCoefficients)
        t = paper_tuner(Zpk(zpk.zeros, zpk.poles, zpk.gain * spv), 0.0)
        grid = pid_grid(1.0, 41, 30.0)
        feas = grid[t.margins_ok(grid)]
        _, per = t.evaluate_scenarios(feas)
        model_t2 = np.asarray(per[1][1]['step'].settling_time, dtype=float)
        order = np.argsort(np.where(np.isfinite(model_t2), model_t2, np.inf))[:screen]
        phys = PhysicalPlant(drive, ts, speed_per_volt=spv, io_delay=io)
        rows = []
        for i in order:
            g = dict(zip(('kp', 'ki', 'kd'), map(float, feas[i]), strict=True))
            r = list(pid_tests(phys, g).values())
            rows.append((g, [st_ms(x) for x in r], [x['overshoot_percent'] for x in r]))
        g_lti = paper_tuner().tune(pareto=False).gains
        lti = Plant(list(DRIVE.model.num), list(DRIVE.model.den), ts, speed_per_volt=spv,
                    io_delay=io)
        lti_t2 = st_ms(pid_tests(lti, g_lti, (2,))[2])
    best = min(rows, key=lambda r: r[1][1])
    line = 1.5 * lti_t2
    meet = sum(r[1][1] <= line for r in rows)
    near = sorted((r for r in rows if r is not best and r[0]['kp'] == best[0]['kp']
                   and r[0]['kd'] == best[0]['kd']), key=lambda r: abs(r[0]['ki'] - best[0]['ki']))
    near_txt = '; '.join(f'ki {r[0]["ki"]:.3g}: Test 2 {r[1][1]:.0f} ms' for r in near[:2])
    g = ', '.join(f'{k} {v:.4g}' for k, v in best[0].items())
    return {'physical_test2_fastest_with_margins_ms': {
        'value': best[1][1], 'unit': 'ms',
        'note': f'the fastest Test 2 on the physical drive (fast_daq) of the grid PIDs meeting '
                f'the margins (6 dB, 45 deg, modulus 0.5) on its own small-signal model '
                f'({feas.shape[0]} of {grid.shape[0]}; the {len(rows)} fastest on that model '
                f'run on the drive): {g}: Tests 1-3 {best[1][0]:.0f}/{best[1][1]:.0f}/'
                f'{best[1][2]:.0f} ms, overshoot {best[2][0]:.1f}/{best[2][1]:.1f}/'
                f'{best[2][2]:.1f} %; its neighbours {near_txt}; {meet} of the {len(rows)} '
                f'within 1.5x the LTI plant\'s Test 2 with its own tune ({lti_t2:.1f} ms)'}}


DEMO_PROFILES = ('fast_daq', 'usb6008')
"""The drive profiles the physical demo runs at: fast_daq's figures carry no suffix, the
others ``_<profile>``."""


def demo_figures(profile: str = 'fast_daq') -> dict:
    """``pmsm demo --plant physical --profile PROFILE`` in a temporary folder; figures from
    its sim_gap.json (the tests on the physical plant, the same gains on the identified model,
    the PID loop's margins on both) and from its report's verification of each tune."""
    sfx = '' if profile == 'fast_daq' else f'_{profile}'
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.monotonic()
        proc = subprocess.run([str(VENV_BIN / 'pmsm'), 'demo', '--plant', 'physical',
                               '--profile', profile, '--runs', tmp], capture_output=True,
                              text=True, cwd=ROOT, timeout=1800)
        seconds = time.monotonic() - t0
        if proc.returncode != 0:
            tail = (proc.stderr.strip().splitlines() or ['?'])[-1]
            print(f'bench physical: demo at {profile} failed: {tail}', file=sys.stderr)
            return {}
        run = Path(proc.stdout.strip().splitlines()[-1])
        gap = json.loads((run / 'sim_gap.json').read_text())
        verdicts = {}
        for f in sorted(run.glob('tune_*.json')):
            a = json.loads(f.read_text())
            verdicts[f.stem.removeprefix('tune_')] = (a.get('verification') or {}).get(
                'verdict')
    figs = _demo_figures(gap, profile, sfx, seconds, verdicts)
    return figs


def _demo_figures(gap: dict, profile: str, sfx: str, seconds: float, verdicts: dict) -> dict:
    figs = {f'physical_identified_fit_percent{sfx}': {
        'value': gap['identified_fit_percent'], 'unit': '%',
        'note': f'validation fit of the model identified on the physical plant '
                f'({gap["identified"]["best"]}: num {gap["identified"]["num"]}, den '
                f'{gap["identified"]["den"]}); pmsm demo --plant physical --profile '
                f'{profile}, {seconds:.0f} s; tunes verified on the plant: {verdicts}; '
                f'{load_note()}'}}
    margins = gap.get('margins') or {}
    for where, m in margins.items():
        if not isinstance(m, dict) or where == 'gains' or m.get('phase_margin_deg') is None:
            continue
        what = (f'the ACS-PID loop at {profile} ({1.0 / margins.get("ts", 1e-3):g} Hz, '
                f'{m.get("io_delay", 0.0) * 1e3:.3g} ms delay; gains {margins["gains"]}) on the '
                + ('identified model (its own delay)' if where == 'identified' else
                   "physical plant's own small-signal model (small_signal_ss, order 9, the "
                   "profile's I/O delay)"))
        figs[f'physical_pid_phase_margin_deg_{where}{sfx}'] = {
            'value': m['phase_margin_deg'], 'unit': 'deg',
            'note': f'{what}: gain margin {m["gain_margin_db"]} dB, closed-loop |z|max '
                    f'{m["max_pole_magnitude"]:.4f} ({"stable" if m["stable"] else "unstable"})'}
        figs[f'physical_pid_gain_margin_db_{where}{sfx}'] = {
            'value': m['gain_margin_db'], 'unit': 'dB', 'note': f'{what} (goal >= 6 dB)'}
    g = margins.get('gains')
    if g and not sfx:
        from pmsm_bringup.experiments import experiment_metrics, make_experiment
        from pmsm_bringup.experiments.sim_gap import simulate_experiment
        from pmsm_common.drive import DRIVE
        from pmsm_daq_bridge.physical import PhysicalPlant, load_physical_drive

        d = load_physical_drive().with_(speed_filter_tau=0.0, ao_filter_tau=0.0)
        exp = make_experiment(1, DRIVE.speed_per_volt)
        t, y, _ = simulate_experiment(exp, PhysicalPlant(d), {'mode': 'pid', **g})
        m = experiment_metrics(exp, t, y)
        st = m['settling_time']
        figs['physical_test1_settling_ms_pid_without_speed_filters'] = {
            'value': None if st is None else st * 1e3, 'unit': 'ms',
            'note': f'Test 1 with the same ACS-PID gains on the physical plant with its speed '
                    f'filter and analog-output filter set to 0 (offline; overshoot '
                    f'{m["overshoot_percent"]:.1f} %): the lag those filters add is what the '
                    f'identified model misses'}
    # figure name -> the report's variant: fstpid is FSTOPID with its own ACS tune (as the
    # usb6008 group's figures), fstpid_default FSTOPID with the PID's gains, default Ke, Kde
    names = {'pid': 'pid', 'fstpid': 'fstpid_acs', 'fstpid_default': 'fstpid'}
    for n, row in gap['tests'].items():
        for ctrl, variant in names.items():
            if variant not in row:
                continue
            for where, key in (('physical', ''), ('identified', '_identified_model')):
                st = row[variant][where]['settling_time']
                figs[f'physical_test{n}_settling_ms_{ctrl}{key}{sfx}'] = {
                    'value': None if st is None else st * 1e3, 'unit': 'ms',
                    'note': (f'Test {n}, {variant} (ACS gains tuned on the identified model '
                             f'and verified on the plant), {profile}, overshoot '
                             f'{row[variant][where].get("overshoot_percent", math.nan):.1f} %, '
                             + ('on the physical plant (lockstep)' if not key else
                                'the same gains on the identified model (offline, the same '
                                'law)'))}
    return figs


NODE_RATES = (1000.0, 500.0, 250.0)
FIFO = ('-p', 'rt.policy:=fifo', '-p', 'rt.priority:=70')     # rt.threads process: all


def _misses_note(misses: list[str]) -> str:
    kinds = {}
    for x in misses:
        kind = x.split(' ')[1]
        kinds[kind] = kinds.get(kind, 0) + 1
    if not misses:
        return 'no period missed'
    return ('missed: ' + ', '.join(f'{k} {v}' for k, v in sorted(kinds.items()))
            + '; first: ' + '; '.join(misses[:4]))


def node_figures() -> dict:
    """sim_plant on the wall clock with the physical model beside the LTI one, same run: at
    1 kHz, 500 Hz and 250 Hz with the default settings, and at 1 kHz with every thread of the
    process at SCHED_FIFO 70 (rt.threads process), on the rclpy timer and (the physical model)
    on the loop thread; beside each rate, the machine's own limit (a bare sleeper,
    bench_plant.sleeper_on_time) at the same settings."""
    from bench_plant import NODE_SECONDS, node_period, sleeper_on_time

    figs = {}
    cases = [(rate, '') for rate in NODE_RATES] + [(NODE_RATES[0], 'fifo'),
                                                   (NODE_RATES[0], 'fifo_thread')]
    for rate, rt in cases:
        tag = ('' if rate == NODE_RATES[0] else f'_{rate:g}hz') + (f'_{rt}' if rt else '')
        loop = 'thread' if rt.endswith('thread') else 'timer'
        models = ('physical',) if loop == 'thread' else ('physical', 'lti')
        if loop == 'timer':
            bare = sleeper_on_time(rate, NODE_SECONDS, fifo=bool(rt))
            figs[f'physical_sim_plant_on_time_percent{tag}_machine'] = fig(
            bare['on_time'], '%',
            f'the machine\'s own limit beside the node figures: a bare Python process sleeping '
            f'to absolute deadlines at {rate:g} Hz for {NODE_SECONDS:g} s '
            f'({"SCHED_FIFO 70" if bare["fifo"] else "SCHED_OTHER"}), no ROS, no work: '
            f'periods it woke within half a period of the deadline; worst '
            f'{bare["worst_us"]:.0f} us; {load_note()}')
        for m in models:
            r = node_period('events', loop, rate_hz=rate,
                            extra=('-p', f'model:={m}', *(FIFO if rt else ())))
            name = tag + ('' if m == 'physical' else '_lti')
            a = r['account']
            what = (f'sim_plant model={m}, {rate:g} Hz wall (events, wall_loop {loop}, '
                    + ('every thread of the process SCHED_FIFO 70' if rt else 'default settings')
                    + f'), {NODE_SECONDS:g} s')
            stamps = (f'stamp periods p50 {r["st"][0]:.0f} / p99 {r["st"][1]:.0f} / max '
                      f'{r["st"][2]:.0f} us, {r["late"]:.2f}% over 1.1 periods, node CPU '
                      f'{r["cpu"]:.0f}% of a core, load average {r["load"]:.1f} on '
                      f'{os.cpu_count()} cores')
            figs[f'physical_sim_plant_on_time_percent{name}'] = fig(
                r['on_time'], '%',
                f'{what}: periods whose sample was taken within half a period of its deadline '
                f'and whose work ended within the period, by the plant\'s own account '
                f'(~/status over the measured seconds: periods {a.get("periods")}, late '
                f'{a.get("late")}, overruns {a.get("overruns")}, skipped {a.get("skipped")}); '
                f'its work p99 {r["io_us_p99"]:.0f} us (worst 1 s window); '
                f'{_misses_note(r["misses"])}; {stamps}')
            if not (tag or rt):
                figs[f'physical_sim_plant_period_us_p99{name}'] = fig(
                    r['st'][1], 'us', f'{what}: {stamps}, {r["n"]} samples')
    return figs


def complete() -> bool:
    """False when ``PMSM_BENCH_PHYSICAL_DEMO=0`` left the demo's figures out (they are kept)."""
    return RUN_DEMO


def run() -> dict:
    figs = core_figures()
    figs.update(oracle_figures())
    figs.update(lti_trade_off_figures())
    figs.update(drive_test2_figures())
    figs.update(node_figures())
    if RUN_DEMO:
        for profile in DEMO_PROFILES:
            figs.update(demo_figures(profile))
    return figs


if __name__ == '__main__':
    main(run)
