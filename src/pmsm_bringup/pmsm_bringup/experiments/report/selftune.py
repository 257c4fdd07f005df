"""Section 7 of the report: where self-tuning should pay (:mod:`..selftune`), from the run
folder's ``selftune.json`` (``pmsm demo --selftune``, ``pmsm selftune --out RUN``); absent,
the section is left out. Text only."""

from __future__ import annotations

from .analysis import RunData, load_json
from .format import fmt

__all__ = ['selftune_section', 'write_trials']

_PLANT = {'lti': 'the LTI plant (Table 1; inertia x m as k, b, c over m)',
          'physical': 'the physical drive model (tuned on its small-signal model at each '
                      "scenario's inertia, judged on the nonlinear drive)"}
_TUNES = (('pid_acs', 'ACS-PID'), ('fstpid_acs', 'ACS-FSTOPID'), ('pid_de', 'DE-PID'),
          ('fstpid_de', 'DE-FSTOPID'))
_CRIT = (('settling_time', 'settling', 1e3, 'ms'), ('delay_time', 'delay', 1e3, 'ms'),
         ('overshoot_percent', 'overshoot', 1.0, '%'),
         ('peak_deviation_percent', 'load dip', 1.0, '%'),
         ('recovery_time', 'recovery', 1e3, 'ms'))
_PARETO = {'a': 'FSTOPID dominates', 'b': 'PID dominates', 'equal': 'equal',
           'neither': 'trade-off'}


def _v(row: dict, k: str, sc: float) -> str:
    v = row.get(k)
    return 'n/a' if v is None else fmt(v * sc)


def _trial(w, res: dict) -> None:
    plant = res.get('plant', '?')
    w(f'### On {_PLANT.get(plant, plant)}\n')
    tunes = res.get('tunes', {})
    names = lambda s: ', '.join(x['name'] for x in s.get('scenarios', []))  # noqa: E731
    w(f'Tuned on {names(res.get("tune_set", {}))}; judged on '
      f'{names(res.get("held_out_set", {}))} (`jM_loadT`: inertia x M, a load step from 0 to '
      'T N m at 0.5 s, after a step from rest to 2 V).\n')
    w('| tune | gains | J on the tune set | J held out |\n| --- | --- | --- | --- |')
    for key, label in _TUNES:
        t = tunes.get(key)
        if t is None:
            continue
        if 'gains' not in t:
            w(f'| {label} | refused: {t.get("refused", "?")} | | |')
            continue
        g = ', '.join(f'{k} {fmt(v)}' for k, v in t['gains'].items())
        w(f'| {label} | {g} | {fmt(t.get("cost"))} | {fmt(t["held_out"]["cost"])} |')
    w('')
    for meth in ('acs', 'de'):
        v = res.get('verdicts', {}).get(meth)
        if not v:
            continue
        a = tunes[f'fstpid_{meth}']['held_out']['scenarios']
        b = tunes[f'pid_{meth}']['held_out']['scenarios']
        w(f'{meth.upper()} tunes, per held-out scenario (FSTOPID / PID):\n')
        w('| scenario | J | ' + ' | '.join(f'{lbl} [{u}]' for _, lbl, _, u in _CRIT)
          + ' | verdict 1 (J) | verdict 2 (Pareto) |')
        w('| --- ' * (len(_CRIT) + 4) + '|')
        wins, loses = [], []
        for n, c in v['scenarios'].items():
            ca, cb = c['cost']
            (wins if c['fstpid_lower'] else loses).append(
                f'{n} ({100.0 * (ca - cb) / cb:+.0f} %)' if cb else n)
            crit = ' | '.join(f'{_v(a[n], k, sc)} / {_v(b[n], k, sc)}' for k, _, sc, _ in _CRIT)
            w(f'| {n} | {fmt(ca)} / {fmt(cb)} | {crit} | '
              f'{"FSTOPID" if c["fstpid_lower"] else ("tie" if ca == cb else "PID")} | '
              f'{_PARETO[c["pareto"]]} |')
        ratio = v.get('ratio')
        w(f'\nWhere the fuzzy self-tuner beats the fixed PID ({meth.upper()}, {plant}): '
          f'{", ".join(wins) or "nowhere"}; where not: {", ".join(loses) or "nowhere"} (J of '
          'FSTOPID against the PID). Held-out J FSTOPID / PID = '
          f'{fmt(v["cost"][0])} / {fmt(v["cost"][1])} = **{fmt(ratio)}**'
          + ('' if v.get('tuned_ratio') is None else
             f' (on the tune set {fmt(v["tuned_ratio"])})') + '.\n')


def write_trials(w, trials: list[dict]) -> None:
    """The trials' text (one per plant)."""
    w('## 7. Where self-tuning should pay: inertia and load change\n')
    w('The paper\'s reason for a self-tuner is a drive whose load and inertia change. Both '
      'controllers are tuned on one set of inertias and load steps (up to the rated 1 N m of '
      'Table 3) and judged on held-out combinations, by the tune\'s J (the paper\'s five '
      'criteria and, after the load step, the peak deviation and recovery time) and by Pareto '
      'dominance over the criteria (`pmsm_bringup.experiments.selftune`).\n')
    for res in trials:
        _trial(w, res)


def selftune_section(w, r: RunData) -> None:
    """Section 7, when the run folder holds ``selftune.json``."""
    doc = load_json(r.run / 'selftune.json')
    if not doc:
        return
    write_trials(w, doc if isinstance(doc, list) else [doc])
