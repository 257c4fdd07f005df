"""The sim-to-model gap of a run on the physical plant (``pmsm demo --plant physical``).

The demo identifies a model from the physical plant's chirp, tunes on that model and runs
Tests 1-3 on the physical plant. This module runs the same tests with the same gains on the
identified model, offline (no rclpy): the controller law of ``pmsm_controller.law`` (the one
the node runs) against :class:`pmsm_daq_bridge.plant.Plant` with the identified ``num/den``,
the USB-6008 converters and the load where the tuner's model has it on that plant: on the
physical drive none at the command, as the drive's own speed loop takes the load up
(:func:`pmsm_common.drive.plant_load_path`; the tuner was given the same). Sample ``k``: measure
``y[k]``, the law answers ``u[k]`` for the reference in force at ``k Ts``, the plant advances
one period under ``u[k]`` and the load in force (the lockstep contract).

:func:`compute_gap` writes ``sim_gap.json``; the report's section 6 shows it
(:func:`pmsm_bringup.experiments.report.comparisons.sim_gap_markdown`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from pmsm_common.drive import DRIVE

from .paper_tests import METRIC_KEYS, Experiment, experiment_metrics, make_experiment
from .variants import VARIANTS

__all__ = ['simulate_experiment', 'compute_gap']


def simulate_experiment(exp: Experiment, plant, controller: dict,
                        ts: float = DRIVE.ts) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One test, offline, from rest: ``(t, speed [rad/s], u [V])``.

    ``plant``: :class:`pmsm_daq_bridge.plant.Plant` or
    :class:`pmsm_daq_bridge.physical.PhysicalPlant`.

    ``controller``: ``mode`` (pid | fstpid) and the gains ``kp, ki, kd`` (and any other of
    :data:`pmsm_controller.controllers.TUNABLE`: ``ke``, ``kde``, the fuzzy output scales,
    ``setpoint_weight``); the other settings are the law's defaults (those of
    config/fstpid_controller.yaml).
    """
    from pmsm_controller.rules import load_rules

    from pmsm_controller import controllers, law

    n = int(round(exp.duration / ts))
    t = np.arange(n) * ts
    r = exp.reference_at(t)
    load = np.full(n, exp.segments[0][2])
    for t0, _, tl in exp.segments[1:]:
        load = np.where(t >= t0 - 1e-12, tl, load)
    kw = {k: float(controller[k]) for k in controllers.TUNABLE
          if k in controller and k not in ('kp', 'ki', 'kd')}
    params = law.pack_params(float(controller['kp']), float(controller['ki']),
                             float(controller['kd']), **kw)
    opts = law.pack_options(mode=str(controller.get('mode', 'pid')), batch=1)
    tables = load_rules()
    state = law.init_state(1)
    x = plant.initial_state(1)
    speed, u_out = np.empty(n), np.empty(n)
    u_eff = np.zeros(1)     # the input of the period before (as sim_plant measures)
    physical = getattr(plant, 'kind', 'lti') == 'physical'
    for k in range(n):
        y, _ = plant.measure(x, u_eff)
        speed[k] = y[0]
        u, state, _ = law.step(params, opts, tables, r[k], y[0], ts, state)
        applied, _ = plant.command(u)
        u_out[k] = applied[0]
        if physical:
            x = plant.advance(x, applied, load[k])
        else:
            u_eff = plant.effective_input(applied, load[k])
            x = plant.advance(x, u_eff)
    return t, speed, u_out


def _identified_plant(ident: dict, spv: float, ts: float, kind: str = 'physical'):
    from pmsm_common.drive import plant_load_gain
    from pmsm_daq_bridge.plant import Plant

    num = [float(v) / spv for v in ident['num']]
    den = [float(v) for v in ident['den']]
    gl = plant_load_gain(kind, ident['num'], den, spv, DRIVE.motor)
    return Plant(num, den, ts, speed_per_volt=spv, load_gain=gl, max_speed=DRIVE.max_speed)


def _margins(ident: dict, results: dict, spv: float, ts: float, physical_drive) -> dict:
    """Margins of the PID loop (the ACS gains) at the run's period on the identified model
    with its own input delay, and on the physical plant's own small-signal model
    (:func:`pmsm_daq_bridge.physical.small_signal_ss`, the state space: its polynomials reach
    1e28) with the drive profile's I/O delay, as the plant node applies it."""
    from pmsm_acs_tuner.margins import pid_loop_analysis
    from pmsm_controller.law import DEFAULTS
    from pmsm_daq_bridge.physical import load_physical_drive, small_signal_zpk
    from pmsm_identification.realization import Zpk

    tf = DEFAULTS['d_filter_tau']   # the law's default, as simulate_experiment runs it

    pid = next((r for r in results.values() if r['controller'] == 'pid'), None)
    if pid is None:
        return {}
    g = pid['gains']
    zpk = small_signal_zpk(load_physical_drive(physical_drive))
    physical = Zpk(zpk.zeros, zpk.poles, zpk.gain * spv)          # V -> rad/s
    io_delay = float(DRIVE.timing.io_delay_s)
    out = {'gains': {k: g[k] for k in ('kp', 'ki', 'kd')}, 'ts': ts}
    for where, model, den, delay in (
            ('identified', ident['num'], ident['den'], float(ident.get('delay_s') or 0.0)),
            ('physical_small_signal', physical, None, io_delay)):
        a = pid_loop_analysis(model, den, g['kp'], g['ki'], g['kd'], ts, tf, delay)
        out[where] = {k: a[k] for k in ('gain_margin_db', 'phase_margin_deg',
                                        'gain_crossover_rad_s', 'max_pole_magnitude',
                                        'stable', 'io_delay')}
    return out


def compute_gap(run: Path | str, spv: float = DRIVE.speed_per_volt, ts: float = DRIVE.ts,
                duration: float | None = None, t_step: float | None = None,
                physical_drive: str | None = None, plant: str = 'physical') -> dict:
    """Tests on the physical plant (the run's ``experiments/*/result.json``) beside the same
    gains on the identified model, and the PID loop's margins on both; writes and returns
    ``sim_gap.json``. ``physical_drive``: the plant's parameter file (None: packaged);
    ``plant``: the kind of plant the run's tests ran on, whose load path the identified model
    gets (:func:`pmsm_common.drive.plant_load_path`)."""
    import warnings

    import scipy.signal

    run = Path(run)
    ident = json.loads((run / 'identify.json').read_text())
    results = {}
    for f in sorted((run / 'experiments').glob('*/result.json')):
        res = json.loads(f.read_text())
        results[res['name']] = res
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', scipy.signal.BadCoefficients)
        model = _identified_plant(ident, spv, ts, plant)
    kw = {k: v for k, v in (('duration', duration), ('t_step', t_step)) if v is not None}
    tests: dict = {}
    traces = {}
    for name, res in results.items():
        n = int(res['test'])
        variant = name.split('_', 1)[1]
        if variant not in VARIANTS:
            continue
        exp = make_experiment(n, spv, **kw)
        ctrl = {'mode': res['controller'], **res['gains']}
        t, y, u = simulate_experiment(exp, model, ctrl, ts)
        m = experiment_metrics(exp, t, y)
        tests.setdefault(str(n), {})[variant] = {
            # a result recorded before a metric existed (delay_time) lacks it
            'physical': {k: res['metrics'][k] for k in METRIC_KEYS if k in res['metrics']},
            'identified': {k: m[k] for k in METRIC_KEYS},
            'gains': res['gains'],
        }
        traces[name] = (t, y, u)
    best = ident.get('best')
    fits = ident.get('mean_fit_percent') or {}
    gap = {
        'plant': plant,
        'identified': {'best': best, 'num': ident.get('num'), 'den': ident.get('den')},
        'identified_fit_percent': fits.get(best),
        'fit_percent_by_structure': fits,
        'tests': dict(sorted(tests.items())),
        'margins': _margins(ident, results, spv, ts, physical_drive),
    }
    (run / 'sim_gap.json').write_text(json.dumps(gap, indent=2) + '\n')
    np.savez_compressed(run / 'sim_gap_traces.npz',
                        **{f'{k}_{q}': v[i] for k, v in traces.items()
                           for i, q in enumerate(('t', 'speed', 'u'))})
    return gap
