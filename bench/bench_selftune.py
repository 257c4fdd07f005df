"""Where self-tuning should pay (``make bench BENCH_ARGS=selftune``): the fuzzy self-tuner
against a fixed PID on a drive whose inertia (x0.5, x2, x4) and load (steps up to the rated
1 N m) change, tuned on one scenario set and judged on a held-out set
(:mod:`pmsm_bringup.experiments.selftune`), on the LTI plant (Table 1, inertia as its
coefficients over J) and on the physical drive model (tuned on its small-signal model at each
scenario's inertia, judged on the nonlinear drive).

Figures: the held-out cost J of the ACS-tuned FSTOPID over that of the ACS-tuned PID
(``selftune_heldout_cost_ratio_{lti,physical}``; below 1: the self-tuner wins), the same for
the differential-evolution tunes (``_de``), the tuned-set ratio (``_tuned``), and how many
held-out scenarios FSTOPID wins on J; each note has the per-scenario costs and gains.
"""

from __future__ import annotations

import math

from benchkit import fig, load_note, main
from pmsm_bringup.experiments.selftune import run_trial


def _note(res: dict, meth: str) -> str:
    v = res['verdicts'].get(meth, {})
    per = ', '.join(f'{n} {c["cost"][0]:.4g} vs {c["cost"][1]:.4g} ({c["pareto"]})'
                    for n, c in v.get('scenarios', {}).items())
    t = res['tunes']
    gains = '; '.join(f'{k}: ' + (', '.join(f'{g}={x:.4g}' for g, x in t[k]['gains'].items())
                                  if 'gains' in t[k] else t[k].get('refused', '?'))
                      for k in (f'pid_{meth}', f'fstpid_{meth}') if k in t)
    return (f'held-out J per scenario FSTOPID vs PID (Pareto: a = FSTOPID dominates): {per}; '
            f'{gains}')


def _figs(res: dict, plant: str) -> dict:
    out = {}
    where = ('the LTI plant (Table 1; inertia x m as k, b, c over m)' if plant == 'lti' else
             'the physical drive model (tuned on its small-signal model per inertia, judged on '
             'the nonlinear drive)')
    for meth, sfx in (('acs', ''), ('de', '_de')):
        v = res['verdicts'].get(meth)
        if not v:
            continue
        ratio = v['ratio'] if v['ratio'] is not None else math.nan
        out[f'selftune_heldout_cost_ratio_{plant}{sfx}'] = fig(
            ratio, 'ratio', f'held-out J of FSTOPID over the PID ({meth.upper()} tunes, '
            f'{v["cost"][0]:.4g} / {v["cost"][1]:.4g}) on {where}: tuned on inertia x '
            'load step (0.5, 0.5), (2, 1.0), (4, 0.5) N m, judged on (0.5, 1.0), (2, 0.5), '
            f'(4, 1.0); below 1: the self-tuner wins; {_note(res, meth)}; {load_note()}')
        wins = sum(1 for c in v['scenarios'].values() if c['fstpid_lower'])
        out[f'selftune_heldout_fstpid_wins_{plant}{sfx}'] = fig(
            wins, 'scenarios', f'held-out scenarios (of {len(v["scenarios"])}) where FSTOPID '
            f'has the lower J ({meth.upper()} tunes, {plant})')
        if v.get('tuned_ratio') is not None:
            out[f'selftune_tuned_cost_ratio_{plant}{sfx}'] = fig(
                v['tuned_ratio'], 'ratio', f'the same on the tune set ({meth.upper()}, '
                f'{plant}): FSTOPID seeded from the PID, at most 1 for the ACS')
    return out


def run() -> dict:
    out = {}
    for plant in ('lti', 'physical'):
        res = run_trial(plant, threads=2)
        out.update(_figs(res, plant))
        out[f'selftune_trial_s_{plant}'] = fig(res['seconds'], 's',
                                               f'the whole trial on {plant}: four tunes and '
                                               f'their judgement; {load_note()}')
    return out


if __name__ == '__main__':
    main(run)
