"""The report's figures: PNG files written into the run's ``figures/`` (matplotlib, Agg).

Each function draws one kind of figure and returns its file name (relative to ``figures/``),
or None when the run holds nothing to draw; the Markdown writer links what they return.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..paper_tests import make_experiment
from ..variants import BASE, VARIANTS
from .analysis import RunData

__all__ = ['COLORS', 'plot_tests', 'plot_convergence', 'plot_pareto', 'plot_timeopt']

_PALETTE = ('tab:blue', 'tab:red', 'tab:green', 'tab:orange', 'tab:purple', 'tab:brown',
            'tab:pink', 'tab:olive', 'tab:cyan', 'tab:gray')
COLORS: dict[str, str] = {v: _PALETTE[i % len(_PALETTE)] for i, v in enumerate(VARIANTS)}
"""Each variant's colour in every figure, in the variants' order."""


def _pyplot():
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    return plt


def save(fig, path: Path, dpi: int, wspace: float = 0.25, hspace: float = 0.4) -> None:
    """Write ``fig`` with fixed margins in inches (0.75 left, 0.15 right, 0.5 below, 0.35
    above: room for the tick labels, axis labels and titles the report's figures have) in
    place of ``tight_layout``, which measured every tick label and drew each figure twice
    (pmsm_identification.figures does the same)."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=0.75 / w, right=1.0 - 0.15 / w, bottom=0.5 / h,
                        top=1.0 - 0.35 / h, wspace=wspace, hspace=hspace)
    fig.savefig(path, dpi=dpi)


def plot_tests(r: RunData) -> dict:
    """Per test: the speed and the controller output of every variant (whole test and a zoom
    after the step) and, with a fuzzy variant's ``~/state``, the effective gains after the
    step. Returns ``{test: {'speed', 'u'[, 'gains']: file name}}``."""
    plt = _pyplot()
    exps, spv = r.exps, r.spv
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
                    ax.plot(tr.t[sel], data[sel], color=COLORS[v], lw=1.0,
                            label=VARIANTS[v].label)
                if kind == 'speed':
                    tt = np.linspace(lo, hi, 600)
                    ax.plot(tt, exp.reference_at(tt), 'k--', lw=0.8, label='reference')
                    ax.set_ylabel('speed [rad/s]')
                else:
                    for lim in r.u_limits or ():
                        ax.axhline(lim, color='0.6', lw=0.6, ls=':')
                    ax.set_ylabel('controller output [V]')
                ax.set_xlim(lo, hi)
                ax.set_xlabel('time [s]')
                ax.grid(alpha=0.3)
            axes[0].set_title(f'Test {n}: {exp.description}', fontsize=9)
            axes[1].set_title('zoom after the step', fontsize=9)
            axes[0].legend(fontsize=7, loc='lower right' if kind == 'speed' else 'upper right')
            name = f'test{n}_{kind}.png'
            save(fig, r.figs / name, 110, wspace=0.2)
            plt.close(fig)
            names[kind] = name
        fz = [(v, tr) for v, (_res, tr) in have if v != BASE and 'kp_eff' in tr.state]
        base = exps.get(f'test{n}_{BASE}')
        if fz and base is not None and base[1] is not None:
            lo, hi = (exp.t_step - 0.02, exp.t_step + 0.3)
            fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
            for ax, key in zip(axes, ('kp_eff', 'ki_eff', 'kd_eff'), strict=True):
                for v, tr in [(BASE, base[1]), *fz]:
                    st = tr.state
                    if key not in st:
                        continue
                    sel = (st['t'] >= lo) & (st['t'] <= hi)
                    ax.step(st['t'][sel], st[key][sel], where='post', color=COLORS[v],
                            lw=1.0, label=VARIANTS[v].label)
                ax.set_title(key.replace('_eff', ' (effective)'), fontsize=9)
                ax.set_xlabel('time [s]')
                ax.grid(alpha=0.3)
            axes[0].legend(fontsize=7)
            names['gains'] = f'test{n}_gains.png'
            save(fig, r.figs / names['gains'], 110, wspace=0.3)
            plt.close(fig)
        out[n] = names
    return out


def plot_convergence(figs: Path, tunes: dict[str, dict | None]) -> str | None:
    """The best cost so far per iteration of each tune (``{label: tune JSON}``)."""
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
    plt = _pyplot()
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
    save(fig, figs / 'acs_convergence.png', 110)
    plt.close(fig)
    return 'acs_convergence.png'


def plot_pareto(figs: Path, both: list) -> str | None:
    """Settling time against IAE of the non-dominated candidates of each tune's archive
    (``pareto`` of the tune JSON), the returned gains marked. ``both``: ``[(label, tune)]``."""
    fronts = [(n, t['pareto']) for n, t in both if (t.get('pareto') or {}).get('front')]
    if not fronts:
        return None
    plt = _pyplot()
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
    save(fig, figs / 'acs_pareto.png', 110)
    plt.close(fig)
    return 'acs_pareto.png'


def plot_timeopt(r: RunData, bounds: dict) -> str | None:
    """Each test's time-optimal response and input (:func:`.analysis.time_optimal_bounds`)
    beside the speed of the variants on the base tune's gains."""
    have = [n for n in (1, 2, 3) if bounds.get(n) and bounds[n].get('u') is not None]
    if not have:
        return None
    plt = _pyplot()
    shown = [v for v in VARIANTS.values() if v.tune == BASE]
    fig, axes = plt.subplots(2, len(have), figsize=(4 * len(have), 5), squeeze=False)
    for j, n in enumerate(have):
        b = bounds[n]
        exp = make_experiment(n, r.spv)
        t = exp.t_step + np.arange(b['y'].size) * b['ts']
        axes[0, j].plot(t, b['y'], 'k', lw=1.0, label='time-optimal')
        for v in shown:
            rt = r.exps.get(f'test{n}_{v.name}')
            if rt and rt[1] is not None:
                tr = rt[1]
                sel = (tr.t >= exp.t_step) & (tr.t <= t[-1])
                axes[0, j].plot(tr.t[sel], tr.speed[sel], color=COLORS[v.name], lw=0.8,
                                label=v.label)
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
    save(fig, r.figs / 'time_optimal.png', 110, wspace=0.35, hspace=0.45)
    plt.close(fig)
    return 'time_optimal.png'
