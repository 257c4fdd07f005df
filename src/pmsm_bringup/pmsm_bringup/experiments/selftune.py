"""Where self-tuning should pay: the fuzzy self-tuner against a fixed PID on a drive whose
inertia and load change, tuned on one scenario set and judged on a held-out one (no rclpy).

The paper's reason for a self-tuner is a drive whose load and inertia change. The scenarios
here (:func:`scenario_set`): from rest to 2 V of speed signal (``r0 = 2 speed_per_volt``)
with no load, then at ``t_load`` (0.5 s of 1 s) a load step from 0 to ``T`` N m, on the drive
with its inertia times ``m``. ``m`` in {0.5, 2, 4} and ``T`` in {0.5, 1.0} N m (up to the
rated torque: Table 3's standstill torque ``M_0 = K_t I_0 = 1 N m``), split in a checkerboard
so that every inertia and every load step is on both sides, but no pair twice::

    tune set      (x0.5, 0.5 N m)  (x2, 1.0 N m)  (x4, 0.5 N m)
    held-out set  (x0.5, 1.0 N m)  (x2, 0.5 N m)  (x4, 1.0 N m)

On two plants (:func:`run_trial`):

* ``lti``: the Table 1 model as the drive's closed speed loop, ``k / (s^2 + b s + c)``: the
  drive's PI speed loop closed around an inertia ``J`` makes ``k``, ``b`` and ``c`` all
  proportional to ``1 / J`` (the static gain ``k / c`` stays), so inertia ``x m`` is the
  scenario factors ``k = b = c = 1 / m``; the load acts as an input disturbance through the
  profile's load gain. Tuned and judged on the tuner's closed loop of that plant.
* ``physical``: the physical drive model (:mod:`pmsm_daq_bridge.physical`; its inertia
  ``Jm + Jg + J_load`` times ``m``, the drive variants made as in
  :mod:`pmsm_bringup.experiments.commissioning`). Tuned on the drive's own small-signal model
  at each scenario's inertia (the scenario's ``system``; the load there an input disturbance
  through the profile's load gain), judged on the nonlinear drive itself (current loop and
  limit, friction, speed filters, converters; the load on the shaft), sample by sample through
  the controller's own per-sample handling (:class:`~.commissioning.SimulatedPlantIO`).

Each plant gets four tunes on the tune set with the margin requirement: the PID and FSTOPID
by the ACS (FSTOPID seeded from the best PID, so never worse on the tune set) and by
``scipy.optimize.differential_evolution`` at the same number of evaluations (FSTOPID's DE
started from the same PID). Each is judged on the held-out set by the same J
(:func:`pmsm_acs_tuner.cost.scenario_cost`: the paper's five criteria, and after the load
step the peak deviation and recovery time) and by Pareto dominance over the criteria.
"""

from __future__ import annotations

import math
import time
import warnings

import numpy as np
from pmsm_common.drive import DRIVE

__all__ = ['INERTIA', 'LOAD_STEPS', 'TUNE_SET', 'HELD_OUT_SET', 'METHODS', 'PLANTS', 'PARETO_KEYS',
           'scenario_set', 'run_trial', 'judge_physical']

INERTIA = (0.5, 2.0, 4.0)
"""Inertia factors of the drive."""
LOAD_STEPS = (0.5, 1.0)
"""Load steps [N m], up to the rated torque (Table 3: M_0 = 1 N m)."""
TUNE_SET = ((0.5, 0.5), (2.0, 1.0), (4.0, 0.5))
"""(inertia factor, load step [N m]) of the scenarios the tunes see."""
HELD_OUT_SET = ((0.5, 1.0), (2.0, 0.5), (4.0, 1.0))
"""(inertia factor, load step [N m]) of the scenarios the tunes are judged on."""
PARETO_KEYS = ('rise_time', 'overshoot_percent', 'settling_time', 'steady_state_error_percent',
               'delay_time', 'peak_deviation_percent', 'recovery_time')
"""The criteria of the Pareto verdict: the paper's five (``cost.CRITERIA``) and the two the J
cost weighs after a load step."""
METHODS = ('acs', 'de')
PLANTS = ('lti', 'physical')
DURATION = 1.0
T_LOAD = 0.5
# what the trial's rows keep of a scenario report
_ROW = ('cost', 'rise_time', 'overshoot_percent', 'settling_time', 'steady_state_error_percent',
        'delay_time', 'iae', 'peak_deviation_percent', 'recovery_time')


def _drive(m: float):
    from pmsm_daq_bridge.physical import load_physical_drive

    d = load_physical_drive()
    return d.with_(jm=d.jm * m, jg=d.jg * m, j_load=d.j_load * m)


def scenario_set(pairs, plant: str = 'lti', name: str = 'inertia_load',
                 speed_per_volt: float = DRIVE.speed_per_volt, duration: float = DURATION,
                 t_load: float = T_LOAD):
    """The scenarios of ``pairs`` ((inertia factor, load step [N m]), ...) on ``plant``
    (module docstring), combined by their mean."""
    from pmsm_acs_tuner.scenarios import Scenario, ScenarioSet

    if plant not in PLANTS:
        raise ValueError(f'plant must be one of {PLANTS}, got {plant!r}')
    r0 = 2.0 * speed_per_volt
    out = []
    for m, tl in pairs:
        if not (m > 0 and tl > 0):
            raise ValueError(f'inertia factor and load step must be > 0, got {(m, tl)!r}')
        kw = ({'k': 1.0 / m, 'b': 1.0 / m, 'c': 1.0 / m} if plant == 'lti' else
              {'system': _small_signal(m)})
        out.append(Scenario(f'j{m:g}_load{tl:g}', ((0.0, r0),), ((0.0, 0.0), (t_load, tl)),
                            duration, **kw))
    return ScenarioSet(tuple(out), 'sum', name)


_SMALL: dict[float, object] = {}


def _small_signal(m: float):
    """The physical drive's small-signal model at inertia ``x m``, in rad/s per V (as
    ``pmsm tune --model physical-small-signal``: the state space times speed_per_volt)."""
    from pmsm_daq_bridge.physical import small_signal_ss

    if m not in _SMALL:
        _SMALL[m] = small_signal_ss(_drive(m)).scaled(DRIVE.speed_per_volt)
    return _SMALL[m]


def _de(tuner, evaluations: int, seed: int, x0=None) -> tuple[np.ndarray, float, int]:
    """scipy's differential evolution on the tuner's box at about ``evaluations``
    evaluations (popsize 15 per gain), from ``x0`` when given."""
    import scipy.optimize as so

    box = [(0.0, float(v)) for v in tuner.encoding.max_value]
    pop = 15 * len(box)
    before = tuner.evaluations
    kw = {} if x0 is None else {'x0': np.clip(x0, 0.0, [b for _, b in box])}
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        res = so.differential_evolution(lambda g: tuner.cost_fn(g.T), box, seed=seed,
                                        maxiter=max(1, round(evaluations / pop) - 1),
                                        popsize=15, tol=0.0, polish=False, vectorized=True,
                                        updating='deferred', **kw)
    return np.asarray(res.x, dtype=float), float(res.fun), tuner.evaluations - before


def _rows(report: dict) -> dict:
    return {n: {k: row.get(k) for k in _ROW if k in row}
            for n, row in report['scenarios'].items()}


def judge_physical(gains: dict, target: str, held_out, seed: int = 0, spec=None) -> dict:
    """``gains`` of ``target`` on the nonlinear physical drive, each held-out scenario at its
    inertia (module docstring): ``{'cost', 'scenarios': {name: row}}`` with the tune's J and
    criteria of each window (:func:`pmsm_acs_tuner.cost.window_metrics`)."""
    from pmsm_acs_tuner.cost import CostSpec, scenario_cost, window_metrics
    from pmsm_controller.speed_controller import SpeedController
    from pmsm_daq_bridge.physical import PhysicalPlant

    from .commissioning import SimDrive, SimulatedPlantIO

    spec = CostSpec() if spec is None else spec
    base = dict(SpeedController().values)
    costs, rows = [], {}
    for sc in held_out.scenarios:
        m = float(sc.name.split('_')[0][1:])
        plant = PhysicalPlant(_drive(m), ts=DRIVE.ts)
        loop = SimulatedPlantIO(SimDrive(plant, load=sc.load[0][1], seed=seed),
                                {**base, **gains, 'mode': target})
        r, _ = sc.profile(plant.ts)
        n = r.size
        t = np.arange(n) * plant.ts
        y = np.empty(n)
        edges = [0, *(int(np.argmax(t >= tt - 1e-12)) for tt, _ in sc.load[1:]), n]
        for k0, k1, (_, tl) in zip(edges[:-1], edges[1:], sc.load, strict=True):
            loop.drive.load = float(tl)         # each load segment from its start
            y[k0:k1] = loop.loop(r[k0:k1])[0]
        wm = window_metrics(y[None, :], sc, plant.ts)
        c = float(scenario_cost(wm, sc, spec)[0])
        row = {'cost': c, **wm['step'].row(0)}
        for k in ('peak_deviation_percent', 'recovery_time', 'disturbance_iae'):
            if k in wm:
                row[k] = float(wm[k][0])
        rows[sc.name] = {k: row.get(k) for k in _ROW if k in row}
        costs.append(c)
    total = float(held_out.combine_costs(np.array(costs)[:, None], spec.worst)[0])
    return {'cost': total, 'scenarios': rows}


def run_trial(plant: str = 'lti', acs=None, seed: int = 0, threads: int = 2,
              de: bool = True) -> dict:
    """The trial on ``plant`` (module docstring): per tune (``pid_acs``, ``fstpid_acs``,
    ``pid_de``, ``fstpid_de``) its gains, tuned cost, held-out cost and rows; the verdicts of
    FSTOPID against the PID per held-out scenario and method. JSON-ready."""
    from pmsm_acs_tuner.acs import AcsParams
    from pmsm_acs_tuner.cost import dominance
    from pmsm_acs_tuner.tuner import TuneError, Tuner, json_safe

    acs = AcsParams(seed=seed) if acs is None else acs
    tune_set = scenario_set(TUNE_SET, plant, 'inertia_load_tune')
    held = scenario_set(HELD_OUT_SET, plant, 'inertia_load_held_out')
    model = (DRIVE.model_rad(),) if plant == 'lti' else (_small_signal(1.0),)
    args = (*model[0],) if plant == 'lti' else (model[0], None)
    t0 = time.perf_counter()
    tunes: dict[str, dict] = {}
    pid_gains = None
    for target in ('pid', 'fstpid'):
        tuner = Tuner(*args, acs=acs, target=target, threads=threads, scenarios=tune_set,
                      held_out=held)
        t1 = time.perf_counter()
        try:
            r = tuner.tune(pareto=False)
        except TuneError as exc:
            tunes[f'{target}_acs'] = {'refused': str(exc)}
            continue
        x = np.array([r.gains[n] for n in tuner.gain_names])
        tunes[f'{target}_acs'] = {'gains': r.gains, 'cost': r.cost,
                                  'evaluations': r.evaluations,
                                  'seconds': time.perf_counter() - t1,
                                  'seed': r.seed or None}
        if target == 'pid':
            pid_gains = dict(r.gains)
        if de:
            x0 = None
            if target == 'fstpid' and pid_gains is not None:
                x0 = np.array([{**pid_gains, 'ke': tuner.spec.ke, 'kde': tuner.spec.kde}.get(
                    n, 0.0) for n in tuner.gain_names])
            t1 = time.perf_counter()
            xd, cd, nd = _de(tuner, r.evaluations, seed, x0)
            ok = cd < tuner.cost_spec.worst
            tunes[f'{target}_de'] = ({'gains': dict(zip(tuner.gain_names, map(float, xd),
                                                        strict=True)),
                                      'cost': float(tuner.evaluate(xd[None, :])[0][0]),
                                      'evaluations': nd, 'seconds': time.perf_counter() - t1}
                                     if ok else {'refused': f'no candidate passed in {nd} '
                                                 'evaluations'})
        judged = [(f'{target}_acs', x)]
        if de and 'gains' in tunes[f'{target}_de']:
            judged.append((f'{target}_de', np.array([tunes[f'{target}_de']['gains'][n]
                                                     for n in tuner.gain_names])))
        for name, x_ in judged:
            t = tunes[name]
            ho = tuner.scenario_report(x_, held)
            t['tuned'] = _rows(tuner.scenario_report(x_, tune_set))
            if plant == 'lti':
                t['held_out'] = {'cost': ho['cost'], 'scenarios': _rows(ho)}
            else:
                t['held_out'] = judge_physical(t['gains'], target, held, seed,
                                               tuner.cost_spec)
                t['held_out_model'] = {'cost': ho['cost'], 'scenarios': _rows(ho)}
    verdicts = {}
    for meth in METHODS:
        a, b = tunes.get(f'fstpid_{meth}', {}), tunes.get(f'pid_{meth}', {})
        if 'held_out' not in a or 'held_out' not in b:
            continue
        per = {}
        for n, ra in a['held_out']['scenarios'].items():
            rb = b['held_out']['scenarios'][n]
            per[n] = {'cost': [ra['cost'], rb['cost']],
                      'fstpid_lower': bool(ra['cost'] < rb['cost']),
                      'pareto': dominance(ra, rb, PARETO_KEYS)}
        ca, cb = a['held_out']['cost'], b['held_out']['cost']
        verdicts[meth] = {'cost': [ca, cb],
                          'ratio': ca / cb if cb and math.isfinite(cb) else None,
                          'tuned_ratio': (a['cost'] / b['cost']) if b['cost'] else None,
                          'scenarios': per}
    return json_safe({'plant': plant, 'tune_set': tune_set.to_dict(),
                      'held_out_set': held.to_dict(), 'acs': {'ants': acs.ants,
                                                             'seed': seed},
                      'tunes': tunes, 'verdicts': verdicts,
                      'seconds': time.perf_counter() - t0})
