"""The report's Markdown: :func:`write_report` and one function per section.

Each section function takes the line sink ``w`` (``list.append``) and the
:class:`~.analysis.RunData` of the run, computes through :mod:`.analysis`, draws through
:mod:`.figures`, formats through :mod:`.format` and writes its lines; a new section is one
more function and one more line in :data:`SECTIONS` (sections 6 are in :mod:`.comparisons`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pmsm_common.drive import DRIVE

from pmsm_controller import controllers
from pmsm_identification import families

from ..paper_tests import METRIC_KEYS, make_experiment
from ..variants import BASE, LABELS, tune_label, tune_types, tuned_variant
from . import figures
from .analysis import (
    TABLE1,
    TABLE2,
    RunData,
    continuous_poles,
    loop_analysis,
    measured_rate_hz,
    paper_units,
    read_run,
    time_optimal_bounds,
    variant_metrics,
)
from .claim import claim_section
from .commissioning import commissioning_section
from .comparisons import compare_section, sim_gap_section
from .format import fmt, link, ms
from .selftune import selftune_section

__all__ = ['SECTIONS', 'UNITS', 'write_report', 'header_section', 'identification_section',
           'tuning_section', 'margins_section', 'tests_section', 'claim_section',
           'bags_section', 'recorded_table']

UNITS = {'rise_time': 's', 'overshoot_percent': '%', 'settling_time': 's',
         'steady_state_error': 'rad/s', 'iae': 'rad', 'delay_time': 's',
         'error_removal_time': 's'}


# -- sections --------------------------------------------------------------------------------
def header_section(w, r: RunData) -> None:
    """The title, the drive profile, clock and plant, the phases' times, the run's errors."""
    meta = r.meta
    w(f'# Run report: {r.run.name}\n')
    if not meta:
        return
    prof = meta.get('profile') or {}
    if prof:
        w(f'Drive profile: **{prof.get("name", "?")}** ({fmt(prof.get("rate_hz"))} Hz, '
          f'{prof.get("device", "?")}, I/O delay {fmt(prof.get("io_delay_ms"))} ms '
          f'+- {fmt(prof.get("io_jitter_ms"))} ms).\n')
    w(f'Clock: **{meta.get("clock", "?")}**; plant: **{meta.get("plant", "lti")}**; '
      f'started {meta.get("started", "?")}; '
      f'total {fmt(meta.get("seconds"))} s. Command: `{meta.get("command", "")}`.\n')
    phases = meta.get('phases') or {}
    if phases:
        w('| phase | seconds |\n| --- | --- |')
        for k, v in phases.items():
            w(f'| {k} | {fmt(v, 3)} |')
        w('')
    if meta.get('errors'):
        w('**Errors during the run:**\n')
        for e in meta['errors']:
            w(f'- {e}')
        w('')


def _family(structure: str):
    """The registered family of a structure name, or None."""
    try:
        return families.split(structure)[0]
    except ValueError:
        return None


def identification_section(w, r: RunData) -> None:
    """Section 1: the chosen model against Table 1, the fits, the chirp's bag, the figures."""
    w('## 1. Identified model (vs Table 1)\n')
    ident = r.ident
    if not ident:
        w('_No identification result in this run (identify.json missing)._\n')
        return
    model_num, model_den = ident.get('num'), ident.get('den')
    best = str(ident.get('best'))
    fam = _family(best)
    w(f'Chosen structure: **{best}** ({families.describe(best).split(": ", 1)[-1]}'
      + (f'; {fam.meaning}' if fam else '') + f'). {ident.get("explanation", "")}\n')
    pu = paper_units({'num': model_num, 'den': model_den}, r.spv)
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
          + ', '.join(f'{k} {fmt(v)} %' for k, v in fits.items()) + '\n')
    chirp = [b for b in r.bags if b[0].parts[:1] == ('identification',)]
    if chirp:
        w('The chirp experiment is recorded in ' + ', '.join(
            f'`{d}` ({link(m)})' for d, m, _ in chirp) + '.\n')
    fdir = r.run / 'identification' / 'figures'
    for png in sorted(fdir.glob('*.png')) if fdir.is_dir() else []:
        w(f'![{png.stem}]({png.relative_to(r.run)})\n')


def tuning_section(w, r: RunData) -> None:
    """Section 2: the convergence, the base tune's gains against Table 2, the other tunes,
    the scenario tables."""
    w('## 2. ACS tuning and the gains (vs Table 2)\n')
    conv = figures.plot_convergence(r.figs, {tune_label(t): v for t, v in r.tunes.items()})
    if conv:
        w(f'![ACS convergence](figures/{conv})\n')
    tp = r.tunes[BASE]
    gains = (tp or {}).get('gains')
    if not gains:
        w(f'_No tuning result in this run (tune_{BASE}.json missing)._\n')
        return
    spv = r.spv
    w('Gains in the controller\'s units (V per rad/s of error) and in the paper\'s (V per '
      f'V of speed signal, times speed_per_volt = {spv:.5g}):\n')
    w('| gain | ACS here | paper units | Table 2 |\n| --- | --- | --- | --- |')
    for k in ('kp', 'ki', 'kd'):
        w(f'| {k} | {gains[k]:.5g} | {gains[k] * spv:.5g} | {TABLE2[k]:g} |')
    if 'setpoint_weight' in gains:      # b: no unit, none in the paper (its PID has b = 1)
        b = gains['setpoint_weight']
        w(f'| setpoint_weight (b) | {b:.5g} | {b:.5g} | 1 (a one-degree-of-freedom PID) |')
    w('')
    w(f'ACS cost {fmt(tp.get("cost"))}, {tp.get("evaluations", "?")} evaluations in '
      f'{fmt(tp.get("seconds"))} s.')
    for t in tune_types()[1:]:
        other = r.tunes[t]
        if other and other.get('gains'):
            w(f' {controllers.get(t).label} tune: '
              + ', '.join(f'{k} = {fmt(v)}' for k, v in other['gains'].items())
              + f' (cost {fmt(other.get("cost"))}).')
    w('')
    _scenario_tables(w, r)


def _scenario_tables(w, r: RunData) -> None:
    """Every tune on the same scenario cost: each scenario's cost, settling and overshoot in
    the tuned set and in the held-out set (never seen by the search), and the margins."""
    both = [(tuned_variant(t).label, r.tunes[t]) for t in tune_types()]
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
                             f'{fmt(m.get("cost"))} / {ms(m.get("settling_time"))} / '
                             f'{fmt(m.get("overshoot_percent"))}')
            w(f'| {label} | {sc} | ' + ' | '.join(cells) + ' |')
        totals = [fmt((t.get(key) or {}).get('cost')) for _, t in both]
        w(f'| {label} | **all** | ' + ' | '.join(f'**{x}**' for x in totals) + ' |')
    w('')
    w('| tune | gain margin | phase margin | modulus margin | max pole \\|z\\| |\n'
      '| --- | --- | --- | --- | --- |')
    for n, t in both:
        m = t.get('margins') or {}
        w(f'| {n} | {fmt(m.get("gain_margin_db"))} dB | {fmt(m.get("phase_margin_deg"))} deg '
          f'| {fmt(m.get("modulus_margin"))} | {fmt(m.get("max_pole_magnitude"))} |')
    w('\nA held-out cost well above the tuned one is overfitting.\n')
    png = figures.plot_pareto(r.figs, both)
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
              f'{ms(ch.get("settling_time_max"))} / {fmt(ch.get("iae_sum"))} | '
              f'{ms(fr[0]["settling_time_max"])} / {fmt(fr[0]["iae_sum"])} | '
              f'{fmt(lo["iae_sum"])} / {ms(lo["settling_time_max"])} |')
        w('')


def margins_section(w, r: RunData) -> None:
    """Section 3: margins and poles of the PID loop as recorded, and of Table 2's gains."""
    w('## 3. Gain and phase margins of the tuned PID loop\n')
    ctl, ident = r.ctl, r.ident or {}
    model_num, model_den = ident.get('num'), ident.get('den')
    if not (ctl and model_num):
        w('_Needs both the model and the controller\'s parameters recorded in the bag of an '
          f'{LABELS[BASE]} experiment (`experiments/test<N>_{BASE}/bag`)._\n')
        return
    ts, io_delay, u_limits, spv = r.ts, r.io_delay, r.u_limits, r.spv
    gains = (r.tunes[BASE] or {}).get('gains')
    tf = float(ctl['d_filter_tau'])
    la = loop_analysis(model_num, model_den, float(ctl['kp']), float(ctl['ki']),
                       float(ctl['kd']), ts, tf, io_delay)
    w(f'The controller as recorded in `experiments/{r.settings[0]}/bag` (its parameter '
      f'events): mode {ctl.get("mode", "?")}, kp = {fmt(ctl["kp"])}, '
      f'ki = {fmt(ctl["ki"])}, kd = {fmt(ctl["kd"])}'
      + (f', setpoint_weight = {fmt(ctl["setpoint_weight"])}' if 'setpoint_weight' in ctl
         else '') + f', rate_hz = {fmt(ctl["rate_hz"])}, '
      f'd_filter_tau = {fmt(tf)} s, output {fmt(u_limits[0])}..{fmt(u_limits[1])} V.'
      + ('' if not gains or all(gains[k] == ctl[k] for k in ('kp', 'ki', 'kd')) else
         ' These gains differ from the tuner\'s answer above.') + '\n')
    w(f'Discrete loop at {1 / ts:g} Hz with {io_delay * 1e3:g} ms I/O delay (ZOH plant '
      'from the identified model, the command reaching the drive that long after its '
      'speed sample; the controller\'s own discrete PID with its derivative filter of '
      f'{tf * 1e3:g} ms, no saturation):\n')
    w('| gain margin | phase margin | modulus margin | gain crossover | phase crossover | '
      'closed loop |\n| --- | --- | --- | --- | --- | --- |')
    w(f'| {fmt(la["gain_margin_db"])} dB ({fmt(la["gain_margin"])}x) | '
      f'{fmt(la["phase_margin_deg"])} deg | {fmt(la["modulus_margin"])} | '
      f'{fmt(la["gain_crossover_rad_s"])} rad/s | '
      f'{fmt(la["phase_crossover_rad_s"])} rad/s | max pole |z| = '
      f'{la["max_pole_magnitude"]:.4f} ({"stable" if la["stable"] else "UNSTABLE"}) |\n')
    pg = {k: v / spv for k, v in TABLE2.items()}
    lp = loop_analysis(model_num, model_den, pg['kp'], pg['ki'], pg['kd'], ts, tf, io_delay)
    cp = continuous_poles(model_num, model_den, pg['kp'], pg['ki'], pg['kd'])
    w(f'The paper\'s Table 2 gains (60, 20, 3 in its units) on the same loop: max '
      f'closed-loop pole |z| = {lp["max_pole_magnitude"]:.3f} '
      f'({"stable" if lp["stable"] else "unstable"}) at {1 / ts:g} Hz, while the ideal '
      f'continuous PID would be {"stable" if np.all(cp.real < 0) else "unstable"} '
      f'(max Re s = {cp.real.max():.3g}). `pmsm margins --paper` prints this.\n')


def tests_section(w, r: RunData) -> None:
    """Section 4: the recorded parameters, then per test the figures, the metrics of every
    variant and the distance from the time-optimal bound."""
    w('## 4. Tests 1-3: responses and controller outputs\n')
    recorded_table(w, r.recorded, r.exps, r.bags)
    plots = figures.plot_tests(r)
    ident = r.ident or {}
    model_num, model_den = ident.get('num'), ident.get('den')
    bounds = (time_optimal_bounds(model_num, model_den, r.spv, r.ts, r.u_limits)
              if (r.timeopt and model_num and r.ctl) else {})
    for n in (1, 2, 3):
        exp = make_experiment(n, r.spv)
        w(f'### Test {n}: {exp.description}\n')
        if n in plots:
            w(f'![speed, test {n}](figures/{plots[n]["speed"]})\n')
            w(f'![controller output, test {n}](figures/{plots[n]["u"]})\n')
            if 'gains' in plots[n]:
                w('Effective gains (eq. 7: Kp Kp1, Ki Ki1, Kd Kd1) after the step, from the '
                  "controller's `~/state` (every 10th sample):\n")
                w(f'![effective gains, test {n}](figures/{plots[n]["gains"]})\n')
        rows = variant_metrics(r, n)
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
                s = fmt(m.get(k)) if m.get(k) is not None else 'not settled'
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
            w(f'Time-optimal settling bound under {fmt(r.u_limits[0])}..'
              f'{fmt(r.u_limits[1])} V at {1 / r.ts:g} Hz (LP on the identified model, load '
              f'referred to the input with g_L = {b["load_gain"]:.4g} V/N m): '
              f'**{b["settling_time"] * 1e3:.0f} ms**; distance of each controller: '
              + '; '.join(parts) + '.\n')
    to = figures.plot_timeopt(r, bounds)
    if to:
        w(f'![time-optimal bound](figures/{to})\n')


def recorded_table(w, recorded: dict[str, dict], exps: dict | None = None,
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
            off.append(f'{name} ran at {fmt(rate)} Hz, its controller at {fmt(nominal)} Hz')
        m = mcap.get(f'experiments/{name}/bag')
        w(f'| {name} | ' + ' | '.join(fmt(p.get(k)) for k in keys) + f' | {fmt(rate)} | '
          + f'{link(m) if m else "-"} |')
    w('')
    if off:
        w('**Rate mismatch:** ' + '; '.join(off) + ' (plant and controller on different drive '
          'profiles, or a loop that did not keep its rate).\n')


def bags_section(w, r: RunData) -> None:
    """The bags of the run, linked: what Foxglove and PlotJuggler open."""
    w('## Bags of this run\n')
    if not r.bags:
        w('_No bag in this run folder._\n')
        return
    w('Each bag is a rosbag2 folder with MCAP storage (ros2msg schemas, CDR messages): open '
      'its `.mcap` file in Foxglove (Open local file) or PlotJuggler (Load Data: its MCAP '
      'loader), see the README\'s "Recorded bags in Foxglove and PlotJuggler".\n')
    w('| bag | MCAP file | messages |\n| --- | --- | --- |')
    for d, m, n in r.bags:
        w(f'| {link(d, d.as_posix())} | {link(m)} | {"?" if n is None else n} |')
    w('')


SECTIONS: tuple[Callable[[Callable[[str], None], RunData], None], ...] = (
    header_section, identification_section, tuning_section, commissioning_section,
    margins_section, tests_section,
    claim_section, sim_gap_section, compare_section, selftune_section, bags_section)
"""The report's sections in order, each called as ``section(w, run_data)``."""


def write_report(run: Path | str, speed_per_volt: float = DRIVE.speed_per_volt,
                 timeopt: bool = True) -> Path:
    """Write ``report.md`` and ``figures/*.png`` into the run folder; returns the report path.

    ``timeopt``: compute the time-optimal bounds (an LP per test; off for a quick report)."""
    run = Path(run)
    if not run.is_dir():
        raise FileNotFoundError(f'{run}: no such run folder')
    r = read_run(run, speed_per_volt, timeopt)
    lines: list[str] = []
    for section in SECTIONS:
        section(lines.append, r)
    path = run / 'report.md'
    path.write_text('\n'.join(lines) + '\n')
    return path
