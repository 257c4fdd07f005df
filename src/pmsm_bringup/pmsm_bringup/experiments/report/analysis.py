"""What the report reads from a run folder and computes from it (no rclpy, no plots, no text).

:func:`read_run` gathers a run folder into a :class:`RunData`; the rest are the computations
of the report's sections: the loop analysis of the recorded PID (:func:`loop_analysis`), the
time-optimal bounds (:func:`time_optimal_bounds`), the error removal time, the rate a run had,
and the summary the comparison of two runs takes (:func:`run_summary`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pmsm_common.drive import DRIVE, load_gain

from ..paper_tests import Trace, make_experiment
from ..variants import BASE, VARIANTS, tune_types

__all__ = ['TABLE1', 'TABLE2', 'RunData', 'read_run', 'load_json', 'pid_tf', 'loop_analysis',
           'run_io_delay', 'continuous_poles', 'error_removal_time', 'variant_metrics',
           'measured_rate_hz',
           'paper_units', 'run_experiments', 'recorded_controllers', 'run_bags', 'loop_settings',
           'time_optimal_bounds', 'run_summary']

TABLE1 = ({'k': DRIVE.model.num[0], 'a': DRIVE.model.den[0], 'b': DRIVE.model.den[1],
           'c': DRIVE.model.den[2]}
          if len(DRIVE.model.num) == 1 and len(DRIVE.model.den) == 3 else {})
"""The drive profile's nominal model (the paper's Table 1 on the default profile), speed-V per
command V, as ``k / (a s^2 + b s + c)`` ({} when the profile's model is not of that form)."""
TABLE2 = {'kp': 60.0, 'ki': 20.0, 'kd': 3.0}
"""The paper's ACS gains (Table 2), in the paper's units (V of command per V of speed)."""


def load_json(path: Path):
    """The JSON document in ``path``; None if it is missing or unreadable."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


@dataclass
class RunData:
    """A run folder as the report's sections read it.

    ``tunes`` maps each tunable type (:func:`pmsm_bringup.experiments.variants.tune_types`,
    the base first) to its ``tune_<type>.json`` (None if missing); ``exps`` each experiment's
    name to ``(result.json, Trace or None)``; ``recorded`` each experiment's recorded controller
    parameters; ``settings`` the ``(experiment, parameters)`` the loop analysis takes
    (:func:`loop_settings`, None without them), and ``ctl``, ``ts``, ``u_limits`` from them.
    ``timeopt``: the report computes the time-optimal bounds (an LP per test).
    """

    run: Path
    figs: Path
    meta: dict
    spv: float
    ident: dict | None
    tunes: dict[str, dict | None]
    exps: dict
    bags: list
    recorded: dict[str, dict]
    settings: tuple[str, dict] | None
    io_delay: float
    timeopt: bool = True
    ctl: dict | None = field(init=False)
    ts: float | None = field(init=False)
    u_limits: tuple[float, float] | None = field(init=False)

    def __post_init__(self) -> None:
        self.ctl = self.settings[1] if self.settings else None
        self.ts = 1.0 / float(self.ctl['rate_hz']) if self.ctl else None
        self.u_limits = ((float(self.ctl['u_min']), float(self.ctl['u_max'])) if self.ctl
                         else None)


def read_run(run: Path, speed_per_volt: float, timeopt: bool = True) -> RunData:
    """Everything the report reads from the run folder ``run`` (``figures/`` made if absent).
    ``speed_per_volt``: used when ``run.json`` holds none."""
    figs = run / 'figures'
    figs.mkdir(exist_ok=True)
    meta = load_json(run / 'run.json') or {}
    recorded = recorded_controllers(run)
    return RunData(run=run, figs=figs, meta=meta,
                   spv=float(meta.get('speed_per_volt', speed_per_volt)),
                   ident=load_json(run / 'identify.json'),
                   tunes={t: load_json(run / f'tune_{t}.json') for t in tune_types()},
                   exps=run_experiments(run), bags=run_bags(run), recorded=recorded,
                   settings=loop_settings(recorded), io_delay=run_io_delay(meta),
                   timeopt=timeopt)


def pid_tf(kp: float, ki: float, kd: float, ts: float, tf: float):
    """The controller's discrete PID as a python-control transfer function (the package
    docstring)."""
    import control

    z = control.tf([1.0, 0.0], [1.0], ts)
    a = ts / (tf + ts)
    c = kp + ki * ts / (z - 1)
    if kd:
        c = c + kd * (a / ts) * (z - 1) / (z - (1 - a))
    return c


def loop_analysis(num, den, kp: float, ki: float, kd: float, ts: float, tf: float,
                  io_delay: float = 0.0) -> dict:
    """Margins and closed-loop poles of the discrete PID loop on ``num/den``.

    The tuner's own analysis (:func:`pmsm_acs_tuner.margins.pid_loop_analysis`): ZOH plant
    with the I/O delay ``io_delay`` (whole and fractional periods), the controller's discrete
    law.

    Parameters
    ----------
    num, den : sequence of float
        Plant ``G(s)`` [output unit per V], e.g. rad/s per V.
    kp, ki, kd : float
        Gains in the matching units (V per output unit, ...).
    ts : float [s]
    tf : float [s]
        Derivative filter time constant.
    io_delay : float >= 0 [s]
        From the speed sample to the command at the drive.

    Returns
    -------
    dict
        ``gain_margin`` (ratio and dB), ``phase_margin_deg``, crossover frequencies [rad/s],
        ``modulus_margin``, ``max_pole_magnitude`` and ``stable`` of the closed loop, the
        ultimate gain and period, ``ts``, ``io_delay`` (None where not finite).
    """
    from pmsm_acs_tuner.margins import pid_loop_analysis

    return pid_loop_analysis(num, den, kp, ki, kd, ts, tf, io_delay=io_delay)


def run_io_delay(meta: dict) -> float:
    """The I/O delay of a run [s]: its ``run.json`` ``profile.io_delay_ms``, else that of the
    packaged profile it names (``profile.name``), else the active profile's."""
    from pmsm_common.drive import ProfileError, load_profile

    prof = meta.get('profile')
    prof = {'name': prof} if isinstance(prof, str) else (prof if isinstance(prof, dict) else {})
    v = prof.get('io_delay_ms')
    if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0:
        return float(v) * 1e-3
    name = prof.get('name')
    if isinstance(name, str) and name:
        try:
            return load_profile(name).timing.io_delay_s
        except ProfileError:
            pass
    return DRIVE.timing.io_delay_s


def continuous_poles(num, den, kp: float, ki: float, kd: float) -> np.ndarray:
    """Closed-loop poles of the ideal continuous PID ``Kp + Ki/s + Kd s`` on ``num/den``."""
    num = np.asarray(num, float)
    den = np.asarray(den, float)
    char = np.polyadd(np.polymul(den, [1.0, 0.0]), np.polymul(num, [kd, kp, ki]))
    return np.roots(char)


def error_removal_time(t, y, r: float, amp: float, t_step: float, band: float = 0.01):
    """Time from ``t_step`` after which ``|r - y| < band |amp|`` for good [s] (None: never)."""
    t = np.asarray(t)
    y = np.asarray(y)
    sel = t >= t_step - 1e-9
    t, y = t[sel], y[sel]
    out = np.abs(r - y) >= band * abs(amp)
    if not out.any():
        return 0.0
    last = int(np.nonzero(out)[0][-1])
    if last >= t.size - 1:
        return None
    return float(t[last + 1] - t_step)


def variant_metrics(r: RunData, n: int) -> dict[str, dict]:
    """``{variant: metrics}`` of test ``n`` in the variants' order: each run's result.json
    metrics and, with its trace, :func:`error_removal_time` (``error_removal_time``)."""
    exp = make_experiment(n, r.spv)
    rows = {}
    for v in VARIANTS:
        rt = r.exps.get(f'test{n}_{v}')
        if rt is None:
            continue
        res, tr = rt
        m = dict(res['metrics'])
        if tr is not None:
            m['error_removal_time'] = error_removal_time(
                tr.t, tr.speed, exp.reference, exp.reference - exp.y0, exp.t_step)
        rows[v] = m
    return rows


def measured_rate_hz(t) -> float | None:
    """The rate a run actually had: ``1 / median(diff(t))`` of its sample stamps [Hz]."""
    t = np.asarray(t, dtype=float)
    d = np.diff(t[np.isfinite(t)])
    d = d[d > 0]
    return float(1.0 / np.median(d)) if d.size else None


def paper_units(model: dict, spv: float) -> dict | None:
    """``k, a, b, c`` of a second-order model in the paper's units (a = 1)."""
    num = [x for x in model.get('num', []) if x != 0]
    den = model.get('den', [])
    if len(den) != 3 or len(num) != 1:
        return None
    return {'k': num[0] / spv / den[0], 'a': 1.0, 'b': den[1] / den[0], 'c': den[2] / den[0]}


def run_experiments(run: Path) -> dict:
    """``{experiment name: (result.json, Trace or None)}`` of a run folder (an experiment
    without a readable result.json is left out)."""
    out = {}
    for d in sorted((run / 'experiments').glob('*')):
        res = load_json(d / 'result.json')
        if res is None:
            continue
        tr = Trace.from_npz(d / 'trace.npz') if (d / 'trace.npz').exists() else None
        out[d.name] = (res, tr)
    return out


def recorded_controllers(run: Path | str, node: str | None = None) -> dict[str, dict]:
    """The controller's parameters recorded in each experiment's bag of a run folder.

    Returns ``{experiment name: parameters}`` (the parameters in force at the end of the run,
    :func:`pmsm_bags.recorded_run.recorded_parameters`); an experiment without a readable bag
    or without the controller's parameter events is left out.
    """
    from pmsm_bags.bag import BagError
    from pmsm_bags.recorded_run import CONTROLLER, recorded_parameters

    out = {}
    for d in sorted((Path(run) / 'experiments').glob('*')):
        if (d / 'bag').is_dir():
            try:
                out[d.name] = recorded_parameters(str(d / 'bag'), node or CONTROLLER)
            except BagError:
                continue
    return out


def run_bags(run: Path | str) -> list[tuple[Path, Path, int | None]]:
    """Every bag of a run folder (the identification's chirp, each experiment's run, a kept
    incomplete recording): ``(bag folder, its .mcap file, messages)``, the paths relative to
    the run folder; ``messages`` from its metadata.yaml (None if unreadable)."""
    from pmsm_bags.bag import BagError, find_mcap, read_metadata

    run = Path(run)
    out = []
    for meta in sorted(run.rglob('metadata.yaml')):
        try:
            d, mcap = find_mcap(meta.parent)
        except BagError:
            continue
        try:
            count = int(read_metadata(d).get('message_count'))
        except (BagError, TypeError, ValueError):
            count = None
        out.append((d.relative_to(run), mcap.relative_to(run), count))
    return out


def loop_settings(recorded: dict[str, dict]) -> tuple[str, dict] | None:
    """``(experiment, parameters)`` of the first base-variant (ACS-PID) run whose bag holds
    every setting the loop analysis needs (``rate_hz``, ``d_filter_tau``, limits, gains)."""
    need = ('kp', 'ki', 'kd', 'rate_hz', 'd_filter_tau', 'u_min', 'u_max')
    for n in (1, 2, 3):
        p = recorded.get(f'test{n}_{BASE}')
        if p and all(isinstance(p.get(k), (int, float)) for k in need) and p['rate_hz'] > 0:
            return f'test{n}_{BASE}', p
    return None


def time_optimal_bounds(model_num, model_den, spv: float, ts: float,
                        u_limits: tuple[float, float]) -> dict:
    """The time-optimal settling bound of each test on the model (``{test: {settling_time,
    u, y, ts, lp_solves, load_gain}}``; a test the LP cannot bound is left out)."""
    from ..time_optimal import time_optimal_settling

    out = {}
    try:
        gl = load_gain([x / spv for x in model_num], model_den, spv, DRIVE.motor)
    except ValueError:
        gl = 0.0
    for n in (1, 2, 3):
        exp = make_experiment(n, spv)
        load = exp.segments[-1][2]
        try:
            res = time_optimal_settling(model_num, model_den, ts, exp.reference, exp.y0,
                                        u_limits=u_limits, load_offset=gl * load, hold=0.3,
                                        t_max=min(1.0, exp.duration - exp.t_step - 0.3))
        except ValueError:
            continue
        out[n] = {'settling_time': res.settling_time, 'u': res.u, 'y': res.y, 'ts': res.ts,
                  'lp_solves': res.lp_solves, 'load_gain': gl}
    return out


def run_summary(run: Path, spv: float, timeopt: bool = True) -> dict:
    """What the comparison of two runs needs from one run folder: its profile, its rate and
    I/O delay as recorded, the discrete margins of its ACS-PID loop, each experiment's
    settling time, overshoot and IAE, and the time-optimal settling bound of each test at the
    recorded rate."""
    meta = load_json(run / 'run.json') or {}
    ident = load_json(run / 'identify.json') or {}
    settings = loop_settings(recorded_controllers(run))
    out = {'profile': (meta.get('profile') or {}).get('name', '?'), 'rate_hz': None,
           'io_delay_ms': None, 'margins': None, 'tests': {}, 'bounds': {}}
    for name, (res, _) in run_experiments(run).items():
        m = res.get('metrics', {})
        out['tests'][name] = {k: m.get(k) for k in ('settling_time', 'overshoot_percent', 'iae')}
    if not settings or not ident.get('num'):
        return out
    ctl = settings[1]
    ts = 1.0 / float(ctl['rate_hz'])
    delay = run_io_delay(meta)
    out.update(rate_hz=float(ctl['rate_hz']), io_delay_ms=delay * 1e3)
    out['margins'] = loop_analysis(ident['num'], ident['den'], float(ctl['kp']),
                                   float(ctl['ki']), float(ctl['kd']), ts,
                                   float(ctl['d_filter_tau']), delay)
    if timeopt:
        lim = (float(ctl['u_min']), float(ctl['u_max']))
        out['bounds'] = {n: b['settling_time'] for n, b in
                         time_optimal_bounds(ident['num'], ident['den'], spv, ts, lim).items()}
    return out
