"""Section 5 of the report: the paper's claim, judged by the objective the tunes minimized.

One objective (:mod:`pmsm_acs_tuner.cost`): the tune's J over the paper's five criteria (rise
time, peak overshoot, settling time, steady-state error, delay time: ``cost.CRITERIA``) with
the weights and targets of this run's tune (its answer's ``cost_spec``; the defaults when a
run predates it, said so). Per test, from the recorded runs:

* **verdict 1, the tune's objective:** J of each controller on the test
  (:func:`pmsm_acs_tuner.cost.criteria_cost` of the measured criteria, the test's step as the
  amplitude): the lower J wins;
* **verdict 2, Pareto dominance** over the five criteria
  (:func:`pmsm_acs_tuner.cost.dominance`): one controller dominates when it is no worse in
  every criterion and better in one; else it is a trade-off;
* **the paper's claim per test**, in the paper's words and on the criteria it names
  (:data:`PAPER_CLAIMS`): met when FSTOPID is better in each of them (a value that is 0 for
  both, nothing left to improve, counts as met: :data:`ZERO`). A criterion the tune did not
  weigh (weight 0, and the error removal time, which no tune term holds) is marked so in the
  tables and in the verdict.

The held-out scenarios (simulated on the identified model after each tune, never seen by the
search) get the same two verdicts from the tune answers' rows (their J is the tune's own
scenario cost). No rclpy.
"""

from __future__ import annotations

from pmsm_acs_tuner.cost import CRITERIA, CostSpec, criteria_cost, dominance, weighed

from ..paper_tests import make_experiment
from ..variants import BASE, LABELS, others, tune_types, tuned_variant
from .analysis import RunData, variant_metrics
from .format import fmt

__all__ = ['PAPER_CLAIMS', 'claim_section', 'cost_spec_of', 'test_verdicts', 'claim_met']

PAPER_CLAIMS: dict[int, tuple[str, tuple[str, ...]]] = {
    1: ('"The FSTOPID decreases the settling time and removes the steady-state error faster '
        'than the PID"', ('settling_time', 'error_removal_time')),
    2: ('"a lower overshoot and smaller settling time are seen using FSTOPID than the optimal '
        'PID"', ('overshoot_percent', 'settling_time')),
    3: ('"FSTOPID is found to produce better performance in the rise time, peak overshoot and '
        'the steady state error, settling time and delay time than optimal PID"',
        ('rise_time', 'overshoot_percent', 'steady_state_error_percent', 'settling_time',
         'delay_time')),
}
"""Per test: the paper's sentence (section VI) and the criteria it names."""

ZERO = 1e-9
"""A criterion at most this (s or %) for both controllers leaves nothing to improve: a claim
of "better" counts as met there (no overshoot, no steady-state error)."""

_LABEL = {c.key: c.label for c in CRITERIA} | {'iae': 'IAE (J tie-break)',
                                               'error_removal_time': 'error removal (1 %)'}
_SCALE = {'rise_time': (1e3, 'ms'), 'settling_time': (1e3, 'ms'), 'delay_time': (1e3, 'ms'),
          'overshoot_percent': (1.0, '%'), 'steady_state_error_percent': (1.0, '%'),
          'iae': (1.0, 'rad'), 'error_removal_time': (1e3, 'ms')}
_KEYS = (*(c.key for c in CRITERIA), 'iae', 'error_removal_time')


def cost_spec_of(r: RunData) -> tuple[CostSpec, bool]:
    """The cost the run's PID tune minimized (its answer's ``cost_spec``) and whether it was
    recorded (False: the defaults)."""
    d = (r.tunes.get(BASE) or {}).get('cost_spec')
    if isinstance(d, dict):
        try:
            return CostSpec(**d), True
        except (TypeError, ValueError):
            pass
    return CostSpec(), False


def _weight_text(spec: CostSpec, key: str) -> str:
    if key == 'error_removal_time':
        return 'not weighed by the tune'
    if not weighed(spec, key):
        return 'not weighed by the tune'
    if key == 'iae':
        return f'c_tie {fmt(spec.c_tie)} (IAE / step)'
    c = next(c for c in CRITERIA if c.key == key)
    sc, unit = _SCALE[key]
    return (f'{c.weight} {fmt(getattr(spec, c.weight))} beyond '
            f'{fmt(getattr(spec, c.target) * sc)} {unit}')


def _criteria(m: dict, amp: float, spec: CostSpec) -> dict:
    """The measured criteria of one run (percent error from rad/s), J and its terms."""
    j = criteria_cost(m, amp, spec)
    vals = dict(j['values'])
    vals['error_removal_time'] = m.get('error_removal_time')
    for k, v in vals.items():
        if isinstance(v, float) and v == float('inf'):
            vals[k] = None
    return {'values': vals, 'cost': j['cost'], 'settled': j['settled']}


def claim_met(test: int, a: dict, b: dict) -> tuple[bool, list[str]]:
    """Whether the paper's claim of ``test`` holds for FSTOPID values ``a`` against the PID's
    ``b`` (:data:`PAPER_CLAIMS`), and the criteria where it does not."""
    fails = []
    for k in PAPER_CLAIMS[test][1]:
        x, y = a.get(k), b.get(k)
        d = dominance({k: x}, {k: y}, (k,))
        nothing_left = d == 'equal' and x is not None and abs(x) <= ZERO
        if not (d == 'a' or nothing_left):
            fails.append(k)
    return not fails, fails


def test_verdicts(r: RunData, n: int, spec: CostSpec) -> dict | None:
    """The verdicts of test ``n``: ``{'rows': {variant: criteria}, 'versus': {variant:
    {'cost', 'pareto', 'claim', 'fails', 'better', 'worse'}}}``; None without the ACS-PID
    run and another."""
    rows = variant_metrics(r, n)
    if BASE not in rows or len(rows) < 2:
        return None
    exp = make_experiment(n, r.spv)
    amp = exp.reference - exp.y0
    crit = {v: _criteria(m, amp, spec) for v, m in rows.items()}
    base = crit[BASE]
    out = {}
    for v, c in crit.items():
        if v == BASE:
            continue
        a, b = c['values'], base['values']
        keys = [k.key for k in CRITERIA]
        better = [k for k in keys if dominance({k: a[k]}, {k: b[k]}, (k,)) == 'a']
        worse = [k for k in keys if dominance({k: a[k]}, {k: b[k]}, (k,)) == 'b']
        met, fails = claim_met(n, a, b)
        out[v] = {'cost': (c['cost'], base['cost']), 'pareto': dominance(a, b),
                  'claim': met, 'fails': fails, 'better': better, 'worse': worse}
    return {'rows': crit, 'versus': out}


def _cell(key: str, v) -> str:
    if v is None:
        return 'not reached' if key != 'settling_time' else 'not settled'
    sc, _ = _SCALE[key]
    return fmt(v * sc)


_PARETO = {'a': 'dominates the {b}', 'b': 'is dominated by the {b}', 'equal': 'ties the {b}',
           'neither': 'trades off against the {b}'}


def _names(keys, spec: CostSpec) -> str:
    return ', '.join(_LABEL[k] + ('' if k != 'error_removal_time' and weighed(spec, k)
                                  else ' (not weighed by the tune)') for k in keys) or 'none'


def _cost_verdict(label: str, a: float, b: float, spec: CostSpec) -> str:
    if a >= spec.worst and b >= spec.worst:
        return 'neither settled (both J = worst)'
    if a == b:
        return f'J {fmt(a)} both: a tie'
    win = label if a < b else LABELS[BASE]
    return (f'J {fmt(a)} / {fmt(b)}: **{win}** lower by {fmt(abs(a - b))} '
            f'({100.0 * abs(a - b) / max(a, b):.0f} %)')


def claim_section(w, r: RunData) -> None:
    """Section 5: per test, every criterion of each controller, the tune's J on the test, the
    Pareto verdict and the paper's claim met or not; then the held-out scenarios."""
    w('## 5. The paper\'s claim, measured\n')
    spec, recorded = cost_spec_of(r)
    w('One objective for the tunes and the verdicts: the tune\'s cost J over the paper\'s five '
      'criteria (rise time, peak overshoot, settling time, steady-state error, delay time), '
      'each term `weight x max(0, value - target)`, plus the IAE tie-break '
      '(`pmsm_acs_tuner.cost`), with the weights of this run\'s tune'
      + ('' if recorded else ' (not in its answer: the defaults)') + '. Verdict 1: the lower J '
      'on the recorded test. Verdict 2: Pareto dominance over the five criteria. The paper\'s '
      'claim per test: FSTOPID better in each criterion the paper names there.\n')
    verdicts = {n: test_verdicts(r, n, spec) for n in (1, 2, 3)}
    if not any(verdicts.values()):
        w('_Needs the PID and FSTOPID runs of at least one test._\n')
        return
    summary = []
    for n, tv in verdicts.items():
        if tv is None:
            continue
        rows = tv['rows']
        names = list(rows)
        w(f'### Test {n}\n')
        w('| criterion | weight in J | ' + ' | '.join(LABELS[v] for v in names) + ' |')
        w('| --- | --- |' + ' --- |' * len(names))
        for k in _KEYS:
            sc, unit = _SCALE[k]
            w(f'| {_LABEL[k]} [{unit}] | {_weight_text(spec, k)} | '
              + ' | '.join(_cell(k, rows[v]['values'].get(k)) for v in names) + ' |')
        w('| **J on this test** | | ' + ' | '.join(fmt(rows[v]['cost']) for v in names) + ' |')
        w('')
        text, keys = PAPER_CLAIMS[n]
        for v, vs in tv['versus'].items():
            label = LABELS[v]
            pareto = _PARETO[vs['pareto']].format(b=LABELS[BASE])
            w(f'- {label}: verdict 1 ({_cost_verdict(label, *vs["cost"], spec)}); verdict 2: '
              f'it {pareto} (better in {_names(vs["better"], spec)}; worse in '
              f'{_names(vs["worse"], spec)}); the paper\'s claim {text}: '
              f'**{"met" if vs["claim"] else "not met"}**'
              + ('' if vs['claim'] else f' (not better in {_names(vs["fails"], spec)})') + '.')
            summary.append((n, v, vs))
        w('')
    w('Summary, per variant:\n')
    for o in others():
        vs = [(n, x) for n, v, x in summary if v == o.name]
        if not vs:
            continue
        met = [n for n, x in vs if x['claim']]
        lower = [n for n, x in vs if x['cost'][0] < x['cost'][1]]
        dom = [n for n, x in vs if x['pareto'] == 'a']
        tested = ', '.join(str(n) for n, _ in vs)
        w(f'- {o.label}: the paper\'s claim met in test(s) {", ".join(map(str, met)) or "none"} '
          f'of {tested}; lower J in {", ".join(map(str, lower)) or "none"}; Pareto-dominates '
          f'the {LABELS[BASE]} in {", ".join(map(str, dom)) or "none"}.')
    w('')
    _held_out(w, r, spec)


def _held_out(w, r: RunData, spec: CostSpec) -> None:
    """Each other tune against the base one on each held-out scenario: J (the tune's own
    scenario cost) and Pareto dominance over the five criteria."""
    hp = ((r.tunes[BASE] or {}).get('held_out') or {}).get('scenarios') or {}
    for t in tune_types()[1:]:
        hf = ((r.tunes[t] or {}).get('held_out') or {}).get('scenarios') or {}
        names = [n for n in hp if n in hf]
        if not names:
            continue
        label = tuned_variant(t).label
        short = label.split(' (')[0]
        w(f'On the held-out scenarios (simulated on the identified model with each tune\'s '
          f'gains after the tune; {short} / {LABELS[BASE]}):\n')
        w('| scenario | J | settling time [ms] | delay time [ms] | overshoot [%] | verdict 1 '
          '| verdict 2 |\n| --- | --- | --- | --- | --- | --- | --- |')
        lower = dom = 0
        for n in names:
            a, b = hf[n], hp[n]
            ca, cb = a.get('cost'), b.get('cost')
            v1 = ('tie' if ca == cb else (short if (ca or 0) < (cb or 0) else LABELS[BASE]))
            lower += v1 == short
            d = dominance(a, b)
            dom += d == 'a'
            v2 = {'a': f'{short} dominates', 'b': f'{LABELS[BASE]} dominates',
                  'equal': 'equal', 'neither': 'trade-off'}[d]

            w(f'| {n} | {fmt(ca)} / {fmt(cb)} | {_pair("settling_time", a, b)} | '
              f'{_pair("delay_time", a, b)} | {_pair("overshoot_percent", a, b)} | {v1} | '
              f'{v2} |')
        w(f'\n{label}: lower J on {lower} and Pareto-dominates on {dom} of {len(names)} '
          'held-out scenarios.\n')


def _inf(v):
    return None if v is None or (isinstance(v, float) and v == float('inf')) else v


def _pair(k: str, a: dict, b: dict) -> str:
    def one(d: dict) -> str:
        return _cell(k, _inf(d[k])) if k in d else 'n/a'
    return f'{one(a)} / {one(b)}'
