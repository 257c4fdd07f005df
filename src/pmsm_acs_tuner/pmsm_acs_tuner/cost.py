"""Costs of a closed-loop step response, to be minimized by the tuner.

J1 of the paper, eq. (4), is a fitness to maximize::

    J1 = 1 / [c1 (t_r - t_rd) + c2 (M_p - M_pd) + c3 (t_s - t_sd) + c4 (e_ss - e_ssd)]

with weights ``c1..c4 > 0`` and desired rise time ``t_rd`` [s], overshoot ``M_pd`` [%],
settling time ``t_sd`` [s] and steady-state error ``e_ssd`` [% of the step]. Over a positive
denominator ``D``, maximizing ``J1`` is minimizing ``D``. The published form breaks when a
metric beats its target: a term goes negative, so a candidate that is much better on one
metric can cancel a bad one on another, ``D`` can reach 0 (``J1`` infinite) or go negative
(``J1`` negative, ranked below every poor candidate). The tuner therefore minimizes::

    J = c1 max(0, t_r - t_rd) + c2 max(0, M_p - M_pd) + c3 max(0, t_s - t_sd)
        + c4 max(0, e_ss - e_ssd) + c_tie IAE / |A|

Each term is clamped at zero (beating a target earns nothing, missing one always costs) and
the small tie-break ``c_tie IAE / |A|`` (the IAE of the error normalized by the step amplitude
``A``, in seconds) orders the candidates that meet every target, so the optimum is unique and
finite. ``J1`` itself is reported as ``1 / D`` (``inf`` where ``D <= 0``) for comparison.

The alternatives are the normalized integral criteria ``IAE / |A|`` [s], ``ISE / A^2`` [s]
and ``ITAE / |A|`` [s^2].

Whatever the criterion, a candidate whose response never reaches 90 % of the step, is not
finite, or has not settled in the 2 % band with a margin, ``t_s > (1 - hold) T_h`` for the
horizon ``T_h``, scores ``worst``. A closed loop that is unstable under the 0..5 V clamp
shows up as a limit cycle, and the margin keeps a cycle whose last sample happens to fall in
the band from passing as settled.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from .metrics import StepMetrics

__all__ = ['COST_KINDS', 'CostSpec', 'cost', 'j1_paper']

COST_KINDS = ('j1', 'iae', 'ise', 'itae')


@dataclass(frozen=True)
class CostSpec:
    """What the tuner minimizes.

    Attributes
    ----------
    kind : {'j1', 'iae', 'ise', 'itae'}
        Criterion.
    c1, c2, c3, c4 : float >= 0
        J1 weights of rise time [1/s], overshoot [1/%], settling time [1/s] and steady-state
        error [1/%].
    t_rd : float >= 0 [s]
        Desired rise time.
    m_pd : float >= 0 [%]
        Desired maximum overshoot.
    t_sd : float >= 0 [s]
        Desired settling time.
    e_ssd : float >= 0 [% of the step]
        Desired steady-state error.
    c_tie : float >= 0 [1/s]
        Weight of the normalized IAE that breaks ties between candidates meeting every target.
    worst : float > 0
        Cost of an unstable or unsettled candidate.
    hold : float in [0, 1)
        Fraction of the horizon the response must end inside the band to count as settled.
    """

    kind: str = 'j1'
    c1: float = 10.0
    c2: float = 0.1
    c3: float = 10.0
    c4: float = 1.0
    t_rd: float = 0.01
    m_pd: float = 1.0
    t_sd: float = 0.03
    e_ssd: float = 0.1
    c_tie: float = 1.0
    worst: float = 1.0e6
    hold: float = 0.1

    def __post_init__(self) -> None:
        if self.kind not in COST_KINDS:
            raise ValueError(f'cost kind must be one of {COST_KINDS}, got {self.kind!r}')
        for f in fields(self):
            if f.name == 'kind':
                continue
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise ValueError(f'cost.{f.name} must be a finite number, got {v!r}')
            if v < 0:
                raise ValueError(f'cost.{f.name} must be >= 0, got {v!r}')
        if self.hold >= 1:
            raise ValueError(f'cost.hold must be < 1, got {self.hold!r}')
        if self.worst <= 0:
            raise ValueError(f'cost.worst must be > 0, got {self.worst!r}')
        if self.kind == 'j1' and self.c1 + self.c2 + self.c3 + self.c4 + self.c_tie == 0:
            raise ValueError('cost: at least one of c1..c4, c_tie must be > 0')


def _valid(m: StepMetrics, spec: CostSpec, horizon: float | None) -> np.ndarray:
    ok = m.settled.copy()
    for a in m.as_arrays().values():
        ok &= np.isfinite(a)
    if horizon is not None:
        ok &= m.settling_time <= (1.0 - spec.hold) * horizon
    return ok


def cost(m: StepMetrics, amplitude: float, spec: CostSpec,
         horizon: float | None = None) -> np.ndarray:
    """Cost of each candidate, shape ``(B,)``; ``spec.worst`` where unstable or unsettled.

    Parameters
    ----------
    m : StepMetrics
        Metrics of the batch.
    amplitude : float != 0
        Step amplitude ``A`` [signal unit] that normalizes the integral criteria.
    spec : CostSpec
    horizon : float > 0 [s], optional
        Simulated time; with it, settling later than ``(1 - hold) horizon`` scores worst.
    """
    a = abs(float(amplitude))
    if not (np.isfinite(a) and a > 0):
        raise ValueError(f'amplitude must be finite and non-zero, got {amplitude!r}')
    ok = _valid(m, spec, horizon)
    with np.errstate(invalid='ignore', over='ignore'):
        if spec.kind == 'j1':
            j = (spec.c1 * np.maximum(0.0, m.rise_time - spec.t_rd)
                 + spec.c2 * np.maximum(0.0, m.overshoot_percent - spec.m_pd)
                 + spec.c3 * np.maximum(0.0, m.settling_time - spec.t_sd)
                 + spec.c4 * np.maximum(0.0, m.steady_state_error_percent - spec.e_ssd)
                 + spec.c_tie * m.iae / a)
        elif spec.kind == 'iae':
            j = m.iae / a
        elif spec.kind == 'ise':
            j = m.ise / (a * a)
        else:
            j = m.itae / a
    ok &= np.isfinite(j)
    return np.where(ok, np.minimum(j, spec.worst), spec.worst)


def j1_paper(m: StepMetrics, spec: CostSpec, horizon: float | None = None) -> np.ndarray:
    """The published J1 of eq. (4), ``1 / D``; ``inf`` where ``D <= 0``, 0 where unsettled."""
    d = (spec.c1 * (m.rise_time - spec.t_rd) + spec.c2 * (m.overshoot_percent - spec.m_pd)
         + spec.c3 * (m.settling_time - spec.t_sd)
         + spec.c4 * (m.steady_state_error_percent - spec.e_ssd))
    ok = _valid(m, spec, horizon)
    with np.errstate(divide='ignore', invalid='ignore'):
        out = np.where(d > 0, 1.0 / np.where(d > 0, d, 1.0), np.inf)
    return np.where(ok, out, 0.0)
