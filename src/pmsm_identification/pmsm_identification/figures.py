"""PNG figures of an identification, like the paper's Figs. 5 and 7-10.

* ``identification_data.png``: the chirp input [V] and the measured speed [rad/s] (Fig. 5);
* ``validation_<model>.png``: measured and simulated speed per validation signal (Figs. 7, 9);
* ``sae_<model>.png``: the running sum of ``|y - yhat|`` per validation signal (Figs. 8, 10);
* ``frequency_response.png``: the measured frequency response (gain, phase, coherence) with
  every candidate structure overlaid, the band where the chosen model is trusted shaded and
  the crossover region the choice weighed marked (:func:`bode_figure`).

Uses matplotlib's object API with the Agg canvas (no pyplot, no display, thread safe).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .validation import IdentificationResult

__all__ = ['write_figures', 'bode_figure']


def bode_figure(frf, curves: list[tuple[str, np.ndarray]], path, band=None, region=None,
                title: str = 'Measured frequency response and the candidate models',
                bound=None) -> Path:
    """A Bode plot of the measured response ``frf`` (a
    :class:`pmsm_identification.frequency.FrequencyResponse`) with ``curves`` (label, response
    on ``frf.w``) overlaid, the ``band`` [rad/s] shaded, the ``region`` (mask of the grid)
    marked on the phase, the coherence below and, with ``bound``, the model's error bound."""
    f = frf.w / (2.0 * np.pi)
    rows = 3 if bound is None else 4
    fig = Figure(figsize=(8, 2.1 * rows + 0.6))
    axes = fig.subplots(rows, 1, sharex=True)
    ax_m, ax_p, ax_c = axes[:3]
    ax_m.semilogx(f, frf.magnitude_db, 'k.', ms=3, label='measured (H1)')
    ax_p.semilogx(f, frf.phase_deg, 'k.', ms=3)
    for label, h in curves:
        ax_m.semilogx(f, 20.0 * np.log10(np.abs(h)), lw=0.9, label=label)
        ph = np.degrees(np.unwrap(np.angle(h)))
        # on the measured phase's branch at the first point
        ph += 360.0 * np.round((frf.phase_deg[0] - ph[0]) / 360.0)
        ax_p.semilogx(f, ph, lw=0.9)
    if region is not None and np.any(region):
        ax_p.semilogx(f[region], frf.phase_deg[region], 'o', mfc='none', mec='tab:red', ms=5,
                      label='crossover region')
        ax_p.legend(loc='lower left', fontsize=7)
    ax_c.semilogx(f, frf.coherence, 'k-', lw=0.9)
    ax_c.set_ylim(0.0, 1.05)
    ax_c.set_ylabel('coherence')
    if bound is not None:
        ax_b = axes[3]
        ax_b.semilogx(f, np.minimum(np.asarray(bound, float), 10.0), 'k-', lw=0.9)
        ax_b.set_ylabel('error bound')
        ax_b.set_yscale('log')
    for ax in axes:
        if band is not None:
            ax.axvspan(band[0] / (2 * np.pi), band[1] / (2 * np.pi), color='tab:green',
                       alpha=0.08, lw=0)
        ax.grid(True, which='both', lw=0.3)
    ax_m.set_ylabel('gain [dB]')
    ax_p.set_ylabel('phase [deg]')
    axes[-1].set_xlabel('frequency [Hz]')
    ax_m.legend(loc='lower left', fontsize=7)
    ax_m.set_title(title, fontsize=10)
    return _save(fig, Path(path))


def _save(fig: Figure, path: Path) -> Path:
    # fixed margins: tight_layout measured every tick label and took 40 % of the time
    FigureCanvasAgg(fig)
    h = fig.get_figheight()
    fig.subplots_adjust(left=0.1, right=0.98, bottom=0.45 / h, top=1.0 - 0.45 / h,
                        hspace=min(0.6, 1.6 / h))
    fig.savefig(path, dpi=90)
    return path


def figure_names(result: IdentificationResult, models: list[str] | None = None) -> list[str]:
    """The files :func:`write_figures` writes for ``result``, in its order (known before any
    is drawn: the identification node answers with them and draws after)."""
    names = ['identification_data.png']
    if result.frf is not None:
        names.append('frequency_response.png')
    for name in models or [m.name for m in result.models]:
        if result.scores.get(name):
            names += [f'validation_{name}.png', f'sae_{name}.png']
    return names


def write_figures(result: IdentificationResult, chirp: tuple[np.ndarray, np.ndarray],
                  records: dict[str, tuple[np.ndarray, np.ndarray]],
                  outdir: str | os.PathLike, models: list[str] | None = None,
                  y_label: str = 'speed [rad/s]') -> list[Path]:
    """Write the figures to ``outdir``; returns the paths.

    Parameters
    ----------
    result : IdentificationResult
    chirp : (u, y)
        Estimation record.
    records : dict
        Validation records ``signal -> (u, y)``.
    models : list of str, optional
        Models to draw validation figures for (default: every candidate).
    """
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    ts = result.ts
    paths = []
    u, y = chirp
    t = np.arange(len(u)) * ts
    fig = Figure(figsize=(8, 5))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.plot(t, u, lw=0.7)
    ax1.set_ylabel('command [V]')
    ax1.set_title('Input/output data, chirp excitation (eq. 1)')
    ax2.plot(t, y, lw=0.7, label='measured')
    ax2.plot(t, result.model().simulate(u), lw=0.7, ls='--', label=f'{result.best} model')
    ax2.set_ylabel(y_label)
    ax2.set_xlabel('time [s]')
    ax2.legend(loc='upper right')
    paths.append(_save(fig, out / 'identification_data.png'))
    if result.frf is not None:
        frf = result.frf
        curves = [(f'{m.name}' + (' (chosen)' if m.name == result.best else ''),
                   m.response(frf.w)) for m in result.models]
        trust = result.trust or {}
        paths.append(bode_figure(frf, curves, out / 'frequency_response.png',
                                 band=trust.get('band'), region=result.region,
                                 bound=trust.get('error_bound')))
    for name in models or [m.name for m in result.models]:
        sc = result.scores.get(name, {})
        if not sc:
            continue
        n = len(sc)
        fig = Figure(figsize=(8, 2.2 * n + 0.6))
        axes = np.atleast_1d(fig.subplots(n, 1))
        fig2 = Figure(figsize=(8, 2.2 * n + 0.6))
        axes2 = np.atleast_1d(fig2.subplots(n, 1))
        for ax, ax2, (sig, s) in zip(axes, axes2, sc.items(), strict=True):
            rec = records[sig]
            start = int(rec[2]) if len(rec) > 2 else 0
            yv = np.asarray(rec[1], float)[start:]
            tv = (start + np.arange(len(yv))) * ts
            ax.plot(tv, yv, lw=0.8, label='measured')
            ax.plot(tv, s.yhat, lw=0.8, ls='--', label=f'{name}: fit {s.fit_percent:.1f}%')
            ax.set_ylabel(y_label)
            ax.set_title(f'{sig} input', fontsize=9)
            ax.legend(loc='lower right', fontsize=8)
            ax2.plot(tv, np.cumsum(np.abs(yv - s.yhat)), lw=0.9)
            ax2.set_ylabel('sum |y - yhat|')
            ax2.set_title(f'{sig} input: SAE {s.sae:.4g}', fontsize=9)
        axes[-1].set_xlabel('time [s]')
        axes2[-1].set_xlabel('time [s]')
        fig.suptitle(f'Model validation, {name}')
        fig2.suptitle(f'Sum of absolute error, real vs model {name}')
        paths.append(_save(fig, out / f'validation_{name}.png'))
        paths.append(_save(fig2, out / f'sae_{name}.png'))
    return paths
