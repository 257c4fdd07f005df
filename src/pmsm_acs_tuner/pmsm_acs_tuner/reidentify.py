"""Indirect closed-loop identification from a verification run: the loop's own data.

During a verification (:mod:`pmsm_acs_tuner.verify`) the controller is known: its law, gains,
limits and period are the tune's. So the plant model can be refitted from the closed-loop
record alone (indirect closed-loop identification): the model's parameters are those for which
the tuner's own closed loop (:class:`pmsm_acs_tuner.closed_loop.ClosedLoop`: the law, the
clamp, the delay) driven by the recorded reference reproduces the recorded speed. No
excitation beyond the verification's small steps is needed.

The refit keeps the model's structure and moves four parameters, ``theta = (log k, log b,
log c, d)``: the numerator's gain ``k`` and the last two denominator coefficients ``b``, ``c``
as factors (for the second-order ``k / (s^2 + b s + c)`` of Table 1 exactly its three
coefficients; the same perturbation as :class:`pmsm_acs_tuner.scenarios.Scenario`), and the
input delay ``d`` [samples]. Output error over the step windows, on deviations from the level
just before the first step (the drive's load and operating point drop out of a linear loop),
by ``scipy.optimize.least_squares`` (trust region, bounds ``|log factor| <= 1.5``,
``0 <= d <= max_delay``).
"""

from __future__ import annotations

import math
from dataclasses import asdict

import numpy as np
from pmsm_identification.drift import perturbed as _perturbed

from .closed_loop import ClosedLoop, LoopSpec

__all__ = ['refit']


def refit(tuner, gains: dict, reference, y, start: int, max_delay: float = 20.0) -> dict:
    """Refit ``tuner``'s model from a closed-loop record (module docstring).

    Parameters
    ----------
    tuner : Tuner
        The tune whose law, limits, period, delay and model ran.
    gains : dict
        The gains that ran.
    reference, y : array (N,) [rad/s]
        The reference and the measured speed of every sample, the loop from rest at the
        first (the approach to the operating point is simulated, not scored).
    start : int
        First scored sample (the first step).
    max_delay : float [samples]

    Returns
    -------
    dict
        ``num``, ``den``, ``delay_s``, ``factors`` (k, b, c), ``fit_percent`` (of the
        deviations), ``cost``, ``evaluations``.
    """
    from scipy.optimize import least_squares

    r = np.asarray(reference, dtype=float)
    y = np.asarray(y, dtype=float)
    n = min(r.size, y.size)
    r, y = r[:n], y[:n]
    if not 1 <= start < n - 10:
        raise ValueError(f'refit: start {start} outside the record of {n} samples')
    ok = np.isfinite(y)
    if not ok[start - 1:].all():
        raise ValueError('refit: non-finite speed samples in the scored part')
    ts = tuner.spec.ts
    g = np.array([[float(gains[k]) for k in tuner.gain_names]])
    dev = y[start:] - y[start - 1]
    d0 = tuner.spec.io_delay / ts
    count = [0]

    def simulate(theta) -> np.ndarray:
        k, b, c = np.exp(theta[:3])
        num, den = _perturbed(tuner.loop.num, tuner.loop.den, k, b, c)
        spec = LoopSpec(**{**asdict(tuner.spec), 'horizon': n * ts,
                           'io_delay': max(0.0, float(theta[3])) * ts, 'load_time': -1.0,
                           'load_torque': 0.0})
        cl = ClosedLoop(num, den, spec, tables=tuner.loop.tables)
        cl.r = r.copy()
        cl.dist = np.zeros(n)
        count[0] += 1
        return cl.simulate(g, record=True).y[0]

    def resid(theta) -> np.ndarray:
        try:
            ys = simulate(theta)
        except ValueError:
            return np.full(dev.size, 1e6)
        e = (ys[start:] - ys[start - 1]) - dev
        return np.where(np.isfinite(e), e, 1e6)

    lo = np.array([-1.5, -1.5, -1.5, 0.0])
    hi = np.array([1.5, 1.5, 1.5, float(max_delay)])
    best = None
    for d_start in sorted({min(max(d0, 0.0), max_delay), min(d0 + 1.0, max_delay)}):
        x0 = np.array([0.0, 0.0, 0.0, d_start])
        res = least_squares(resid, x0, bounds=(lo, hi), method='trf', x_scale=[1, 1, 1, 1],
                            diff_step=1e-3, max_nfev=200)
        if best is None or res.cost < best.cost:
            best = res
    k, b, c = np.exp(best.x[:3])
    num, den = _perturbed(tuner.loop.num, tuner.loop.den, k, b, c)
    e = best.fun
    spread = float(np.linalg.norm(dev - dev.mean()))
    fit = 100.0 * (1.0 - float(np.linalg.norm(e)) / spread) if spread > 0 else -math.inf
    return {'num': [float(v) for v in np.trim_zeros(num, 'f')], 'den': [float(v) for v in den],
            'delay_s': float(best.x[3]) * ts, 'factors': {'k': k, 'b': b, 'c': c},
            'fit_percent': fit, 'cost': float(best.cost), 'evaluations': count[0]}
