"""The report's commissioning section: what the measurement says of the model, the margins of
each tune on the model and against the measurement, and its verification on the plant
(predicted against measured).

Read from the run's ``identify.json`` (the identification node's answer: trusted band,
implied delay, the torque-limit check, the frequency check of every candidate) and each
``tune_<type>.json`` (``margins`` with ``measured``, ``verification``).
"""

from __future__ import annotations

import numpy as np

from pmsm_controller import controllers

from ..variants import tune_types
from .analysis import RunData
from .figures import save
from .format import fmt

__all__ = ['commissioning_section', 'plot_verification']


def _pyplot():
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    return plt


def plot_verification(r: RunData, target: str, ver: dict) -> str | None:
    """Measured and predicted speed (and command) of each verification attempt of a tune;
    the file name under ``figures/``, None without traces."""
    atts = [a for a in ver.get('attempts') or [] if a.get('trace')]
    plan = ver.get('plan') or {}
    if not atts or not plan:
        return None
    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.2), sharex=True)
    ts = float(plan.get('ts', r.ts or 1e-3))
    for i, a in enumerate(atts):
        tr = a['trace']
        every = int(tr.get('every', 1))
        t = np.arange(len(tr['y'])) * ts * every
        c = f'C{i}'
        lab = f'a = {a["a"]:g}' + (' (passed)' if a.get('passed') else ' (failed)')
        def cut(x, t=t):
            n = min(len(t), len(x))         # a trace a sample longer than the speed's
            return t[:n], x[:n]

        axes[0].plot(t, tr['y'], color=c, lw=1.0, label=f'measured, {lab}')
        axes[0].plot(*cut(tr['y_pred']), color=c, lw=0.9, ls='--', label=f'predicted, {lab}')
        axes[1].plot(*cut(tr['u']), color=c, lw=0.9)
        axes[1].plot(*cut(tr['u_pred']), color=c, lw=0.8, ls='--')
    r0 = atts[0]['trace'].get('r')
    if r0:
        t = np.arange(len(r0)) * ts * int(atts[0]['trace'].get('every', 1))
        axes[0].plot(t, r0, 'k:', lw=0.8, label='reference')
    axes[0].set_ylabel('speed [rad/s]')
    axes[1].set_ylabel('command [V]')
    axes[1].set_xlabel('time [s]')
    axes[0].legend(fontsize=7, loc='lower right')
    axes[0].set_title(f'Verification of the {controllers.get(target).label} tune on the plant: '
                      f'{ver.get("verdict")}', fontsize=10)
    for ax in axes:
        ax.grid(True, lw=0.3)
    name = f'verification_{target}.png'
    save(fig, r.figs / name, 90, hspace=0.15)
    plt.close(fig)
    return name


def _margin_row(label: str, m: dict) -> str:
    return (f'| {label} | {fmt(m.get("gain_margin_db"), 3)} | '
            f'{fmt(m.get("phase_margin_deg"), 3)} | {fmt(m.get("modulus_margin"), 3)} | '
            f'{fmt(m.get("gain_crossover_rad_s", m.get("crossover_rad_s")), 4)} | '
            f'{fmt(m.get("robust_peak"), 3) if "robust_peak" in m else "-"} |')


def commissioning_section(w, r: RunData) -> None:
    """Section 2b (module docstring)."""
    ident = r.ident or {}
    tunes = [(t, r.tunes.get(t)) for t in tune_types()]
    tunes = [(t, tp) for t, tp in tunes if tp]
    if not tunes and not ident.get('trusted_band_rad_s'):
        return
    w('## 2b. Commissioning: the model against the measurement, and the gains on the '
      'plant\n')
    band = ident.get('trusted_band_rad_s')
    if band:
        w(f'The drive\'s frequency response measured from the chirp (H1 with coherence, the '
          f'figure of section 1) trusts the chosen model **{ident.get("best")}** from '
          f'{fmt(band[0])} to {fmt(band[1])} rad/s ({fmt(band[0] / (2 * np.pi))} to '
          f'{fmt(band[1] / (2 * np.pi))} Hz); delay of the model '
          f'{fmt(1e3 * (ident.get("delay_s") or 0.0))} ms, the delay the measurement implies '
          f'for its delay-free part '
          f'{fmt(1e3 * (ident.get("implied_delay_s") or 0.0))} ms.\n')
    lim = ident.get('limits') or {}
    if lim:
        if lim.get('torque_measured'):
            tried = lim.get('tried') or []
            w('The drive\'s torque during the chirp, against its limit: '
              + '; '.join(f'{t["amplitude"]:g} V: {fmt(t["percent"], 3)} % of the samples at '
                          f'{fmt(t.get("limit_nm"), 3)} N m' for t in tried)
              + f'. Chirp used: {fmt(lim.get("chirp_amplitude"))} V.\n')
        else:
            w('The drive\'s torque was not measured (no effort in the speed samples): the '
              'chirp was not checked against the current limit.\n')
    checks = ident.get('frequency_check') or {}
    if checks:
        w('| candidate | RMS phase error [deg] | RMS gain error [dB] | agrees |\n'
          '| --- | --- | --- | --- |')
        for name, c in checks.items():
            if c:
                w(f'| {name} | {fmt(c["phase_rms_deg"], 3)} | {fmt(c["gain_rms_db"], 3)} | '
                  f'{fmt(c["consistent"])} |')
        w('')
    for t, tp in tunes:
        label = controllers.get(t).label
        mg = tp.get('margins') or {}
        w(f'**{label} tune.** Margins of the tuned gains at {fmt(mg.get("rate_hz"))} Hz with '
          f'{fmt(1e3 * (mg.get("io_delay") or 0.0))} ms of delay, on the model and on the '
          'measured loop (C times the measured response, over the trusted band; robust peak: '
          'max |T Delta| against the model\'s error bound, below 1 to pass):\n')
        w('| loop | gain margin [dB] | phase margin [deg] | modulus margin | crossover '
          '[rad/s] | robust peak |\n| --- | --- | --- | --- | --- | --- |')
        w(_margin_row('model', mg))
        if mg.get('measured'):
            w(_margin_row('measured', mg['measured']))
        w('')
        if mg.get('at_search_edge'):
            w(f'At the top of their search range: {", ".join(mg["at_search_edge"])} (the range '
              'may need to grow, or the answer is suspect).\n')
        ver = tp.get('verification')
        if not ver:
            continue
        w(f'Verification on the plant: **{ver.get("verdict")}**: {ver.get("reason")}.\n')
        rows = ver.get('attempts') or []
        if rows:
            w('| attempt (a) | step up | step back | passed |\n| --- | --- | --- | --- |')
            for a in rows:
                def cell(k, a=a):
                    j = a.get(k) or {}
                    if not j:
                        return a.get('aborted') or 'not run'
                    return (f'{fmt(j.get("max_error_to_prediction"), 3)} rad/s off the '
                            f'prediction (allowed {fmt(j.get("allowed_error"), 3)}), shift '
                            f'{j.get("shift_samples", 0)}' + (
                                '' if j.get('passed') else ': ' + '; '.join(j.get('reasons'))))
                w(f'| {a["a"]:g} | {cell("up")} | {cell("down")} | {fmt(a.get("passed"))} |')
            w('')
        png = plot_verification(r, t, ver)
        if png:
            w(f'![verification {t}](figures/{png})\n')
