"""PNG figures of an identification, like the paper's Figs. 5 and 7-10.

* ``identification_data.png``: the chirp input [V] and the measured speed [rad/s] (Fig. 5);
* ``validation_<model>.png``: measured and simulated speed per validation signal (Figs. 7, 9);
* ``sae_<model>.png``: the running sum of ``|y - yhat|`` per validation signal (Figs. 8, 10).

Uses matplotlib's object API with the Agg canvas (no pyplot, no display, thread safe).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .validation import IdentificationResult

__all__ = ['write_figures']


def _save(fig: Figure, path: Path) -> Path:
    # fixed margins: tight_layout measured every tick label and took 40 % of the time
    FigureCanvasAgg(fig)
    h = fig.get_figheight()
    fig.subplots_adjust(left=0.1, right=0.98, bottom=0.45 / h, top=1.0 - 0.45 / h,
                        hspace=min(0.6, 1.6 / h))
    fig.savefig(path, dpi=90)
    return path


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
