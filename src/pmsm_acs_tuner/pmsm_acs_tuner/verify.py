"""Verification of tuned gains on the plant: a small closed-loop step, judged against the
response the model predicts.

A tune is only as good as its model. Before new gains stay, the tuner (its node, after a
tune) runs them on the plant: it holds the reference ``r0`` for ``settle`` seconds, steps it
by ``step_fraction`` of the speed range (``g (u_max - u_min)``, ``g`` the model's static gain;
up, or down when up would leave the range), holds ``r1`` for the step window, steps back to
``r0`` and holds again. Each window (the step up, the step back) is judged
(:func:`judge_step`) on the measured speed ``y``, the commands ``u`` and the response the
model predicts for the same gains and reference (``y_pred``, the tuner's closed loop:
:meth:`pmsm_acs_tuner.tuner.Tuner.predict`):

* **divergence**: ``|y - r|`` beyond ``abort_factor |step|`` (the node stops the step at
  once when it sees it);
* **saturation**: more than ``max_saturated`` of the commands at the command limits (a small
  step must not need the whole range);
* **outside the predicted band**: ``max |y - y_pred| > band |step| + 4 sigma`` (``sigma``:
  the speed noise, from the settle phase; each measured sample against the nearest of the
  predicted samples one before, at and one after it: the reference may reach the controller
  a sample later than planned);
* **not settled**: the mean error over the last fifth of the window beyond ``2 % |step| +
  3 sigma``;
* **sustained oscillation**: the error's envelope over the last third of the window not
  below ``decay`` times that of the first third (once beyond the noise), or a limit cycle:
  ``cycles`` or more sign changes of the error beyond ``+-3 sigma`` in the last 40 %.

A small step keeps a drive off its current limit, and there a linear model can be right
while the step the drive is used for is not: a drive in speed mode accelerating at its torque
limit, which the outer controller does not see, winds its integrator up. With
``operating_step`` the gains that passed the small step also make the **operating step**: from
``r0`` to rest and back to ``r0`` (the paper's Test 1 step from rest), each window judged by
:func:`judge_operating_step` on what the drive did, not against the linear prediction:
settled (as above), no sustained oscillation or limit cycle, and the step from rest
overshooting by at most ``max_overshoot`` % of the step, or by 5 points more than the model
predicts for it where that is more (gains the model itself has overshoot are the tune's
choice, not a drive the model misses).

When a window fails, the node backs the gains off towards the previous ones,
``g = g_prev + a (g_new - g_prev)`` for each ``a`` of ``backoff`` (default 0.5, 0.25), and
verifies again; when none passes it rolls back to the previous gains. The verdict is
``verified``, ``backed_off`` or ``rolled_back``, with the reasons and the figures. No rclpy.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ['VerifySpec', 'StepPlan', 'StepRecord', 'plan_step', 'judge_step',
           'judge_operating_step', 'noise_sigma', 'backed_off', 'VERDICTS']

VERDICTS = ('verified', 'backed_off', 'rolled_back')


@dataclass(frozen=True)
class VerifySpec:
    """How the gains are verified (module docstring).

    Attributes
    ----------
    step_fraction : float in (0, 0.5] [-]
        Step size as a fraction of the speed range.
    settle : float > 0 [s]
        Hold of ``r0`` before the step (and the noise estimate).
    window : float >= 0 [s]
        Each step window; 0: ``max(0.3 s, 5 x`` the predicted settling time, 30 samples).
    band : float > 0 [-]
        Allowed ``max |y - y_pred|`` as a fraction of the step (plus 4 sigma).
    max_saturated : float in [0, 1] [-]
        Largest share of commands at a limit.
    decay : float in (0, 1] [-]
        The error envelope of the last third must be below this times the first third's.
    cycles : int >= 2
        Sign changes beyond the noise in the last 40 % that make a limit cycle.
    abort_factor : float > 1 [-]
        ``|y - r| > abort_factor |step|``: diverging, stop at once.
    backoff : tuple of float in (0, 1)
        The fractions of the change towards the new gains tried after a failure, in order.
    operating_step : bool
        Also the step from ``r0`` to rest and back (module docstring).
    max_overshoot : float > 0 [%]
        Largest overshoot of the operating step, of the step.
    """

    step_fraction: float = 0.1
    settle: float = 0.3
    window: float = 0.0
    band: float = 0.25
    max_saturated: float = 0.05
    decay: float = 0.5
    cycles: int = 6
    abort_factor: float = 3.0
    backoff: tuple[float, ...] = (0.5, 0.25)
    operating_step: bool = True
    max_overshoot: float = 15.0

    def __post_init__(self) -> None:
        checks = (('step_fraction', 0.0 < self.step_fraction <= 0.5),
                  ('settle', self.settle > 0.0), ('window', self.window >= 0.0),
                  ('band', self.band > 0.0), ('max_saturated', 0.0 <= self.max_saturated <= 1.0),
                  ('decay', 0.0 < self.decay <= 1.0), ('cycles', self.cycles >= 2),
                  ('abort_factor', self.abort_factor > 1.0),
                  ('max_overshoot', self.max_overshoot > 0.0))
        for name, ok in checks:
            v = getattr(self, name)
            if isinstance(v, bool) or not math.isfinite(float(v)) or not ok:
                raise ValueError(f'verify.{name}: out of range, got {v!r}')
        if not isinstance(self.operating_step, bool):
            raise ValueError(f'verify.operating_step: true or false, got '
                             f'{self.operating_step!r}')
        b = tuple(float(x) for x in self.backoff)
        if not all(0.0 < x < 1.0 for x in b):
            raise ValueError(f'verify.backoff: each in (0, 1), got {self.backoff!r}')
        object.__setattr__(self, 'backoff', b)

    def as_dict(self) -> dict:
        d = asdict(self)
        d['backoff'] = list(self.backoff)
        return d


@dataclass(frozen=True)
class StepPlan:
    """The references of a verification: ``r0``, then ``r1`` [rad/s], then ``r0``; the hold
    of each in samples."""

    r0: float
    r1: float
    settle_samples: int
    window_samples: int

    @property
    def step(self) -> float:
        return self.r1 - self.r0

    def reference(self) -> np.ndarray:
        """The reference of every sample of the verification."""
        return np.concatenate([np.full(self.settle_samples, self.r0),
                               np.full(self.window_samples, self.r1),
                               np.full(self.window_samples, self.r0)])


class StepRecord:
    """What a run recorded: per sample the speed ``y`` [rad/s], its stamp ``t`` [s], the
    reference in force ``r`` [rad/s], the torque ``effort`` [N m] (NaN: none); the commands
    ``u`` [V] in the order they came; ``aborted`` (None or the reason); ``onsets``: the
    samples from which the step and the step back were in force, where the run found them
    (a run on the graph: the first sample received after each reference was published; its
    steps then take effect where the loop was, not at the plan's samples), None where the
    plan's samples hold (an offline run); ``onsets_exact``: True where the controller said
    them (its ``reference_t``), False where they are estimates to search about."""

    def __init__(self, n: int) -> None:
        self.y = np.full(n, np.nan)
        self.t = np.full(n, np.nan)
        self.r = np.full(n, np.nan)
        self.effort = np.full(n, np.nan)
        self.u: list[float] = []
        self.samples = 0
        self.aborted: str | None = None
        self.onsets: tuple[int, int] | None = None
        self.onsets_exact = False

    def grow(self) -> None:
        """Twice the room (a run whose steps take effect later than its room allows)."""
        n = self.y.size
        for name in ('y', 't', 'r', 'effort'):
            a = getattr(self, name)
            setattr(self, name, np.concatenate([a, np.full(n, np.nan)]))

    def as_dict(self, every: int = 1) -> dict:
        k = slice(None, self.samples, max(1, every))
        t0 = self.t[0] if self.samples else 0.0
        return {'t': [round(float(v - t0), 6) for v in self.t[k]],
                'y': [float(v) for v in self.y[k]], 'r': [float(v) for v in self.r[k]],
                'u': [float(v) for v in self.u[:self.samples:max(1, every)]],
                'samples': self.samples, 'aborted': self.aborted}


def plan_step(r0: float, static_gain: float, u_min: float, u_max: float, ts: float,
              spec: VerifySpec, predicted_settling: float | None = None) -> StepPlan:
    """The step of a verification about ``r0`` [rad/s]: ``step_fraction`` of the speed range
    ``g (u_max - u_min)`` up, or down when ``r0`` plus it would leave the range (reachable
    speeds ``g u_min .. g u_max``, a reference just inside).

    Raises
    ------
    ValueError
        ``r0`` outside the reachable range, or a range too small for a step.
    """
    if not (math.isfinite(static_gain) and static_gain > 0):
        raise ValueError(f'verification needs a positive static gain, got {static_gain!r}')
    lo, hi = static_gain * u_min, static_gain * u_max
    if not lo - 1e-9 <= r0 <= hi + 1e-9:
        raise ValueError(f'verification: the reference {r0:.4g} rad/s is outside what the '
                         f'drive reaches ({lo:.4g}..{hi:.4g} rad/s)')
    d = spec.step_fraction * (hi - lo)
    r1 = r0 + d if r0 + d <= hi - 0.05 * (hi - lo) else r0 - d
    if not lo <= r1 <= hi:
        raise ValueError('verification: no room for a step of '
                         f'{d:.4g} rad/s about {r0:.4g} rad/s')
    window = spec.window
    if window <= 0.0:
        window = max(0.3, 5.0 * (predicted_settling or 0.0), 30 * ts)
    return StepPlan(float(r0), float(r1), max(10, int(round(spec.settle / ts))),
                    max(10, int(round(window / ts))))


def noise_sigma(y) -> float:
    """Speed noise [rad/s] of a settled record: the standard deviation of its first
    differences over sqrt(2) (insensitive to a slow drift)."""
    y = np.asarray(y, dtype=float)
    y = y[np.isfinite(y)]
    if y.size < 3:
        return 0.0
    return float(np.std(np.diff(y)) / math.sqrt(2.0))


def _sign_changes(e: np.ndarray, level: float) -> int:
    """Sign changes of ``e`` counted with the hysteresis ``+-level``."""
    state = 0
    n = 0
    for v in e:
        s = 1 if v > level else (-1 if v < -level else 0)
        if s and s != state:
            if state:
                n += 1
            state = s
    return n


def _overshoot_percent(e: np.ndarray, step: float) -> float:
    """How far the error ``e = y - r`` goes past the reference in the step's direction, % of
    the step (0 for no step)."""
    a = abs(float(step))
    sgn = 1.0 if step >= 0 else -1.0
    return 100.0 * max(0.0, float(np.max(sgn * e))) / a if a > 0 else 0.0


def _settles(e: np.ndarray, a: float, sigma: float, spec: VerifySpec, reasons: list,
             what: str) -> tuple[float, float, int]:
    """The checks of a window's error ``e`` for a step of size ``a`` (module docstring:
    settling, sustained oscillation, limit cycle), their reasons appended to ``reasons``
    (``what`` after each name); ``(final error, envelope ratio, sign changes)``."""
    n = e.size
    final = float(np.mean(e[-max(3, n // 5):]))
    if abs(final) > 0.02 * a + 3.0 * sigma:
        reasons.append(f'not settled{what}: mean error {final:.3g} rad/s over the last fifth '
                       f'of the window (allowed {0.02 * a + 3.0 * sigma:.3g})')
    third = max(3, n // 3)
    first_env = float(np.max(np.abs(e[:third] - final)))
    last_env = float(np.max(np.abs(e[-third:] - final)))
    ratio = last_env / first_env if first_env > 0 else 0.0
    if last_env > 4.0 * sigma + 0.02 * a and ratio > spec.decay:
        reasons.append(f'sustained oscillation{what}: the error envelope of the last third is '
                       f'{ratio:.2f} of the first third (at most {spec.decay:g})')
    changes = _sign_changes(e[-max(5, (2 * n) // 5):] - final, max(3.0 * sigma, 0.01 * a))
    if changes >= spec.cycles:
        reasons.append(f'limit cycle{what}: {changes} sign changes of the error beyond the '
                       f'noise in the last 40 % of the window')
    return final, ratio, changes


def judge_step(y, u, y_pred, r, step: float, u_min: float, u_max: float, sigma: float,
               spec: VerifySpec) -> dict:
    """Figures and verdict of one step window (module docstring): arrays from the step's
    first sample to the window's end, ``r`` the reference after the step, ``step`` its size.

    Returns ``{'passed', 'reasons' (list of one-line texts), 'max_error_to_prediction',
    'final_error', 'envelope_ratio', 'sign_changes', 'saturated_share', 'overshoot_percent'}``
    (errors in rad/s, shares in [0, 1]).
    """
    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    yp = np.asarray(y_pred, dtype=float)
    n = min(y.size, yp.size)
    a = abs(float(step))
    reasons = []
    if n < 10 or not np.all(np.isfinite(y[:n])):
        return {'passed': False, 'reasons': ['too few or non-finite speed samples'],
                'samples': int(n)}
    y, yp = y[:n], yp[:n]
    e = y - r
    # the measured step may take effect one sample earlier or later than predicted (when the
    # reference reaches the controller): the nearest of the three predicted samples counts
    pad = np.concatenate([[yp[0]], yp, [yp[-1]]])
    near = np.min(np.abs(y[None, :] - np.stack([pad[:-2], pad[1:-1], pad[2:]])), axis=0)
    dev = float(np.max(near))
    tol = spec.band * a + 4.0 * sigma
    if np.max(np.abs(e)) > spec.abort_factor * a + 4.0 * sigma:
        reasons.append(f'diverging: |speed - reference| reached {np.max(np.abs(e)):.3g} rad/s, '
                       f'beyond {spec.abort_factor:g} x the step ({a:.3g} rad/s)')
    if dev > tol:
        k = int(np.argmax(near))
        reasons.append(f'outside the band around the predicted response: {dev:.3g} rad/s off '
                       f'at {k} samples after the step (allowed {tol:.3g} = {spec.band:g} x '
                       f'the step + 4 sigma)')
    final, ratio, changes = _settles(e, a, sigma, spec, reasons, '')
    uu = u[np.isfinite(u)]
    span = max(u_max - u_min, 1e-12)
    sat = float(np.mean((uu <= u_min + 1e-3 * span) | (uu >= u_max - 1e-3 * span))) \
        if uu.size else 0.0
    if sat > spec.max_saturated:
        reasons.append(f'saturating: {100 * sat:.1f} % of the commands at a limit '
                       f'(at most {100 * spec.max_saturated:g} %)')
    over = _overshoot_percent(e, step)
    return {'passed': not reasons, 'reasons': reasons, 'max_error_to_prediction': dev,
            'allowed_error': tol, 'final_error': final, 'envelope_ratio': ratio,
            'sign_changes': int(changes), 'saturated_share': sat,
            'overshoot_percent': over, 'samples': int(n)}


def judge_operating_step(y, r, step: float, sigma: float, spec: VerifySpec,
                         allowed_overshoot: float | None = None) -> dict:
    """Figures and verdict of one window of the operating step (module docstring): what the
    drive did, not against the linear prediction (its current limit may bind). ``y`` from the
    step's first sample to the window's end, ``r`` the reference after it, ``step`` its size;
    ``allowed_overshoot`` [%] (None: the overshoot is not judged, as in the stop to rest,
    which a one-sided command range leaves to the drive).

    Returns ``{'passed', 'reasons', 'overshoot_percent', 'final_error', 'envelope_ratio',
    'sign_changes', 'samples'}``.
    """
    y = np.asarray(y, dtype=float)
    n = y.size
    a = abs(float(step))
    if n < 10 or not np.all(np.isfinite(y)):
        return {'passed': False, 'reasons': ['too few or non-finite speed samples'],
                'samples': int(n)}
    e = y - r
    reasons = []
    over = _overshoot_percent(e, step)
    if allowed_overshoot is not None and over > allowed_overshoot:
        reasons.append(f'overshooting the operating step: {over:.1f} % of the '
                       f'{a:.3g} rad/s step (at most {allowed_overshoot:.3g} %)')
    final, ratio, changes = _settles(e, a, sigma, spec, reasons, ' (the operating step)')
    return {'passed': not reasons, 'reasons': reasons, 'overshoot_percent': over,
            'final_error': final, 'envelope_ratio': ratio, 'sign_changes': int(changes),
            'samples': int(n)}


def backed_off(new: dict, prev: dict, a: float) -> dict:
    """``prev + a (new - prev)`` gain by gain (a gain missing from ``prev`` keeps its new
    value)."""
    return {k: (float(prev[k]) + a * (float(v) - float(prev[k])) if k in prev else float(v))
            for k, v in new.items()}
