"""Commissioning of tuned gains: verify them on the plant, back off, or roll back.

:func:`verify_gains` is the procedure of :mod:`pmsm_acs_tuner.verify` against a plant reached
through a :class:`PlantIO` (the ``acs_tuner`` node gives one over ROS; tests give fakes):

1. the step about the operating point ``r0`` (the given reference, else the tune's
   ``loop.reference``) with windows long enough for the predicted response to settle (five
   times its settling, at most :data:`MAX_WINDOW`; gains whose predicted step needs more
   than a third of that to settle are not run: rolled back, said why);
2. for the new gains, then each back-off ``prev + a (new - prev)``: set the gains and the
   controller's mode (the tune's target) atomically, run the step, predict the same step on
   the model, judge both windows (each against the prediction delayed by the number of
   samples, up to a tenth of the window or 20 ms, that fits it best: the reference reaches the
   controller some samples after it is published); the first that passes stays;
   gains that pass the small step make the operating step too (``spec.operating_step``): from
   ``r0`` to rest and back, judged on what the drive did (overshoot, settling, oscillation:
   :func:`pmsm_acs_tuner.verify.judge_operating_step`), where a drive at its current limit
   leaves the linear prediction;
3. none passed: the previous gains and mode are set back (``rolled_back``); otherwise the
   previous mode is set back with the gains that passed (``verified``, ``backed_off``).

With ``reidentify`` (a callable ``model -> (tuner, gains)`` that retunes on a model), a
verification that did not pass the new gains as they are (backed off or rolled back) is
learnt from: the model is refitted from its longest closed-loop record
(:func:`pmsm_acs_tuner.reidentify.refit`), retuned on, and the new gains verified again, for
up to ``rounds`` rounds, until the tuned gains pass as they are (``relearned`` in the
answer: each round's refit and gains); after the last round the verification of the last
gains stands (and its back-off or roll-back).

The answer: ``{'verdict', 'reason', 'gains' (in force afterwards), 'attempts': [{'a',
'gains', 'passed', 'up', 'down' (judge_step figures), 'aborted', 'trace' (measured and
predicted, decimated)}], 'plan', 'spec', 'noise_sigma'}``.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from .verify import (
    StepPlan,
    VerifySpec,
    backed_off,
    judge_operating_step,
    judge_step,
    noise_sigma,
    plan_step,
)

__all__ = ['PlantIO', 'verify_gains', 'settling_samples']

TRACE_POINTS = 600
"""Most points of a trace kept in the answer."""
MAX_WINDOW = 3.0
"""Longest step window [s] (and hold before the step): gains whose predicted step needs more
than a third of it to settle are not run on the plant."""


class PlantIO(Protocol):
    """How the commissioning reaches the plant and the controller."""

    def apply(self, values: dict) -> tuple[bool, str]:
        """Set controller parameters atomically; ``(ok, why)``."""

    def run(self, plan: StepPlan, abort_limit: float):
        """Run the plan; a :class:`pmsm_acs_tuner.verify.StepRecord`."""


def settling_samples(y, r, step: float, band: float = 0.02) -> int | None:
    """Samples until ``y`` stays within ``band |step|`` of ``r`` for good (None: never)."""
    e = np.abs(np.asarray(y, dtype=float) - r)
    out = np.flatnonzero(e > band * abs(step))
    if not out.size:
        return 0
    k = int(out[-1]) + 1
    return None if k >= e.size else k


def _vector(tuner, gains: dict) -> np.ndarray:
    return np.array([float(gains[n]) for n in tuner.gain_names])


def _plan(tuner, gains: dict, r0: float, spec: VerifySpec) -> StepPlan:
    """The step with holds long enough for the prediction: the approach from rest to ``r0``
    settled before the step (1.5 x its settling, at least ``spec.settle``) and each window
    at least 5 x the step's predicted settling (``spec.window`` if given)."""
    ts = tuner.spec.ts
    g0 = float(tuner.loop.num[-1] / tuner.loop.den[-1])
    u_min, u_max = tuner.spec.u_min, tuner.spec.u_max
    probe = plan_step(r0, g0, u_min, u_max, ts,
                      VerifySpec(**{**spec.as_dict(), 'settle': 2.0, 'window': 2.0}))
    y, _ = tuner.predict(_vector(tuner, gains), probe.reference())
    s = probe.settle_samples
    k_app = settling_samples(y[:s], r0, r0 if r0 else probe.step)
    k_step = settling_samples(y[s:s + probe.window_samples], probe.r1, probe.step)
    if k_step is None or (spec.window <= 0 and 3.0 * ts * k_step > MAX_WINDOW):
        how = ('does not settle within 2 s' if k_step is None else
               f'settles in {1e3 * ts * k_step:.0f} ms')
        raise ValueError(f'the step the model predicts for these gains {how}: too slow to '
                         f'verify within {MAX_WINDOW:g} s windows')
    settle = min(MAX_WINDOW, max(spec.settle, 1.5 * ts * (k_app if k_app is not None else s)))
    window = spec.window if spec.window > 0 else min(MAX_WINDOW,
                                                     max(0.3, 5.0 * ts * k_step, 30 * ts))
    return plan_step(r0, g0, u_min, u_max, ts,
                     VerifySpec(**{**spec.as_dict(), 'settle': settle, 'window': window}))


def _operating_plan(tuner, gains: dict, r0: float, spec: VerifySpec) -> StepPlan:
    """The operating step: ``r0``, rest, ``r0``; each window 5 x the predicted settling of
    the step from rest (at least 0.3 s, at most :data:`MAX_WINDOW`; the drive at its current
    limit takes longer than the model says)."""
    ts = tuner.spec.ts
    if not abs(r0) > 0.0:
        raise ValueError('the operating point is rest: no operating step')
    probe = StepPlan(float(r0), 0.0, max(1, int(round(spec.settle / ts))),
                     int(round(2.0 / ts)))
    y, _ = tuner.predict(_vector(tuner, gains), probe.reference())
    s, w = probe.settle_samples, probe.window_samples
    k = settling_samples(y[s + w:], r0, r0)
    window = MAX_WINDOW if k is None else min(MAX_WINDOW, max(0.3, 5.0 * ts * k, 30 * ts))
    return StepPlan(float(r0), 0.0, s, int(round(window / ts)))


def _operating(tuner, gains: dict, r0: float, spec: VerifySpec, io: PlantIO) -> dict:
    """Run and judge the operating step with ``gains`` in force (module docstring)."""
    try:
        plan = _operating_plan(tuner, gains, r0, spec)
    except ValueError as exc:
        return {'passed': True, 'reasons': [], 'skipped': str(exc)}
    rec = io.run(plan, spec.abort_factor * abs(plan.step))
    s, w = plan.settle_samples, plan.window_samples
    out = {'plan': {'r0': plan.r0, 'r1': plan.r1, 'settle_samples': s, 'window_samples': w}}
    if rec.aborted is not None:
        return {**out, 'passed': False, 'reasons': [f'the operating step: {rec.aborted}'],
                'aborted': rec.aborted}
    y = rec.y[:rec.samples]
    u = np.asarray(rec.u[:rec.samples], dtype=float)
    y_pred, u_pred = tuner.predict(_vector(tuner, gains), plan.reference())
    over_pred = 100.0 * max(0.0, float(np.max(y_pred[s + w:] - plan.r0))) / abs(plan.r0)
    allowed = max(spec.max_overshoot, over_pred + 5.0)
    out['predicted_overshoot_percent'] = over_pred
    sigma = noise_sigma(y[s // 2:s])
    if rec.onsets is not None:
        k1, k2 = _onsets(rec, plan, y, u, u_pred, sigma)
    elif rec.samples >= s + 2 * w:
        k1, k2 = s, s + w
    else:
        return {**out, 'passed': False,
                'reasons': [f'the operating step: {rec.samples} samples recorded']}
    stop = judge_operating_step(y[k1:k1 + w], plan.r1, plan.step, sigma, spec)
    start = judge_operating_step(y[k2:k2 + w], plan.r0, -plan.step, sigma, spec, allowed)
    return {**out, 'passed': bool(stop['passed'] and start['passed']),
            'reasons': stop['reasons'] + start['reasons'], 'to_rest': stop, 'from_rest': start,
            'shift_samples': [k1 - s, k2 - (s + w)]}


def _onsets(rec, plan: StepPlan, y, u, u_pred, sigma: float) -> tuple[int, int]:
    """The samples the step and the step back of a run on the graph took effect at:
    ``rec.onsets`` where the controller said them (``rec.onsets_exact``), else
    :func:`onset_sample` of each about them."""
    if rec.onsets_exact:
        return rec.onsets
    s, w = plan.settle_samples, plan.window_samples
    return (onset_sample(u, u_pred, rec.onsets[0], s, w, y, plan.r0, plan.step, sigma),
            onset_sample(u, u_pred, rec.onsets[1], s + w, w, y, plan.r1, -plan.step, sigma))


def _reasons(att: dict) -> list[str]:
    return ((att.get('up', {}).get('reasons') or []) + (att.get('down', {}).get('reasons')
                                                        or [])
            + (att.get('operating', {}).get('reasons') or []))


def _least_squares(candidates, default: int) -> int:
    """The ``k`` of ``(k, a, b)`` (equal sizes) with the least ``sum (a - b)^2``, the first
    of equals; ``default`` when none."""
    best, out = math.inf, default
    for k, a, b in candidates:
        c = float(np.sum((np.asarray(a, dtype=float) - np.asarray(b, dtype=float)) ** 2))
        if c < best - 1e-12:
            best, out = c, k
    return out


def best_shift(y, y_pred, start: int, length: int, max_shift: int) -> int:
    """The delay ``d`` in ``0..max_shift`` samples by which the measured window
    ``y[start:start + length]`` best follows the prediction (``y_pred[start - d:...]``, least
    squares): the reference reaches the controller some samples after it was published (a
    lockstep plant runs on meanwhile; on the rig, the host's latency)."""
    seg = np.asarray(y[start:start + length], dtype=float)

    def shifted():
        for d in range(0, min(max_shift, start) + 1):
            p = np.asarray(y_pred[start - d:start - d + seg.size], dtype=float)
            if p.size < seg.size:
                return
            yield d, seg, p

    return _least_squares(shifted(), 0)


def reference_lag(y, u, y_pred, u_pred, start: int, length: int, ts: float) -> int:
    """Samples by which a reference change published for sample ``start`` took effect late.

    The controller's commands show it at once (their jump or their change of slope), where the
    speed shows it only through the plant, so the lag is measured on the commands, over
    ``0 .. min(length / 4, 0.1 s)`` samples (a lockstep loop runs on while the publisher is
    behind it; on the rig, the host's latency): :func:`best_shift` of ``u`` against
    ``u_pred`` on twice that span. Without a command for every sample there, on the speed
    over ``0 .. min(length / 10, 20 ms)``."""
    u = np.asarray(u, dtype=float)
    span = max(2, min(length // 4, int(round(0.1 / ts))))
    if u.size >= start + 2 * span and len(u_pred) >= start + 2 * span:
        return best_shift(u, u_pred, start, 2 * span, span)
    return best_shift(y, y_pred, start, length, max(2, min(length // 10, int(round(0.02 / ts)))))


def onset_sample(u, u_pred, k_est: int, start: int, length: int, y, r_from: float,
                 step: float, sigma: float) -> int:
    """The sample a reference change took effect at on the graph: from ``k_est`` (the first
    sample received after it was published) one earlier up to half a window later, whichever
    makes the commands after it follow the prediction's after ``start`` best (least squares
    over a quarter of the window, at least 4 samples; the candidates in that order, the first
    of equals), and no later than the sample the speed ``y`` left ``r_from`` (by more than a
    tenth of ``step`` and 4 ``sigma``). The controller may have taken the change for the
    sample it was answering when it came; or later: in one lockstep run the step back took
    effect about a hundred samples after the receive times said, some 50 ms, the reliable
    writer's heartbeat period (most likely a lost datagram the writer repaired; not
    captured)."""
    u = np.asarray(u, dtype=float)
    p = np.asarray(u_pred[start:start + max(4, length // 4)], dtype=float)
    last = k_est + max(2, length // 2)
    # no later than the speed's departure from the level before the step (beyond 10 % of the
    # step and the noise): the step took effect before the plant answered it
    yy = np.asarray(y[k_est:last + 1], dtype=float)
    away = np.flatnonzero(np.abs(yy - r_from) > 0.1 * abs(step) + 4.0 * sigma)
    if away.size:
        last = k_est + int(away[0])
    ks = (k_est, k_est - 1, *range(k_est + 1, last + 1))
    return _least_squares(((k, u[k:k + p.size], p) for k in ks
                           if k >= 0 and u[k:k + p.size].size == p.size), k_est)


def _relearn(tuner, att: dict | None, plan: dict | None) -> dict:
    """The model refitted from a failed attempt's closed-loop record (``{'refit': ...,
    'model': {num, den, delay_s}}``), or why not (``{'refit': 'reason'}``)."""
    from .reidentify import refit

    if att is None or plan is None:
        return {'refit': 'no record to learn from'}
    r, y = att['record']
    s = int(plan['settle_samples'])
    if y.size < s + 20:
        return {'refit': f'too short a record ({y.size} samples, the step at {s})'}
    try:
        fit = refit(tuner, att['gains'], r, y, s)
    except ValueError as exc:
        return {'refit': str(exc)}
    out = {'refit': {k: fit[k] for k in ('num', 'den', 'delay_s', 'fit_percent', 'factors')}}
    if fit['fit_percent'] >= 80.0:
        out['model'] = {'num': fit['num'], 'den': fit['den'], 'delay_s': fit['delay_s']}
    else:
        out['refit']['why'] = 'fit below 80 %: not used'
    return out


def _decimated(a, every: int) -> list:
    return [float(v) for v in np.asarray(a, dtype=float)[::every]]


def verify_gains(tuner, new: dict, prev: dict, io: PlantIO, spec: VerifySpec | None = None,
                 reference: float | None = None, should_stop=None, reidentify=None,
                 rounds: int = 2, _keep_records: bool = False) -> dict:
    """Verify ``new`` gains on the plant (module docstring); ``prev`` holds the controller's
    gains and ``mode`` before the tune."""
    spec = VerifySpec() if spec is None else spec
    learned = []
    if reidentify is not None:
        for _ in range(int(rounds)):
            res = verify_gains(tuner, new, prev, io, spec, reference, should_stop,
                               _keep_records=True)
            done = res['verdict'] == 'verified' or (should_stop is not None and should_stop())
            atts = [a for a in res['attempts'] if 'record' in a]
            att = max(atts, key=lambda a: a['record'][1].size) if atts else None
            step = None if done else _relearn(tuner, att, res.get('plan'))
            for a in res['attempts']:
                a.pop('record', None)
            if done:
                res['relearned'] = learned
                return res
            learned.append({'before': {'gains': new, 'verdict': res['verdict'],
                                       'why': res['reason']}, **step})
            if 'model' not in step:
                res['relearned'] = learned
                return res
            try:
                tuner, new = reidentify(step['model'])
            except ValueError as exc:          # the retune refused: keep what the round left
                learned[-1]['retune'] = f'refused: {exc}'
                res['relearned'] = learned
                return res
            learned[-1]['gains'] = new
    r0 = float(tuner.spec.reference if reference is None or reference < 0 else reference)
    out = {'spec': spec.as_dict(), 'attempts': []}
    if learned:
        out['relearned'] = learned
    try:
        plan = _plan(tuner, new, r0, spec)
    except ValueError as exc:
        # no room for a step, or a reference the drive cannot reach: nothing was run
        ok, why = io.apply({**{k: prev[k] for k in new if k in prev},
                            'mode': prev.get('mode', 'off')})
        return {**out, 'verdict': 'rolled_back', 'gains': {k: prev.get(k) for k in new},
                'reason': f'not verified: {exc}' + ('' if ok else f'; and {why}')}
    out['plan'] = {'r0': plan.r0, 'r1': plan.r1, 'settle_samples': plan.settle_samples,
                   'window_samples': plan.window_samples, 'ts': tuner.spec.ts}
    s, w = plan.settle_samples, plan.window_samples
    u_min, u_max = tuner.spec.u_min, tuner.spec.u_max
    prev_gains = {k: float(prev[k]) for k in new if k in prev}
    tries = [(1.0, dict(new))] + [(a, backed_off(new, prev_gains, a)) for a in spec.backoff]
    every = max(1, (s + 2 * w) // TRACE_POINTS)
    passed = None
    for a, g in tries:
        if should_stop is not None and should_stop():
            break
        ok, why = io.apply({**g, 'mode': tuner.target})
        if not ok:
            out['attempts'].append({'a': a, 'gains': g, 'passed': False,
                                    'aborted': f'gains not set: {why}'})
            break
        rec = io.run(plan, spec.abort_factor * abs(plan.step))
        y_pred, u_pred = tuner.predict(_vector(tuner, g), plan.reference())
        y = rec.y[:rec.samples]
        u = np.asarray(rec.u[:rec.samples], dtype=float)
        sigma = noise_sigma(y[s // 2:s])
        att = {'a': a, 'gains': g, 'aborted': rec.aborted, 'noise_sigma': sigma}
        r_rec = plan.reference()[:y.size]
        if rec.aborted is None and rec.onsets is not None:
            # a run on the graph: each step from the sample it took effect at, as the
            # controller said it, else found on the commands about the receive-time estimate
            k_up, k_dn = _onsets(rec, plan, y, u, u_pred, sigma)
            att['onsets'] = 'controller' if rec.onsets_exact else 'estimated'
            up = judge_step(y[k_up:k_up + w], u[k_up:k_up + w], y_pred[s:s + w], plan.r1,
                            plan.step, u_min, u_max, sigma, spec)
            down = judge_step(y[k_dn:k_dn + w], u[k_dn:k_dn + w], y_pred[s + w:s + 2 * w],
                              plan.r0, -plan.step, u_min, u_max, sigma, spec)
            up['shift_samples'], down['shift_samples'] = k_up - s, k_dn - (s + w)
            att.update(up=up, down=down, passed=bool(up['passed'] and down['passed']))
            # the prediction on the run's own timeline, for the record and its plot
            r_rec = np.full(y.size, plan.r0)
            r_rec[k_up:k_dn] = plan.r1
            y_pred, u_pred = tuner.predict(_vector(tuner, g), r_rec)
        elif rec.aborted is None and rec.samples >= s + 2 * w:
            d_up = reference_lag(y, u, y_pred, u_pred, s, w, tuner.spec.ts)
            d_dn = reference_lag(y, u, y_pred, u_pred, s + w, w, tuner.spec.ts)
            up = judge_step(y[s:s + w], u[s:s + w], y_pred[s - d_up:s + w - d_up], plan.r1,
                            plan.step, u_min, u_max, sigma, spec)
            down = judge_step(y[s + w:], u[s + w:], y_pred[s + w - d_dn:s + 2 * w - d_dn],
                              plan.r0, -plan.step, u_min, u_max, sigma, spec)
            up['shift_samples'], down['shift_samples'] = d_up, d_dn
            att.update(up=up, down=down, passed=bool(up['passed'] and down['passed']))
        else:
            att['passed'] = False
        if att['passed'] and spec.operating_step:
            att['operating'] = _operating(tuner, g, plan.r0, spec, io)
            att['passed'] = bool(att['operating']['passed'])
        att['record'] = (r_rec, y)
        att['trace'] = {'every': every, 'y': _decimated(y, every),
                        'y_pred': _decimated(y_pred[:y.size], every),
                        'r': _decimated(r_rec if rec.onsets is not None
                                        else rec.r[:rec.samples], every),
                        'u': _decimated(u, every), 'u_pred': _decimated(u_pred[:y.size], every)}
        out['attempts'].append(att)
        if att['passed']:
            passed = att
            break
    if not _keep_records:
        for att in out['attempts']:
            att.pop('record', None)
    if passed is None:
        ok, why = io.apply({**prev_gains, 'mode': prev.get('mode', 'off')})
        reasons = []
        for att in out['attempts']:
            r = att.get('aborted') or '; '.join(_reasons(att)) or 'not judged'
            late = ''
            if 'up' in att:
                late = (f' (steps in force {att["up"]["shift_samples"]} and '
                        f'{att["down"]["shift_samples"]} samples late)')
            reasons.append(f'a={att["a"]:g}{late}: {r}')
        return {**out, 'verdict': 'rolled_back', 'gains': prev_gains,
                'reason': 'no gain set passed the step on the plant, the previous gains are '
                          'back: ' + ' | '.join(reasons) + ('' if ok else f'; and {why}')}
    ok, why = io.apply({'mode': prev.get('mode', tuner.target)})
    verdict = 'verified' if passed['a'] == 1.0 else 'backed_off'
    first = out['attempts'][0]
    why_first = first.get('aborted') or '; '.join(_reasons(first))
    reason = ('the step on the plant stayed within the predicted band and settled'
              if verdict == 'verified' else
              f'the tuned gains failed on the plant ({why_first}); backed off to '
              f'{passed["a"]:g} of the change, which passed')
    if not ok:
        reason += f'; the controller mode was not restored: {why}'
    return {**out, 'verdict': verdict, 'gains': passed['gains'], 'reason': reason,
            'noise_sigma': passed.get('noise_sigma', math.nan)}
