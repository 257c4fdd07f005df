"""The run report: Markdown with PNG figures, written into the run folder (no rclpy).

A run folder (``runs/<UTC time>/``, made by ``pmsm demo``) holds::

    run.json                      what ran, with which settings, how long each phase took
    identify.json                 the identification node's answer (chosen model, fits)
    identification/model.yaml     every fitted candidate; identification/figures/*.png
    tune_pid.json                 the tuner's answer for the PID gains (ACS)
    tune_fstpid.json              the tuner's answer with Ke, Kde tuned too (optional)
    experiments/<name>/           bag/, trace.npz, result.json per experiment
                                  (<name> = test<N>_<pid|fstpid|fstpid_acs>)

:func:`write_report` adds ``report.md`` and ``figures/``; the report links every bag of the run
(:func:`run_bags`: the folder and its ``.mcap`` file, relative to the report, the file Foxglove
and PlotJuggler open). The controller's settings are read
from what was recorded, never assumed: each experiment's bag holds the controller's parameters
(its ``/parameter_events``: gains, mode, ``rate_hz``, ``d_filter_tau``, ``u_min``, ``u_max``;
:func:`pmsm_bags.recorded_run.recorded_parameters`), and the loop analysis takes them from the
bag of the ACS-PID run. What it computes itself:

* the loop of the tuned PID as recorded, ``L(z) = C(z) P(z)`` at the recorded loop period
  ``Ts = 1 / rate_hz`` and the run's I/O delay (``run.json`` ``profile.io_delay_ms``,
  :func:`run_io_delay`), with ``P(z)`` the ZOH discretization of the identified model with
  that delay (:mod:`pmsm_acs_tuner.margins`) and
  ``C(z)`` the controller's discrete law as implemented in ``pmsm_controller.law`` (integral
  updated after the output, derivative through the first-order filter of the recorded time
  constant ``Tf = d_filter_tau``, backward Euler)::

      C(z) = Kp + Ki Ts / (z - 1) + Kd (a / Ts) (z - 1) / (z - (1 - a)),   a = Ts / (Tf + Ts)

  and its gain, phase and modulus margins and the closed-loop poles
  (:func:`pmsm_acs_tuner.margins.pid_loop_analysis`, the tuner's own check);
* the time-optimal settling bound of each test under the recorded output limits
  (:func:`pmsm_bringup.experiments.time_optimal.time_optimal_settling` on the identified
  model) and each controller's distance from it;
* the check of the paper's claim: per test, FSTOPID settles faster than the PID (2 % band) and
  removes the steady-state error faster (the time after which ``|e|`` stays below 1 % of the
  step, ``error_removal_time``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from urllib.parse import quote

import numpy as np
from pmsm_common.drive import DRIVE, load_gain

from .paper_tests import METRIC_KEYS, Trace, make_experiment

__all__ = ['TABLE1', 'TABLE2', 'pid_tf', 'loop_analysis', 'run_io_delay',
           'recorded_controllers', 'run_bags', 'run_summary', 'write_report',
           'error_removal_time']

TABLE1 = ({'k': DRIVE.model.num[0], 'a': DRIVE.model.den[0], 'b': DRIVE.model.den[1],
           'c': DRIVE.model.den[2]}
          if len(DRIVE.model.num) == 1 and len(DRIVE.model.den) == 3 else {})
"""The drive profile's nominal model (the paper's Table 1 on the default profile), speed-V per
command V, as ``k / (a s^2 + b s + c)`` ({} when the profile's model is not of that form)."""
TABLE2 = {'kp': 60.0, 'ki': 20.0, 'kd': 3.0}
"""The paper's ACS gains (Table 2), in the paper's units (V of command per V of speed)."""
VARIANTS = ('pid', 'fstpid', 'fstpid_acs')
LABELS = {'pid': 'ACS-PID', 'fstpid': 'FSTOPID (default Ke, Kde)',
          'fstpid_acs': 'FSTOPID (ACS-tuned Ke, Kde)'}
UNITS = {'rise_time': 's', 'overshoot_percent': '%', 'settling_time': 's',
         'steady_state_error': 'rad/s', 'iae': 'rad', 'error_removal_time': 's'}


def pid_tf(kp: float, ki: float, kd: float, ts: float, tf: float):
    """The controller's discrete PID as a python-control transfer function (module docstring)."""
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


def _load(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _fmt(v, digits: int = 4) -> str:
    if v is None:
        return 'n/a'
    if isinstance(v, bool):
        return 'yes' if v else 'no'
    if isinstance(v, (int, float)):
        if not math.isfinite(v):
            return 'n/a'
        if abs(v) < 1e-9:
            return '0'
        return f'{v:.{digits}g}'
    return str(v)


def _paper_units(model: dict, spv: float) -> dict | None:
    """``k, a, b, c`` of a second-order model in the paper's units (a = 1)."""
    num = [x for x in model.get('num', []) if x != 0]
    den = model.get('den', [])
    if len(den) != 3 or len(num) != 1:
        return None
    return {'k': num[0] / spv / den[0], 'a': 1.0, 'b': den[1] / den[0], 'c': den[2] / den[0]}


def _experiments(run: Path) -> dict:
    out = {}
    for d in sorted((run / 'experiments').glob('*')):
        res = _load(d / 'result.json')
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


def _link(path: Path, text: str | None = None) -> str:
    return f'[{text or path.name}]({quote(path.as_posix())})'


def _loop_settings(recorded: dict[str, dict]) -> tuple[str, dict] | None:
    """``(experiment, parameters)`` of the first ACS-PID run whose bag holds every setting the
    loop analysis needs (``rate_hz``, ``d_filter_tau``, limits, gains)."""
    need = ('kp', 'ki', 'kd', 'rate_hz', 'd_filter_tau', 'u_min', 'u_max')
    for n in (1, 2, 3):
        p = recorded.get(f'test{n}_pid')
        if p and all(isinstance(p.get(k), (int, float)) for k in need) and p['rate_hz'] > 0:
            return f'test{n}_pid', p
    return None


def _plot_tests(run: Path, figs: Path, exps: dict, spv: float,
                u_limits: tuple[float, float] | None) -> dict:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    colors = {'pid': 'tab:blue', 'fstpid': 'tab:red', 'fstpid_acs': 'tab:green'}
    out = {}
    for n in (1, 2, 3):
        have = [(v, exps[f'test{n}_{v}']) for v in VARIANTS if f'test{n}_{v}' in exps]
        have = [(v, rt) for v, rt in have if rt[1] is not None]
        if not have:
            continue
        exp = make_experiment(n, spv)
        names = {}
        for kind in ('speed', 'u'):
            zoom = exp.t_step if n > 1 else 0.0
            fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), gridspec_kw={'width_ratios': [3, 2]})
            for ax, (lo, hi) in zip(axes, ((0.0, exp.duration), (zoom - 0.02, zoom + 0.3)),
                                    strict=True):
                for v, (_res, tr) in have:
                    data = tr.speed if kind == 'speed' else tr.u
                    sel = (tr.t >= lo) & (tr.t <= hi)
                    ax.plot(tr.t[sel], data[sel], color=colors[v], lw=1.0, label=LABELS[v])
                if kind == 'speed':
                    tt = np.linspace(lo, hi, 600)
                    ax.plot(tt, exp.reference_at(tt), 'k--', lw=0.8, label='reference')
                    ax.set_ylabel('speed [rad/s]')
                else:
                    for lim in u_limits or ():
                        ax.axhline(lim, color='0.6', lw=0.6, ls=':')
                    ax.set_ylabel('controller output [V]')
                ax.set_xlim(lo, hi)
                ax.set_xlabel('time [s]')
                ax.grid(alpha=0.3)
            axes[0].set_title(f'Test {n}: {exp.description}', fontsize=9)
            axes[1].set_title('zoom after the step', fontsize=9)
            axes[0].legend(fontsize=7, loc='lower right' if kind == 'speed' else 'upper right')
            fig.tight_layout()
            name = f'test{n}_{kind}.png'
            fig.savefig(figs / name, dpi=110)
            plt.close(fig)
            names[kind] = name
        fz = [(v, tr) for v, (_res, tr) in have if v != 'pid' and 'kp_eff' in tr.state]
        pid = exps.get(f'test{n}_pid')
        if fz and pid is not None and pid[1] is not None:
            base = pid[1].state
            lo, hi = (exp.t_step - 0.02, exp.t_step + 0.3)
            fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
            for ax, key in zip(axes, ('kp_eff', 'ki_eff', 'kd_eff'), strict=True):
                for v, tr in [('pid', pid[1]), *fz]:
                    st = tr.state if v != 'pid' else base
                    if key not in st:
                        continue
                    sel = (st['t'] >= lo) & (st['t'] <= hi)
                    ax.step(st['t'][sel], st[key][sel], where='post', color=colors[v],
                            lw=1.0, label=LABELS[v])
                ax.set_title(key.replace('_eff', ' (effective)'), fontsize=9)
                ax.set_xlabel('time [s]')
                ax.grid(alpha=0.3)
            axes[0].legend(fontsize=7)
            fig.tight_layout()
            names['gains'] = f'test{n}_gains.png'
            fig.savefig(figs / names['gains'], dpi=110)
            plt.close(fig)
        out[n] = names
    return out


def _plot_convergence(figs: Path, tunes: dict) -> str | None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    series = []
    for label, t in tunes.items():
        h = (t or {}).get('history')
        if isinstance(h, dict):
            h = h.get('best_cost') or h.get('best')
        if isinstance(h, list) and h:
            vals = [x.get('best_cost', x.get('cost')) if isinstance(x, dict) else x for x in h]
            vals = [float(v) for v in vals if v is not None]
            if vals:
                series.append((label, vals))
    if not series:
        return None
    fig, ax = plt.subplots(figsize=(6.5, 3.5))
    for label, vals in series:
        ax.plot(np.arange(1, len(vals) + 1), vals, marker='.', lw=1.0, label=label)
    ax.set_xlabel('iteration')
    ax.set_ylabel('best cost so far')
    if all(v > 0 for _, vals in series for v in vals):
        ax.set_yscale('log')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title('ACS convergence', fontsize=9)
    fig.tight_layout()
    fig.savefig(figs / 'acs_convergence.png', dpi=110)
    plt.close(fig)
    return 'acs_convergence.png'


def _plot_pareto(figs: Path, both: list) -> str | None:
    """Settling time against IAE of the non-dominated candidates of each tune's archive
    (``pareto`` of the tune JSON), the returned gains marked."""
    fronts = [(n, t['pareto']) for n, t in both if (t.get('pareto') or {}).get('front')]
    if not fronts:
        return None
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for n, p in fronts:
        ts = [q['settling_time_max'] * 1e3 for q in p['front']]
        iae = [q['iae_sum'] for q in p['front']]
        line, = ax.plot(ts, iae, marker='o', ms=4, lw=1.0, drawstyle='steps-post',
                        label=f'{n}: front of {p.get("candidates", "?")} passing candidates')
        ch = p.get('chosen')
        if ch:
            ax.plot([ch['settling_time_max'] * 1e3], [ch['iae_sum']], marker='*', ms=12,
                    color=line.get_color(), ls='none', label=f'{n}: returned gains')
    ax.set_xlabel('longest settling time of the scenarios [ms]')
    ax.set_ylabel('IAE summed over the scenarios [rad]')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title('Non-dominated candidates of the ACS archives (same scenario cost)',
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(figs / 'acs_pareto.png', dpi=110)
    plt.close(fig)
    return 'acs_pareto.png'


def _plot_timeopt(figs: Path, bounds: dict, exps: dict, spv: float) -> str | None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    have = [n for n in (1, 2, 3) if bounds.get(n) and bounds[n].get('u') is not None]
    if not have:
        return None
    fig, axes = plt.subplots(2, len(have), figsize=(4 * len(have), 5), squeeze=False)
    for j, n in enumerate(have):
        b = bounds[n]
        exp = make_experiment(n, spv)
        t = exp.t_step + np.arange(b['y'].size) * b['ts']
        axes[0, j].plot(t, b['y'], 'k', lw=1.0, label='time-optimal')
        for v, c in (('pid', 'tab:blue'), ('fstpid', 'tab:red')):
            rt = exps.get(f'test{n}_{v}')
            if rt and rt[1] is not None:
                tr = rt[1]
                sel = (tr.t >= exp.t_step) & (tr.t <= t[-1])
                axes[0, j].plot(tr.t[sel], tr.speed[sel], color=c, lw=0.8, label=LABELS[v])
        axes[0, j].axhline(exp.reference, color='0.5', ls='--', lw=0.6)
        axes[0, j].set_title(f'Test {n}: settling bound {b["settling_time"] * 1e3:.0f} ms',
                             fontsize=9)
        axes[0, j].set_ylabel('speed [rad/s]')
        axes[1, j].step(t, b['u'], 'k', where='post', lw=0.8)
        axes[1, j].set_ylabel('u [V]')
        axes[1, j].set_xlabel('time [s]')
        for ax in axes[:, j]:
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(figs / 'time_optimal.png', dpi=110)
    plt.close(fig)
    return 'time_optimal.png'


def _bounds(model_num, model_den, spv: float, ts: float, u_limits: tuple[float, float]) -> dict:
    from .time_optimal import time_optimal_settling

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


def write_report(run: Path | str, speed_per_volt: float = DRIVE.speed_per_volt,
                 timeopt: bool = True) -> Path:
    """Write ``report.md`` and ``figures/*.png`` into the run folder; returns the report path."""
    run = Path(run)
    if not run.is_dir():
        raise FileNotFoundError(f'{run}: no such run folder')
    figs = run / 'figures'
    figs.mkdir(exist_ok=True)
    meta = _load(run / 'run.json') or {}
    spv = float(meta.get('speed_per_volt', speed_per_volt))
    ident = _load(run / 'identify.json')
    tunes = {'ACS-PID (Kp, Ki, Kd)': _load(run / 'tune_pid.json'),
             'ACS-FSTOPID (Kp, Ki, Kd, Ke, Kde)': _load(run / 'tune_fstpid.json')}
    exps = _experiments(run)
    bags = run_bags(run)
    recorded = recorded_controllers(run)
    settings = _loop_settings(recorded)
    ctl = settings[1] if settings else None
    ts = 1.0 / float(ctl['rate_hz']) if ctl else None
    io_delay = run_io_delay(meta)
    u_limits = (float(ctl['u_min']), float(ctl['u_max'])) if ctl else None
    L: list[str] = []
    w = L.append
    w(f'# Run report: {run.name}\n')
    if meta:
        prof = meta.get('profile') or {}
        if prof:
            w(f'Drive profile: **{prof.get("name", "?")}** ({_fmt(prof.get("rate_hz"))} Hz, '
              f'{prof.get("device", "?")}, I/O delay {_fmt(prof.get("io_delay_ms"))} ms '
              f'+- {_fmt(prof.get("io_jitter_ms"))} ms).\n')
        w(f'Clock: **{meta.get("clock", "?")}**; plant: **{meta.get("plant", "lti")}**; '
          f'started {meta.get("started", "?")}; '
          f'total {_fmt(meta.get("seconds"))} s. Command: `{meta.get("command", "")}`.\n')
        phases = meta.get('phases') or {}
        if phases:
            w('| phase | seconds |\n| --- | --- |')
            for k, v in phases.items():
                w(f'| {k} | {_fmt(v, 3)} |')
            w('')
        if meta.get('errors'):
            w('**Errors during the run:**\n')
            for e in meta['errors']:
                w(f'- {e}')
            w('')

    # -- identification --------------------------------------------------------------
    w('## 1. Identified model (vs Table 1)\n')
    model_num = model_den = None
    if ident:
        model_num, model_den = ident.get('num'), ident.get('den')
        w(f'Chosen structure: **{ident.get("best")}**. {ident.get("explanation", "")}\n')
        pu = _paper_units({'num': model_num, 'den': model_den}, spv)
        if pu and TABLE1:
            w('| coefficient | identified | Table 1 | difference |\n| --- | --- | --- | --- |')
            for k in ('a', 'b', 'c', 'k'):
                d = (pu[k] - TABLE1[k]) / TABLE1[k] * 100
                w(f'| {k} | {pu[k]:.5g} | {TABLE1[k]:.5g} | {d:+.2f} % |')
            w('')
        else:
            w(f'Model (rad/s per V): num = {model_num}, den = {model_den} (not second order, '
              'no coefficient-by-coefficient comparison with Table 1).\n')
        fits = ident.get('mean_fit_percent') or {}
        if fits:
            w('Mean validation fit (step, square, sine), per candidate: '
              + ', '.join(f'{k} {_fmt(v)} %' for k, v in fits.items()) + '\n')
        chirp = [b for b in bags if b[0].parts[:1] == ('identification',)]
        if chirp:
            w('The chirp experiment is recorded in ' + ', '.join(
                f'`{d}` ({_link(m)})' for d, m, _ in chirp) + '.\n')
        fdir = run / 'identification' / 'figures'
        for png in sorted(fdir.glob('*.png')) if fdir.is_dir() else []:
            w(f'![{png.stem}]({png.relative_to(run)})\n')
    else:
        w('_No identification result in this run (identify.json missing)._\n')

    # -- tuning ------------------------------------------------------------------------
    w('## 2. ACS tuning and the gains (vs Table 2)\n')
    conv = _plot_convergence(figs, tunes)
    if conv:
        w(f'![ACS convergence](figures/{conv})\n')
    tp = tunes['ACS-PID (Kp, Ki, Kd)']
    gains = (tp or {}).get('gains')
    if gains:
        w('Gains in the controller\'s units (V per rad/s of error) and in the paper\'s (V per '
          f'V of speed signal, times speed_per_volt = {spv:.5g}):\n')
        w('| gain | ACS here | paper units | Table 2 |\n| --- | --- | --- | --- |')
        for k in ('kp', 'ki', 'kd'):
            w(f'| {k} | {gains[k]:.5g} | {gains[k] * spv:.5g} | {TABLE2[k]:g} |')
        w('')
        w(f'ACS cost {_fmt(tp.get("cost"))}, {tp.get("evaluations", "?")} evaluations in '
          f'{_fmt(tp.get("seconds"))} s.')
        tf_ = tunes['ACS-FSTOPID (Kp, Ki, Kd, Ke, Kde)']
        if tf_ and tf_.get('gains'):
            g2 = tf_['gains']
            w(' FSTOPID tune: ' + ', '.join(f'{k} = {_fmt(v)}' for k, v in g2.items())
              + f' (cost {_fmt(tf_.get("cost"))}).')
        w('')
        _scenario_tables(w, figs, tp, tunes['ACS-FSTOPID (Kp, Ki, Kd, Ke, Kde)'])
    else:
        w('_No tuning result in this run (tune_pid.json missing)._\n')

    # -- margins -------------------------------------------------------------------------
    w('## 3. Gain and phase margins of the tuned PID loop\n')
    if ctl and model_num:
        tf = float(ctl['d_filter_tau'])
        la = loop_analysis(model_num, model_den, float(ctl['kp']), float(ctl['ki']),
                           float(ctl['kd']), ts, tf, io_delay)
        w(f'The controller as recorded in `experiments/{settings[0]}/bag` (its parameter '
          f'events): mode {ctl.get("mode", "?")}, kp = {_fmt(ctl["kp"])}, '
          f'ki = {_fmt(ctl["ki"])}, kd = {_fmt(ctl["kd"])}, rate_hz = {_fmt(ctl["rate_hz"])}, '
          f'd_filter_tau = {_fmt(tf)} s, output {_fmt(u_limits[0])}..{_fmt(u_limits[1])} V.'
          + ('' if not gains or all(gains[k] == ctl[k] for k in ('kp', 'ki', 'kd')) else
             ' These gains differ from the tuner\'s answer above.') + '\n')
        w(f'Discrete loop at {1 / ts:g} Hz with {io_delay * 1e3:g} ms I/O delay (ZOH plant '
          'from the identified model, the command reaching the drive that long after its '
          'speed sample; the controller\'s own discrete PID with its derivative filter of '
          f'{tf * 1e3:g} ms, no saturation):\n')
        w('| gain margin | phase margin | modulus margin | gain crossover | phase crossover | '
          'closed loop |\n| --- | --- | --- | --- | --- | --- |')
        w(f'| {_fmt(la["gain_margin_db"])} dB ({_fmt(la["gain_margin"])}x) | '
          f'{_fmt(la["phase_margin_deg"])} deg | {_fmt(la["modulus_margin"])} | '
          f'{_fmt(la["gain_crossover_rad_s"])} rad/s | '
          f'{_fmt(la["phase_crossover_rad_s"])} rad/s | max pole |z| = '
          f'{la["max_pole_magnitude"]:.4f} ({"stable" if la["stable"] else "UNSTABLE"}) |\n')
        pg = {k: v / spv for k, v in TABLE2.items()}
        lp = loop_analysis(model_num, model_den, pg['kp'], pg['ki'], pg['kd'], ts, tf,
                           io_delay)
        cp = continuous_poles(model_num, model_den, pg['kp'], pg['ki'], pg['kd'])
        w(f'The paper\'s Table 2 gains (60, 20, 3 in its units) on the same loop: max '
          f'closed-loop pole |z| = {lp["max_pole_magnitude"]:.3f} '
          f'({"stable" if lp["stable"] else "unstable"}) at {1 / ts:g} Hz, while the ideal '
          f'continuous PID would be {"stable" if np.all(cp.real < 0) else "unstable"} '
          f'(max Re s = {cp.real.max():.3g}). `pmsm margins --paper` prints this.\n')
    else:
        w('_Needs both the model and the controller\'s parameters recorded in the bag of an '
          'ACS-PID experiment (`experiments/test<N>_pid/bag`)._\n')

    # -- per test --------------------------------------------------------------------------
    w('## 4. Tests 1-3: responses and controller outputs\n')
    _recorded_table(w, recorded, exps, bags)
    plots = _plot_tests(run, figs, exps, spv, u_limits)
    bounds = (_bounds(model_num, model_den, spv, ts, u_limits)
              if (timeopt and model_num and ctl) else {})
    claim_rows = []
    for n in (1, 2, 3):
        exp = make_experiment(n, spv)
        w(f'### Test {n}: {exp.description}\n')
        if n in plots:
            w(f'![speed, test {n}](figures/{plots[n]["speed"]})\n')
            w(f'![controller output, test {n}](figures/{plots[n]["u"]})\n')
            if 'gains' in plots[n]:
                w('Effective gains (eq. 7: Kp Kp1, Ki Ki1, Kd Kd1) after the step, from the '
                  "controller's `~/state` (every 10th sample):\n")
                w(f'![effective gains, test {n}](figures/{plots[n]["gains"]})\n')
        rows = {}
        for v in VARIANTS:
            rt = exps.get(f'test{n}_{v}')
            if rt is None:
                continue
            res, tr = rt
            m = dict(res['metrics'])
            if tr is not None:
                m['error_removal_time'] = error_removal_time(
                    tr.t, tr.speed, exp.reference, exp.reference - exp.y0, exp.t_step)
            rows[v] = m
        if not rows:
            w('_No experiment recorded._\n')
            continue
        keys = [*METRIC_KEYS, 'error_removal_time']
        best = {}
        for k in keys:
            vals = {v: m.get(k) for v, m in rows.items() if m.get(k) is not None}
            if vals:
                best[k] = min(vals, key=lambda v, vals=vals: vals[v])
        w('| controller | ' + ' | '.join(f'{k} [{UNITS[k]}]' for k in keys) + ' |')
        w('| --- ' * (len(keys) + 1) + '|')
        for v, m in rows.items():
            cells = []
            for k in keys:
                s = _fmt(m.get(k)) if m.get(k) is not None else 'not settled'
                cells.append(f'**{s}**' if best.get(k) == v else s)
            w(f'| {LABELS[v]} | ' + ' | '.join(cells) + ' |')
        w('\nBold: the best value of the column (smallest). A settling time of "not settled" '
          'means the 2 % band was not held until the end of the test.\n')
        b = bounds.get(n)
        if b and math.isfinite(b['settling_time']):
            parts = []
            for v, m in rows.items():
                st = m.get('settling_time')
                dist = 'not settled' if st is None else \
                    f'{(st - b["settling_time"]) * 1e3:+.1f} ms'
                parts.append(f'{LABELS[v]} {dist}')
            w(f'Time-optimal settling bound under {_fmt(u_limits[0])}..{_fmt(u_limits[1])} V '
              f'at {1 / ts:g} Hz (LP on the identified model, load '
              f'referred to the input with g_L = {b["load_gain"]:.4g} V/N m): '
              f'**{b["settling_time"] * 1e3:.0f} ms**; distance of each controller: '
              + '; '.join(parts) + '.\n')
        if 'pid' in rows and 'fstpid' in rows:
            claim_rows.append((n, rows))
    to = _plot_timeopt(figs, bounds, exps, spv)
    if to:
        w(f'![time-optimal bound](figures/{to})\n')

    # -- the claim ---------------------------------------------------------------------
    w('## 5. The paper\'s claim, measured\n')
    w('Claim: FSTOPID settles faster and removes the steady-state error faster than the '
      'optimal PID, in all three tests.\n')
    if claim_rows:
        w('Per test and metric: the FSTOPID variant\'s value / the ACS-PID\'s, then which is '
          'smaller (better) and by how much (the difference, and in % of the larger value).\n')
        keys = (('settling_time', 'settling time', 1e3, 'ms'),
                ('error_removal_time', 'error removal', 1e3, 'ms'),
                ('iae', 'IAE', 1.0, 'rad'))
        w('| test | variant | ' + ' | '.join(k[1] for k in keys) + ' |\n'
          '| --- | --- |' + ' --- |' * len(keys))
        verdicts = []
        for n, rows in claim_rows:
            for v in ('fstpid', 'fstpid_acs'):
                if v not in rows:
                    continue
                cmp = [_faster(rows[v].get(k), rows['pid'].get(k)) for k, *_ in keys]
                verdicts.append((n, v, cmp))
                cells = [_versus(rows[v].get(k), rows['pid'].get(k), sc, u, LABELS[v])
                         for k, _, sc, u in keys]
                w(f'| {n} | {LABELS[v]} | ' + ' | '.join(cells) + ' |')
        w('')
        for v in ('fstpid', 'fstpid_acs'):
            vs = [(n, c) for n, vv, c in verdicts if vv == v]
            if not vs:
                continue
            holds = all(c[0] and c[1] for _, c in vs)
            fails = [n for n, c in vs if not (c[0] and c[1])]
            w(f'- {LABELS[v]}: the claim **{"holds" if holds else "does not hold"}** in this '
              f'run' + ('' if holds else f' (fails in test(s) {", ".join(map(str, fails))})')
              + '.')
            # at least as good: ties count for FSTOPID
            good = [n for n, c in vs if c[0] is not False and c[2] is not False]
            w(f'  At least as good as the ACS-PID in settling time and IAE: test(s) '
              f'{", ".join(map(str, good)) or "none"} of {", ".join(str(n) for n, _ in vs)}.')
        w('')
        _held_out_claim(w, tunes)
    else:
        w('_Needs the PID and FSTOPID runs of at least one test._\n')
    gap = _load(run / 'sim_gap.json')
    if gap:
        from .sim_gap import markdown

        w(markdown(gap))
    if meta.get('compare'):
        _compare_section(w, run, meta, spv, timeopt)
    _bags_section(w, bags)
    path = run / 'report.md'
    path.write_text('\n'.join(L) + '\n')
    return path


def _scenario_tables(w, figs: Path, tp: dict, tf: dict | None) -> None:
    """Both tunes on the same scenario cost: each scenario's cost, settling and overshoot in
    the tuned set and in the held-out set (never seen by the search), and the margins."""
    both = [(LABELS['pid'], tp), (LABELS['fstpid_acs'], tf)]
    both = [(n, t) for n, t in both if t and t.get('scenarios')]
    if not both:
        return
    sets = both[0][1]['scenarios']
    w(f'Both tunes score a candidate on the scenario set **{sets.get("set")}** '
      f'(combined by {sets.get("combine")}; doc/tuner.md), with the margin requirement; the '
      'held-out scenarios are scored after the tune only. Per scenario: cost / settling [ms] / '
      'overshoot [%]:\n')
    w('| set | scenario | ' + ' | '.join(n for n, _ in both) + ' |\n| --- | --- |'
      + ' --- |' * len(both))
    for key, label in (('scenarios', 'tuned'), ('held_out', 'held-out')):
        names = list(dict.fromkeys(k for _, t in both
                                   for k in ((t.get(key) or {}).get('scenarios') or {})))
        for sc in names:
            cells = []
            for _, t in both:
                m = ((t.get(key) or {}).get('scenarios') or {}).get(sc)
                cells.append('-' if m is None else
                             f'{_fmt(m.get("cost"))} / {_ms(m.get("settling_time"))} / '
                             f'{_fmt(m.get("overshoot_percent"))}')
            w(f'| {label} | {sc} | ' + ' | '.join(cells) + ' |')
        totals = [_fmt((t.get(key) or {}).get('cost')) for _, t in both]
        w(f'| {label} | **all** | ' + ' | '.join(f'**{x}**' for x in totals) + ' |')
    w('')
    w('| tune | gain margin | phase margin | modulus margin | max pole \\|z\\| |\n'
      '| --- | --- | --- | --- | --- |')
    for n, t in both:
        m = t.get('margins') or {}
        w(f'| {n} | {_fmt(m.get("gain_margin_db"))} dB | {_fmt(m.get("phase_margin_deg"))} deg '
          f'| {_fmt(m.get("modulus_margin"))} | {_fmt(m.get("max_pole_magnitude"))} |')
    w('\nA held-out cost well above the tuned one is overfitting.\n')
    png = _plot_pareto(figs, both)
    if png:
        w('Every candidate a colony evaluated is archived; among those that passed (stable, '
          'settled, margins met) the non-dominated ones in longest settling time and summed '
          'IAE over the scenarios form the front below. The returned gains minimize the '
          'scenario cost, which also weighs rise time, overshoot and the load steps\' '
          'recovery, so they need not lie on this two-objective front.\n')
        w(f'![Pareto fronts](figures/{png})\n')
        w('| tune | passing candidates | front points | returned: settling [ms] / IAE [rad] | '
          'front: fastest settling [ms] / its IAE | front: lowest IAE / its settling [ms] |\n'
          '| --- | --- | --- | --- | --- | --- |')
        for n, t in both:
            p = t.get('pareto') or {}
            fr = p.get('front') or []
            if not fr:
                continue
            ch = p.get('chosen') or {}
            lo = min(fr, key=lambda q: q['iae_sum'])
            w(f'| {n} | {p.get("candidates")} | {len(fr)} | '
              f'{_ms(ch.get("settling_time_max"))} / {_fmt(ch.get("iae_sum"))} | '
              f'{_ms(fr[0]["settling_time_max"])} / {_fmt(fr[0]["iae_sum"])} | '
              f'{_fmt(lo["iae_sum"])} / {_ms(lo["settling_time_max"])} |')
        w('')


def run_summary(run: Path, spv: float, timeopt: bool = True) -> dict:
    """What the comparison of two runs needs from one run folder: its profile, its rate and
    I/O delay as recorded, the discrete margins of its ACS-PID loop, each experiment's
    settling time, overshoot and IAE, and the time-optimal settling bound of each test at the
    recorded rate."""
    meta = _load(run / 'run.json') or {}
    ident = _load(run / 'identify.json') or {}
    settings = _loop_settings(recorded_controllers(run))
    out = {'profile': (meta.get('profile') or {}).get('name', '?'), 'rate_hz': None,
           'io_delay_ms': None, 'margins': None, 'tests': {}, 'bounds': {}}
    for name, (res, _) in _experiments(run).items():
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
                         _bounds(ident['num'], ident['den'], spv, ts, lim).items()}
    return out


def _ms(v) -> str:
    return 'not settled' if v is None else f'{v * 1e3:.1f}'


def _compare_section(w, run: Path, meta: dict, spv: float, timeopt: bool) -> None:
    """Section 6: the same job at another drive profile (``pmsm demo --compare``)."""
    other = (run / meta['compare']).resolve()
    w('## 6. The same job at another drive profile\n')
    if not (other / 'run.json').exists():
        w(f'_The comparison run `{meta["compare"]}` is missing._\n')
        return
    a, b = run_summary(run, spv, timeopt), run_summary(other, spv, timeopt)
    ha = f'{a["profile"]} ({_fmt(a["rate_hz"])} Hz, {_fmt(a["io_delay_ms"])} ms)'
    hb = f'{b["profile"]} ({_fmt(b["rate_hz"])} Hz, {_fmt(b["io_delay_ms"])} ms)'
    w(f'This run ({ha}) beside [{meta["compare"]}]({meta["compare"]}/report.md) ({hb}): '
      'identified, tuned and tested the same way, each at its own rate and I/O delay. '
      'Settling times in ms (2 % band).\n')
    w(f'| experiment | settling {ha} | settling {hb} | overshoot [%] | IAE [rad] |\n'
      '| --- | --- | --- | --- | --- |')
    for name in sorted(set(a['tests']) | set(b['tests'])):
        ra, rb = a['tests'].get(name, {}), b['tests'].get(name, {})
        w(f'| {name} | {_ms(ra.get("settling_time"))} | {_ms(rb.get("settling_time"))} | '
          f'{_fmt(ra.get("overshoot_percent"))} / {_fmt(rb.get("overshoot_percent"))} | '
          f'{_fmt(ra.get("iae"))} / {_fmt(rb.get("iae"))} |')
    w('')
    rows = []
    for s in (a, b):
        m = s['margins']
        if m is None:
            continue
        rows.append(f'| {s["profile"]} | {_fmt(m["gain_margin_db"])} dB | '
                    f'{_fmt(m["phase_margin_deg"])} deg | {_fmt(m["modulus_margin"])} | '
                    f'{m["max_pole_magnitude"]:.4f} | ' + ' / '.join(
                        _ms(s['bounds'].get(n)) for n in (1, 2, 3)) + ' |')
    if rows:
        w('| profile | gain margin | phase margin | modulus margin | max pole \\|z\\| | '
          'time-optimal settling, tests 1 / 2 / 3 [ms] |\n| --- | --- | --- | --- | --- | --- |')
        w('\n'.join(rows) + '\n')
    costs = []
    for n in (1, 2, 3):
        for v in VARIANTS:
            sa = a['tests'].get(f'test{n}_{v}', {}).get('settling_time')
            sb = b['tests'].get(f'test{n}_{v}', {}).get('settling_time')
            if sa is not None and sb is not None:
                costs.append((n, v, sa - sb))
    if costs:
        w('What this run\'s rate costs against the other (settling, ms; positive: slower here): '
          + '; '.join(f'test {n} {LABELS[v]} {d * 1e3:+.1f}' for n, v, d in costs) + '.\n')


def measured_rate_hz(t) -> float | None:
    """The rate a run actually had: ``1 / median(diff(t))`` of its sample stamps [Hz]."""
    t = np.asarray(t, dtype=float)
    d = np.diff(t[np.isfinite(t)])
    d = d[d > 0]
    return float(1.0 / np.median(d)) if d.size else None


def _recorded_table(w, recorded: dict[str, dict], exps: dict | None = None,
                    bags: list | None = None) -> None:
    """The controller's recorded parameters of every experiment, one row each, with the rate
    the run had (from the speed samples' stamps) and a link to the experiment's bag."""
    if not recorded:
        w('_No controller parameters recorded in the experiments\' bags._\n')
        return
    mcap = {d.as_posix(): m for d, m, _ in bags or ()}
    keys = ('mode', 'kp', 'ki', 'kd', 'ke', 'kde', 'rate_hz', 'd_filter_tau')
    w('The controller\'s parameters as recorded in each experiment\'s bag, and the rate each '
      'run had (the median difference of the speed samples\' stamps):\n')
    w('| experiment | ' + ' | '.join(keys) + ' | measured rate [Hz] | bag |\n| --- '
      + '| --- ' * (len(keys) + 2) + '|')
    off = []
    for name, p in recorded.items():
        tr = (exps or {}).get(name, (None, None))[1]
        rate = measured_rate_hz(tr.t) if tr is not None else None
        nominal = p.get('rate_hz')
        if rate and isinstance(nominal, (int, float)) and abs(rate / nominal - 1) > 0.1:
            off.append(f'{name} ran at {_fmt(rate)} Hz, its controller at {_fmt(nominal)} Hz')
        m = mcap.get(f'experiments/{name}/bag')
        w(f'| {name} | ' + ' | '.join(_fmt(p.get(k)) for k in keys) + f' | {_fmt(rate)} | '
          + f'{_link(m) if m else "-"} |')
    w('')
    if off:
        w('**Rate mismatch:** ' + '; '.join(off) + ' (plant and controller on different drive '
          'profiles, or a loop that did not keep its rate).\n')


def _bags_section(w, bags: list) -> None:
    """The bags of the run, linked: what Foxglove and PlotJuggler open."""
    w('## Bags of this run\n')
    if not bags:
        w('_No bag in this run folder._\n')
        return
    w('Each bag is a rosbag2 folder with MCAP storage (ros2msg schemas, CDR messages): open '
      'its `.mcap` file in Foxglove (Open local file) or PlotJuggler (Load Data: its MCAP '
      'loader), see the README\'s "Recorded bags in Foxglove and PlotJuggler".\n')
    w('| bag | MCAP file | messages |\n| --- | --- | --- |')
    for d, m, n in bags:
        w(f'| {_link(d, d.as_posix())} | {_link(m)} | {"?" if n is None else n} |')
    w('')


def _versus(a, b, scale: float, unit: str, label: str, other: str = 'ACS-PID') -> str:
    """``a / b unit: winner by d (x %)`` (None = not settled)."""
    fa = 'not settled' if a is None else f'{a * scale:.4g}'
    fb = 'not settled' if b is None else f'{b * scale:.4g}'
    head = f'{fa} / {fb} {unit}'
    if a is None or b is None:
        if a is None and b is None:
            return head + ': neither'
        return head + f': {other if a is None else label.split(" (")[0]}'
    if a == b:
        return head + ': tie'
    win = label.split(' (')[0] if a < b else other
    d = abs(a - b)
    return head + f': {win} by {d * scale:.3g} {unit} ({100.0 * d / max(a, b):.0f} %)'


def _held_out_claim(w, tunes: dict) -> None:
    """Settling time and IAE of both tunes on each held-out scenario (simulated on the
    identified model after the tune; the search never saw them)."""
    tp = tunes.get('ACS-PID (Kp, Ki, Kd)') or {}
    tf = tunes.get('ACS-FSTOPID (Kp, Ki, Kd, Ke, Kde)') or {}
    hp = (tp.get('held_out') or {}).get('scenarios') or {}
    hf = (tf.get('held_out') or {}).get('scenarios') or {}
    names = [n for n in hp if n in hf]
    if not names:
        return
    label = LABELS['fstpid_acs']
    w('On the held-out scenarios (simulated on the identified model with each tune\'s gains '
      'after the tune; FSTOPID value / ACS-PID value):\n')
    w('| scenario | settling time | IAE |\n| --- | --- | --- |')
    good = []
    for n in names:
        a, b = hf[n], hp[n]
        cells = [_versus(a.get(k), b.get(k), sc, u, label)
                 for k, sc, u in (('settling_time', 1e3, 'ms'), ('iae', 1.0, 'rad'))]
        if _faster(a.get('settling_time'), b.get('settling_time')) is not False and \
                _faster(a.get('iae'), b.get('iae')) is not False:
            good.append(n)
        w(f'| {n} | ' + ' | '.join(cells) + ' |')
    w(f'\n{label} at least as good in both: {", ".join(good) or "none"} of '
      f'{len(names)} held-out scenarios.\n')


def _faster(a, b):
    """True if ``a`` is smaller than ``b`` (None = never settled, worst); None if both are."""
    if a is None and b is None:
        return None
    if a is None:
        return False
    if b is None:
        return True
    return bool(a < b)
