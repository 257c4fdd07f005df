"""The report's sections 6: a physical-plant run's gap to its identified model
(``sim_gap.json``) and ``pmsm demo --compare``'s run at another drive profile."""

from __future__ import annotations

from ..variants import LABELS, VARIANTS
from .analysis import RunData, load_json, run_summary
from .format import fmt, ms

__all__ = ['sim_gap_markdown', 'sim_gap_section', 'compare_section']


def sim_gap_markdown(w, gap: dict) -> None:
    """The sim-to-model gap ``gap`` (:func:`pmsm_bringup.experiments.sim_gap.compute_gap`,
    ``sim_gap.json``) as the report's section 6."""
    w('## 6. Sim-to-model gap: the physical plant against its identified model\n')
    w('The plant of this run is the physical drive model (PMSM in dq coordinates, the '
      "drive's current and speed loops, friction, the load on the shaft, the analog speed "
      'output and the 12-bit ADC: doc/plant.md), not a transfer function. The model '
      'identified from its chirp, the gains tuned on that model, and the same gains run '
      'on the physical plant and (offline, the same law) on the identified model.\n')
    idn = gap.get('identified') or {}
    fit = gap.get('identified_fit_percent')
    w(f'- Identified model: **{idn.get("best")}**, num {idn.get("num")}, den '
      f'{idn.get("den")}; validation fit on the physical plant '
      f'**{"?" if fit is None else f"{fit:.1f}"} %**.')
    fits = gap.get('fit_percent_by_structure') or {}
    if fits:
        w('- Fit by structure: ' + ', '.join(f'{k} {v:.1f} %' for k, v in fits.items())
          + '.')
    mg = gap.get('margins') or {}
    if mg.get('identified') and mg.get('physical_small_signal'):
        def one(m):
            pm, gm = m['phase_margin_deg'], m['gain_margin_db']
            return (f'phase margin {"?" if pm is None else f"{pm:.1f}"} deg, gain margin '
                    f'{"?" if gm is None else f"{gm:.1f}"} dB, closed-loop |z|max '
                    f'{m["max_pole_magnitude"]:.4f} ({"stable" if m["stable"] else "unstable"})')
        w(f'- The ACS-PID loop at 1 kHz on the identified model: '
          f'{one(mg["identified"])}; on the physical plant\'s own small-signal model '
          f'(pmsm_daq_bridge.physical.small_signal_tf, off the current limit): '
          f'{one(mg["physical_small_signal"])}.')
    w('')
    w('| test | controller | settling on the physical plant [ms] | on the identified '
      'model [ms] | overshoot physical / model [%] | IAE physical / model |\n'
      '| --- | --- | --- | --- | --- | --- |')
    for n, rows in gap.get('tests', {}).items():
        for v in VARIANTS:
            if v not in rows:
                continue
            p, m = rows[v]['physical'], rows[v]['identified']
            w(f'| {n} | {v} | {ms(p["settling_time"])} | {ms(m["settling_time"])} | '
              f'{p["overshoot_percent"]:.2f} / {m["overshoot_percent"]:.2f} | '
              f'{p["iae"]:.4g} / {m["iae"]:.4g} |')
    w('')
    w('')


def compare_section(w, r: RunData) -> None:
    """Section 6 of ``pmsm demo --compare``: the same job at another drive profile."""
    run, meta, spv, timeopt = r.run, r.meta, r.spv, r.timeopt
    if not meta.get('compare'):
        return
    other = (run / meta['compare']).resolve()
    w('## 6. The same job at another drive profile\n')
    if not (other / 'run.json').exists():
        w(f'_The comparison run `{meta["compare"]}` is missing._\n')
        return
    a, b = run_summary(run, spv, timeopt), run_summary(other, spv, timeopt)
    ha = f'{a["profile"]} ({fmt(a["rate_hz"])} Hz, {fmt(a["io_delay_ms"])} ms)'
    hb = f'{b["profile"]} ({fmt(b["rate_hz"])} Hz, {fmt(b["io_delay_ms"])} ms)'
    w(f'This run ({ha}) beside [{meta["compare"]}]({meta["compare"]}/report.md) ({hb}): '
      'identified, tuned and tested the same way, each at its own rate and I/O delay. '
      'Settling times in ms (2 % band).\n')
    w(f'| experiment | settling {ha} | settling {hb} | overshoot [%] | IAE [rad] |\n'
      '| --- | --- | --- | --- | --- |')
    for name in sorted(set(a['tests']) | set(b['tests'])):
        ra, rb = a['tests'].get(name, {}), b['tests'].get(name, {})
        w(f'| {name} | {ms(ra.get("settling_time"))} | {ms(rb.get("settling_time"))} | '
          f'{fmt(ra.get("overshoot_percent"))} / {fmt(rb.get("overshoot_percent"))} | '
          f'{fmt(ra.get("iae"))} / {fmt(rb.get("iae"))} |')
    w('')
    rows = []
    for s in (a, b):
        m = s['margins']
        if m is None:
            continue
        rows.append(f'| {s["profile"]} | {fmt(m["gain_margin_db"])} dB | '
                    f'{fmt(m["phase_margin_deg"])} deg | {fmt(m["modulus_margin"])} | '
                    f'{m["max_pole_magnitude"]:.4f} | ' + ' / '.join(
                        ms(s['bounds'].get(n)) for n in (1, 2, 3)) + ' |')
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



def sim_gap_section(w, r: RunData) -> None:
    """Section 6 of a run on the physical plant (its ``sim_gap.json``)."""
    gap = load_json(r.run / 'sim_gap.json')
    if gap:
        sim_gap_markdown(w, gap)
