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
        + c4 max(0, e_ss - e_ssd) + c7 max(0, t_d - t_dd) + c_tie IAE / |A|

over the five criteria the paper judges its controllers by (rise time, peak overshoot,
settling time, steady-state error, delay time: :data:`CRITERIA`); eq. (4) has the first four,
the delay time ``t_d`` (first time at half the step) is the fifth, with its weight ``c7`` and
target ``t_dd``. Each term is clamped at zero (beating a target earns nothing, missing one
always costs) and the small tie-break ``c_tie IAE / |A|`` (the IAE of the error normalized by
the step amplitude ``A``, in seconds) orders the candidates that meet every target, so the
optimum is unique and finite. ``J1`` itself is reported as ``1 / D`` of eq. (4) (``inf`` where
``D <= 0``) for comparison.

The same objective judges a finished run: :func:`criteria_cost` computes ``J`` term by term
from measured criteria (a recorded test, a held-out scenario), and :func:`dominance` compares
two controllers on the criteria alone (Pareto dominance), so that a verdict and the tune
read the same rules; a criterion whose weight is 0 is not weighed (:func:`weighed`).

The alternatives are the normalized integral criteria ``IAE / |A|`` [s], ``ISE / A^2`` [s]
and ``ITAE / |A|`` [s^2].

Scenarios (:mod:`pmsm_acs_tuner.scenarios`): each scenario's tracking window is scored as
above (its step from ``y0`` to ``r``, its window's length as the horizon), and a scenario with
a disturbance window (a load step after the last reference step) adds, for ``j1``::

    c5 max(0, D_p - D_pd) + c6 max(0, t_rec - t_recd) + c_tie IAE_d / |A|

with the peak deviation ``D_p = 100 max |r - y| / |r|`` [%] and the recovery time ``t_rec``
(back inside the band ``band |r|`` for good) after the load step, ``IAE_d`` the window's IAE
(for the integral criteria: the window's criterion, normalized the same way). A recovery
later than ``(1 - hold)`` of the disturbance window scores worst. The scenario costs combine
by :meth:`pmsm_acs_tuner.scenarios.ScenarioSet.combine_costs`.

Robustness (:attr:`CostSpec.min_gain_margin_db`, :attr:`CostSpec.min_phase_margin_deg`,
:attr:`CostSpec.min_modulus_margin`): the tuner rejects a candidate whose small-signal loop at
the loop's rate and I/O delay has less gain, phase or modulus margin than required (with a
measured frequency response also on the measured loop, with its crossover inside the trusted
band and robust stability against the model's error bound: :mod:`pmsm_acs_tuner.robust`;
on the model :func:`pmsm_acs_tuner.margins.grid_margins`): it scores
``worst (1 + shortfall)``, at least ``worst`` whatever its response, the relative shortfall
steering the search towards the margins while no candidate meets them
(:meth:`pmsm_acs_tuner.tuner.Tuner.margin_shortfall`); defaults 6 dB and 45 degrees (what a
servo loop is commonly required to keep), 0 switches a requirement off.

Whatever the criterion, a candidate whose response never reaches 90 % of the step, is not
finite, or has not settled in the 2 % band with a margin, ``t_s > (1 - hold) T_h`` for the
horizon ``T_h``, scores ``worst``. A closed loop that is unstable under the 0..5 V clamp
shows up as a limit cycle, and the margin keeps a cycle whose last sample happens to fall in
the band from passing as settled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from .metrics import StepMetrics

__all__ = ['COST_KINDS', 'CRITERIA', 'Criterion', 'CostSpec', 'cost', 'j1_paper',
           'window_metrics', 'scenario_cost', 'criteria_cost', 'dominance', 'weighed']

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
    c7 : float >= 0 [1/s]
        Weight of the delay time (the paper's fifth criterion; not in eq. 4).
    t_dd : float >= 0 [s]
        Desired delay time (to half the step).
    c_tie : float >= 0 [1/s]
        Weight of the normalized IAE that breaks ties between candidates meeting every target.
    worst : float > 0
        Cost of an unstable or unsettled candidate.
    hold : float in [0, 1)
        Fraction of the horizon the response must end inside the band to count as settled.
    c5 : float >= 0 [1/%]
        Weight of the peak deviation after a load step (scenarios).
    d_pd : float >= 0 [% of the reference]
        Desired peak deviation after a load step.
    c6 : float >= 0 [1/s]
        Weight of the recovery time after a load step.
    t_recd : float >= 0 [s]
        Desired recovery time.
    min_gain_margin_db : float >= 0 [dB]
        Required gain margin of the small-signal loop (0: none).
    min_phase_margin_deg : float >= 0 [deg]
        Required phase margin (0: none).
    min_modulus_margin : float >= 0
        Required modulus margin ``min |1 + L|`` (0.5: a sensitivity peak of at most 6 dB;
        0: none), on the model and, with a measurement, on the measured loop.
    crossover_room : float >= 1
        With a measurement: the gain crossover must lie below the top of the trusted band
        divided by this (:mod:`pmsm_acs_tuner.robust`).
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
    c7: float = 10.0
    t_dd: float = 0.01
    c_tie: float = 1.0
    worst: float = 1.0e6
    hold: float = 0.1
    c5: float = 0.1
    d_pd: float = 1.0
    c6: float = 10.0
    t_recd: float = 0.03
    min_gain_margin_db: float = 6.0
    min_phase_margin_deg: float = 45.0
    min_modulus_margin: float = 0.5
    crossover_room: float = 1.0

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
        if self.crossover_room < 1:
            raise ValueError(f'cost.crossover_room must be >= 1, got {self.crossover_room!r}')
        if self.kind == 'j1' and (self.c1 + self.c2 + self.c3 + self.c4 + self.c7
                                  + self.c_tie == 0):
            raise ValueError('cost: at least one of c1..c4, c7, c_tie must be > 0')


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
                 + spec.c7 * np.maximum(0.0, m.delay_time - spec.t_dd)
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


def _settle_time(d: np.ndarray, ts: float) -> np.ndarray:
    # d = |e| - band level per sample (B, N): the instant after which d < 0 for good,
    # interpolated (as metrics.step_metrics); 0 if never outside, inf if outside at the end.
    n = d.shape[1]
    outside = d >= 0.0
    any_out = outside.any(axis=1)
    last = n - 1 - np.argmax(outside[:, ::-1], axis=1)
    out = np.zeros(d.shape[0])
    rows = np.nonzero(any_out)[0]
    lk = last[rows]
    ok = lk < n - 1
    out[rows[~ok]] = np.inf
    rr, kk = rows[ok], lk[ok]
    d0 = d[rr, kk]
    d1 = d[rr, kk + 1]
    out[rr] = (kk + d0 / (d0 - d1)) * ts
    return out


def _sequential(a: np.ndarray) -> np.ndarray:
    # Row sums accumulated sample after sample (the closed-loop kernel's order, bit for bit).
    return np.cumsum(a, axis=1)[:, -1] if a.shape[1] else np.zeros(a.shape[0])


def window_metrics(y, scenario, ts: float, band: float = 0.02) -> dict:
    """Metrics of traces ``y (B, N)`` of ``scenario`` (:mod:`pmsm_acs_tuner.scenarios`).

    Returns
    -------
    dict
        ``'step'``: :class:`StepMetrics` of the tracking window (the closed-loop kernel's
        definitions, integrals summed in its order); with a disturbance window also
        ``'peak_deviation_percent'`` [% of |r|], ``'recovery_time'`` [s from the load step],
        ``'disturbance_iae'`` [rad], ``'disturbance_ise'``, ``'disturbance_itae'`` (arrays
        ``(B,)``), and ``'tracking_horizon'``, ``'disturbance_horizon'`` [s] (time of each
        window's last sample from its start).
    """
    from .metrics import step_metrics

    y = np.atleast_2d(np.asarray(y, dtype=float))
    km, kd, n = scenario.window_samples(ts)
    r, y0 = scenario.r_final, scenario.y0
    yt = y[:, km:kd]
    with np.errstate(invalid='ignore'):
        m = step_metrics(yt, r, ts, y0=y0, band=band)
    finite = np.all(np.isfinite(yt), axis=1)
    ae = np.abs(r - np.where(np.isfinite(yt), yt, 0.0))
    tk = np.arange(yt.shape[1]) * ts
    ints = {'iae': _sequential(ae) * ts, 'ise': _sequential(ae * ae) * ts,
            'itae': _sequential(tk * ae) * ts}
    for a in ints.values():
        a[~finite] = np.inf
    m = StepMetrics(**{**m.as_arrays(), **ints})
    out = {'step': m, 'tracking_horizon': (kd - km - 1) * ts}
    if kd < n:
        yd = y[:, kd:]
        fin = np.all(np.isfinite(yd), axis=1)
        ad = np.abs(r - np.where(np.isfinite(yd), yd, 0.0))
        scale = abs(r)
        td = np.arange(yd.shape[1]) * ts
        out['peak_deviation_percent'] = np.where(fin, 100.0 * ad.max(axis=1) / scale, np.inf)
        out['recovery_time'] = np.where(fin, _settle_time(ad - band * scale, ts), np.inf)
        for name, v in (('disturbance_iae', _sequential(ad) * ts),
                        ('disturbance_ise', _sequential(ad * ad) * ts),
                        ('disturbance_itae', _sequential(td * ad) * ts)):
            out[name] = np.where(fin, v, np.inf)
        out['disturbance_horizon'] = (n - kd - 1) * ts
    return out


def scenario_cost(wm: dict, scenario, spec: CostSpec) -> np.ndarray:
    """Cost ``(B,)`` of one scenario from its :func:`window_metrics` (module docstring);
    ``spec.worst`` where the tracking window does not settle or the load step is not
    recovered from in time."""
    amp = scenario.r_final - scenario.y0
    c = cost(wm['step'], amp, spec, wm['tracking_horizon'])
    if 'recovery_time' not in wm:
        return c
    a = abs(amp)
    rec = wm['recovery_time']
    ok = np.isfinite(rec) & (rec <= (1.0 - spec.hold) * wm['disturbance_horizon'])
    with np.errstate(invalid='ignore', over='ignore'):
        if spec.kind == 'j1':
            extra = (spec.c5 * np.maximum(0.0, wm['peak_deviation_percent'] - spec.d_pd)
                     + spec.c6 * np.maximum(0.0, rec - spec.t_recd)
                     + spec.c_tie * wm['disturbance_iae'] / a)
        elif spec.kind == 'iae':
            extra = wm['disturbance_iae'] / a
        elif spec.kind == 'ise':
            extra = wm['disturbance_ise'] / (a * a)
        else:
            extra = wm['disturbance_itae'] / a
        j = c + extra
    ok &= np.isfinite(j) & (c < spec.worst)
    return np.where(ok, np.minimum(j, spec.worst), spec.worst)


@dataclass(frozen=True)
class Criterion:
    """One of the paper's criteria as the J cost weighs it.

    Attributes
    ----------
    key : str
        Its name in a metrics dict (:meth:`pmsm_acs_tuner.metrics.StepMetrics.row`).
    label, unit : str
    weight, target : str
        The :class:`CostSpec` fields of its weight and of its desired value.
    """

    key: str
    label: str
    unit: str
    weight: str
    target: str


CRITERIA: tuple[Criterion, ...] = (
    Criterion('rise_time', 'rise time', 's', 'c1', 't_rd'),
    Criterion('overshoot_percent', 'peak overshoot', '%', 'c2', 'm_pd'),
    Criterion('settling_time', 'settling time', 's', 'c3', 't_sd'),
    Criterion('steady_state_error_percent', 'steady-state error', '% of the step', 'c4',
              'e_ssd'),
    Criterion('delay_time', 'delay time', 's', 'c7', 't_dd'),
)
"""The paper's five criteria (section VI: rise time, peak overshoot, settling time,
steady-state error, delay time), each with its term of the J cost."""


def weighed(spec: CostSpec, key: str) -> bool:
    """Whether the J cost of ``spec`` weighs the criterion ``key`` (a :data:`CRITERIA` key, or
    ``'iae'`` for the tie-break): its weight is > 0 and the cost kind is ``j1``; for an
    integral kind only its own integral is weighed."""
    if spec.kind != 'j1':
        return key == spec.kind
    if key == 'iae':
        return spec.c_tie > 0
    c = next((c for c in CRITERIA if c.key == key), None)
    return c is not None and getattr(spec, c.weight) > 0


def _num(v) -> float:
    return math.inf if v is None else float(v)


def criteria_cost(metrics: dict, amplitude: float, spec: CostSpec) -> dict:
    """The J cost of one response from its measured criteria, term by term.

    ``metrics`` holds the :data:`CRITERIA` keys and ``iae`` [rad] (None or inf: not reached,
    not settled); ``steady_state_error_percent`` may be given as ``steady_state_error``
    [signal unit] instead (divided by ``|amplitude|``). The same arithmetic as :func:`cost`
    for ``kind: j1`` (a test compares them), without the horizon check: a response that did
    not settle scores ``spec.worst``.

    Returns
    -------
    dict
        ``{'cost', 'terms': {key: term}, 'values': {key: value}, 'settled'}``.
    """
    a = abs(float(amplitude))
    if not (math.isfinite(a) and a > 0):
        raise ValueError(f'amplitude must be finite and non-zero, got {amplitude!r}')
    vals = {}
    for c in CRITERIA:
        if c.key == 'steady_state_error_percent' and c.key not in metrics:
            ess = metrics.get('steady_state_error')
            vals[c.key] = math.inf if ess is None else 100.0 * float(ess) / a
        else:
            vals[c.key] = _num(metrics.get(c.key))
    iae = _num(metrics.get('iae'))
    terms = {c.key: getattr(spec, c.weight) * max(0.0, vals[c.key] - getattr(spec, c.target))
             for c in CRITERIA}
    terms['iae'] = spec.c_tie * iae / a
    settled = all(math.isfinite(v) for v in (*vals.values(), iae))
    total = sum(terms.values()) if settled else spec.worst
    vals['iae'] = iae
    return {'cost': float(min(total, spec.worst)), 'terms': terms, 'values': vals,
            'settled': settled}


def dominance(a: dict, b: dict, keys=tuple(c.key for c in CRITERIA), rtol: float = 1e-9,
              atol: float = 1e-9) -> str:
    """Pareto dominance of two responses over the criteria ``keys`` (all minimized; None or
    missing: not reached, worse than any value): ``'a'`` when ``a`` is no worse in every one
    and better in at least one, ``'b'`` likewise, ``'equal'``, or ``'neither'`` (each is
    better in some criterion: a trade-off). Values within ``rtol`` (relative) or ``atol`` (in
    the criterion's unit: s or %) count as equal."""
    better_a = better_b = False
    for k in keys:
        x, y = _num(a.get(k)), _num(b.get(k))
        if x == y or (math.isfinite(x) and math.isfinite(y)
                      and abs(x - y) <= max(atol, rtol * max(abs(x), abs(y)))):
            continue
        if x < y:
            better_a = True
        else:
            better_b = True
    if better_a and not better_b:
        return 'a'
    if better_b and not better_a:
        return 'b'
    return 'equal' if not (better_a or better_b) else 'neither'
