"""Verification of tuned gains on a plant that is not their model: the judge of a step
window, back-off and roll-back (pmsm_acs_tuner.verify, pmsm_acs_tuner.commission), against
plants simulated by the tuner's own closed loop on another model."""

import numpy as np
import pytest
from pmsm_acs_tuner.commission import best_shift, verify_gains
from pmsm_acs_tuner.tuner import Tuner
from pmsm_acs_tuner.verify import (
    StepRecord,
    VerifySpec,
    backed_off,
    judge_step,
    noise_sigma,
    plan_step,
)
from pmsm_common.drive import DRIVE

SPV = DRIVE.speed_per_volt
NUM = [21440.0 * SPV]
DEN = [1.0, 92.0, 22044.0]
GOOD = {'kp': 0.0379, 'ki': 5.0, 'kd': 4.2e-4}     # tuned on NUM/DEN: 45 deg there
PREV = {'kp': 0.006, 'ki': 1.0, 'kd': 1.8e-4, 'mode': 'off'}   # slow, 90 deg


class FakePlant:
    """A plant simulated by the closed loop of a tuner on the *true* model (the law, limits
    and period of the tune), with speed noise and the reference reaching the controller
    ``late`` samples after it was published."""

    def __init__(self, true_tuner, noise=0.05, late=0, seed=0):
        self.true = true_tuner
        self.noise = noise
        self.late = late
        self.rng = np.random.default_rng(seed)
        self.values = {}
        self.applied = []

    def apply(self, values):
        self.values.update(values)
        self.applied.append(dict(values))
        return True, ''

    def run(self, plan, abort_limit):
        g = np.array([self.values[n] for n in self.true.gain_names])
        r = plan.reference()
        r_late = np.concatenate([np.full(self.late, r[0]), r[:r.size - self.late]])
        y, u = self.true.predict(g, r_late)
        y = y + self.noise * self.rng.standard_normal(y.size)
        rec = StepRecord(r.size)
        for k in range(r.size):
            rec.y[k], rec.r[k], rec.t[k] = y[k], r[k], k * self.true.spec.ts
            rec.u.append(float(u[k]))
            rec.samples = k + 1
            if k >= plan.settle_samples and abs(y[k] - r[k]) > abort_limit:
                rec.aborted = f'diverging at {k}'
                break
        return rec


def _tuner(num=NUM, den=DEN, **kw):
    return Tuner(num, den, **kw)


def test_plan_steps_up_or_down_inside_the_range():
    spec = VerifySpec()
    g = NUM[0] / DEN[-1]
    p = plan_step(62.8, g, 0.0, 5.0, 1e-3, spec)
    assert p.r1 == pytest.approx(62.8 + 0.1 * 5 * g)
    top = plan_step(0.97 * 5 * g, g, 0.0, 5.0, 1e-3, spec)
    assert top.r1 < top.r0
    with pytest.raises(ValueError, match='outside what the drive reaches'):
        plan_step(6 * g, g, 0.0, 5.0, 1e-3, spec)
    r = p.reference()
    assert r.size == p.settle_samples + 2 * p.window_samples and r[p.settle_samples] == p.r1


def test_judge_a_good_an_oscillating_a_wrong_and_a_saturated_window():
    spec = VerifySpec()
    n = 400
    t = np.arange(n) * 1e-3
    step, r = 15.0, 77.8
    pred = r - step * np.exp(-t / 0.02)
    u = np.full(n, 2.6)
    rng = np.random.default_rng(1)
    good = judge_step(pred + 0.05 * rng.standard_normal(n), u, pred, r, step, 0, 5, 0.05, spec)
    assert good['passed'], good['reasons']
    osc = pred + 6.0 * np.sin(2 * np.pi * 60 * t)
    bad = judge_step(osc, u, pred, r, step, 0, 5, 0.05, spec)
    assert not bad['passed']
    assert any('oscillation' in x or 'limit cycle' in x for x in bad['reasons'])
    slow = r - step * np.exp(-t / 0.2)
    wrong = judge_step(slow, u, pred, r, step, 0, 5, 0.05, spec)
    assert any('outside the band' in x for x in wrong['reasons'])
    assert any('not settled' in x for x in wrong['reasons'])
    sat = judge_step(pred, np.where(t < 0.1, 5.0, 2.6), pred, r, step, 0, 5, 0.05, spec)
    assert any('saturating' in x for x in sat['reasons'])
    # one sample of shift is not a failure
    shifted = judge_step(np.concatenate([[pred[0]], pred[:-1]]), u, pred, r, step, 0, 5,
                         0.0, VerifySpec(band=0.01))
    assert shifted['passed'], shifted['reasons']


def test_noise_estimate_and_backoff_and_shift():
    rng = np.random.default_rng(2)
    y = 60.0 + np.linspace(0, 1, 500) + 0.3 * rng.standard_normal(500)
    assert noise_sigma(y) == pytest.approx(0.3, rel=0.1)
    assert backed_off({'kp': 1.0, 'ki': 3.0}, {'kp': 0.0, 'ki': 1.0}, 0.25) == \
        {'kp': 0.25, 'ki': 1.5}
    yp = np.concatenate([np.zeros(50), np.linspace(0, 1, 100), np.ones(50)])
    y = np.concatenate([np.zeros(7), yp[:-7]])
    assert best_shift(y, yp, 40, 120, 20) == 7


def test_the_reference_lag_is_read_from_the_commands():
    # a reference step that reached the controller 40 samples late (a lockstep loop ran on
    # while the step's publisher was behind): the commands show it at once
    from pmsm_acs_tuner.commission import reference_lag

    n, s = 1200, 300
    up = np.concatenate([np.full(s, 2.0), 2.0 + 0.5 * (1.0 - np.exp(-np.arange(n - s) / 30.0))])
    yp = 30.0 * up
    u = np.concatenate([np.full(40, 2.0), up[:-40]])
    y = 30.0 * u
    assert reference_lag(y, u, yp, up, s, 585, 1e-3) == 40
    # no commands recorded: the speed, over at most 20 ms
    assert reference_lag(y, [], yp, up, s, 585, 1e-3) == 20


def test_gains_that_hold_on_the_plant_are_verified():
    tu = _tuner()
    plant = FakePlant(_tuner(), late=3)
    ver = verify_gains(tu, GOOD, PREV, plant)
    assert ver['verdict'] == 'verified', ver['reason']
    assert ver['gains'] == GOOD and plant.values['mode'] == 'off'     # the mode restored
    up = ver['attempts'][0]['up']
    assert up['shift_samples'] == 3 and up['max_error_to_prediction'] < up['allowed_error']
    assert len(ver['attempts'][0]['trace']['y']) > 100


def test_a_plant_with_a_lag_the_model_lacks_is_caught_and_backed_off_or_rolled_back():
    tu = _tuner()
    # the true drive: the same dynamics with 4 ms of delay the model lacks; the tuned gains
    # diverge there, a quarter of the change towards them from the previous ones holds
    lagging = FakePlant(Tuner(NUM, DEN, loop=_late_loop(0.004)))
    ver = verify_gains(tu, GOOD, PREV, lagging)
    assert ver['verdict'] == 'backed_off', ver['reason']
    assert not ver['attempts'][0]['passed'] and ver['attempts'][-1]['passed']
    assert ver['gains'] == backed_off(GOOD, PREV, 0.25)
    assert lagging.values['kp'] == ver['gains']['kp'] and lagging.values['mode'] == 'off'
    assert 'backed off to 0.25' in ver['reason'] and 'diverging' in ver['reason']
    # a drive so slow that nothing but the previous gains is safe: rolled back, said why
    far = FakePlant(Tuner(NUM, DEN, loop=_late_loop(0.03)))
    ver = verify_gains(tu, GOOD, PREV, far, VerifySpec(backoff=(0.5,)))
    assert ver['verdict'] == 'rolled_back'
    assert {k: far.values[k] for k in (*GOOD, 'mode')} == PREV
    assert 'previous gains are back' in ver['reason']
    assert 'a=1' in ver['reason'] and 'a=0.5' in ver['reason']


def _late_loop(delay):
    from pmsm_acs_tuner.closed_loop import LoopSpec

    return LoopSpec(io_delay=delay)


def test_the_loop_learns_the_plant_from_a_failed_step_and_retunes():
    """A plant 20 % stronger, with less damping and 4 ms of delay the model lacks: the first
    step fails; the refit from that closed-loop record finds the gain and the delay, the
    retune on it passes on the plant."""
    from pmsm_acs_tuner.acs import AcsParams

    true = Tuner([NUM[0] * 1.2], [1.0, 80.0, 20000.0], loop=_late_loop(0.004))
    plant = FakePlant(true, noise=0.05)
    tu = _tuner()
    seen = []

    def retune(model):
        seen.append(model)
        from pmsm_acs_tuner.closed_loop import LoopSpec

        t2 = Tuner(model['num'], model['den'], loop=LoopSpec(io_delay=model['delay_s']),
                   acs=AcsParams(ants=12, iterations=12, seed=0))
        return t2, t2.tune(pareto=False).gains

    ver = verify_gains(tu, GOOD, PREV, plant, reidentify=retune, rounds=1)
    assert seen, ver['reason']
    fit = ver['relearned'][0]['refit']
    assert fit['delay_s'] == pytest.approx(0.004, abs=0.0005)
    assert fit['factors']['k'] == pytest.approx(1.2, rel=0.05)
    assert ver['verdict'] in ('verified', 'backed_off'), ver['reason']
    assert ver['gains'] == ver['relearned'][0]['gains'] or ver['verdict'] == 'backed_off'
    assert all('record' not in a for a in ver['attempts'])


class GraphPlant(FakePlant):
    """As the step runner on the graph records a run: each step counted from the sample
    received after it was published (``onsets``), the step held a window and a half from
    there; the controller takes the step back ``repaired`` samples after that (its datagram
    lost and repaired at the writer's next heartbeat)."""

    def __init__(self, true_tuner, repaired=0, **kw):
        super().__init__(true_tuner, **kw)
        self.repaired = repaired

    def run(self, plan, abort_limit):
        g = np.array([self.values[n] for n in self.true.gain_names])
        s, w = plan.settle_samples, plan.window_samples
        k_up, k_dn = s + 7, s + 7 + w + w // 2
        n = k_dn + w + w // 2
        r = np.full(n, plan.r0)
        r[k_up:k_dn + self.repaired] = plan.r1
        y, u = self.true.predict(g, r)
        y = y + self.noise * self.rng.standard_normal(y.size)
        rec = StepRecord(n)
        rec.y[:], rec.t[:] = y, np.arange(n) * self.true.spec.ts
        rec.r[:] = np.where((np.arange(n) >= k_up) & (np.arange(n) < k_dn), plan.r1, plan.r0)
        rec.u = [float(v) for v in u]
        rec.samples = n
        rec.onsets = (k_up, k_dn)
        return rec


def test_a_step_the_controller_took_late_is_judged_where_it_took_effect():
    """On the graph the step back reached the controller 80 samples after the samples say
    (a lost datagram repaired): found on the commands, the gains that hold are verified, and
    the answer says how late each step took effect."""
    tuner = _tuner(scenarios=None)
    ver = verify_gains(tuner, GOOD, PREV, GraphPlant(_tuner(scenarios=None), repaired=80),
                       VerifySpec(operating_step=False))
    assert ver['verdict'] == 'verified', ver['reason']
    att = ver['attempts'][0]
    half = ver['plan']['window_samples'] // 2       # the up step held a window and a half
    assert att['up']['shift_samples'] == 7
    assert att['down']['shift_samples'] == 7 + half + 80
