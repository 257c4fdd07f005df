"""The tuner: ACS over the digit graph, scored on the batched closed loop of the real law.

Putting the pieces together::

    path (digits)  --Encoding.decode-->  gains (B, G)
    gains          --ClosedLoop.simulate-->  StepMetrics (the law on the identified model)
    StepMetrics    --cost.cost-->  J (B,)          minimized by acs.acs_minimize

Targets: ``pid`` tunes (Kp, Ki, Kd) of the plain PID; ``fstpid`` tunes (Kp, Ki, Kd, Ke,
K_delta_e) of FSTOPID (the fuzzy-tuned law of eq. 7) on a 25-line graph.

Gains are in the topic units of the loop: ``kp`` [V s/rad], ``ki`` [V/rad], ``kd``
[V s^2/rad], ``ke`` [s/rad], ``kde`` [s^2/rad]. The default encoding (``DEFAULT_POINTS``)
puts the decimal point so that the ranges cover the gains that suit the paper's Table 1 plant
in these units at 1 kHz without delay (see doc/tuner.md): ``kp = 0.ddddd``, ``ki = d.dddd``,
``kd = 0.000ddddd``.

Search bounds from the sampled plant (:func:`search_bounds`): with the default encoding the
range of Kp, Ki, Kd is shrunk (never widened) to the ultimate gains of the plant sampled at the
loop's period with its I/O delay (:mod:`pmsm_acs_tuner.margins`), rounded up to the next
1-2-5 value::

    kp < up125(2 Ku),   ki < up125(2 Ki_u),   kd < up125(0.15 Ku Tu)

``Ku``, ``Tu``: ultimate gain and period of the P-only loop, ``Ki_u``: the smallest Ki that
destabilizes the I-only loop. At 1 kHz without delay (Ku = 0.278, Tu = 13.9 ms, Ki_u = 2.78 on
Table 1) the bounds are the decimal ranges above (1, 10, 1e-3), which stay as they were; at
100 Hz with 2 ms of delay (Ku = 0.0292, Tu = 37.3 ms, Ki_u = 2.16) they are 0.1, 5 and 2e-4,
where the search finds stable gains.

The tuner never returns unstable gains: after ACS the best gains are checked on the
unsaturated loop at the loop's period and delay (the drive profile's by default; FSTOPID
linearized at the setpoint, its fuzzy multipliers at ``E = DE = 0``); a closed-loop pole on or
outside the unit circle raises :class:`TuneError`. Nor gains that did not pass: when the best
cost of the search is ``cost.worst`` or more (no candidate was stable, met the margins and
settled) the tune raises :class:`TuneError` with the number of evaluations and what failed
(:data:`FAILURES`, counted per candidate), and nothing is kept. The result carries the
discrete margins (:func:`pmsm_acs_tuner.margins.loop_margins`) of those gains.

A fuzzy target's tune is seeded from the best PID (``seed_from_pid``, default on): the tuner
first tunes the PID with the same loop, cost, scenarios, search settings and seed (the Kp, Ki,
Kd box of the fuzzy target's encoding), and puts that PID, as FSTOPID with its output scales at
0 (exactly the PID, :mod:`pmsm_controller.law`) and the loop's Ke, Kde, into the colony's
first iteration. The search keeps the best tour, so the FSTOPID tune's cost is never above the
ACS-PID's on the cost both minimize (``seed`` in the result: the PID's gains and cost).

The model may be a transfer function of any order (above
``pmsm_identification.lti.CANONICAL_MAX_ORDER`` it is realized from its zeros and poles) or
given as zeros-poles-gain or state space (``Tuner(model)``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields

import numpy as np
from pmsm_common.drive import DRIVE

from pmsm_controller import controllers

from . import margins as _margins
from .acs import AcsParams, Encoding, acs_minimize
from .closed_loop import ClosedLoop, LoopSpec
from .cost import CostSpec, cost, j1_paper, scenario_cost, window_metrics
from .margins import ultimate_gain
from .metrics import StepMetrics
from .robust import Measurement, RobustSpec, measurement_from_parameters, model_figures
from .robust import check as robust_check
from .scenarios import ScenarioSet

__all__ = ['DEFAULT_POINTS', 'TARGETS', 'BOUND_FACTORS', 'PARETO_POINTS', 'FAILURES', 'TuneError',
           'TuneResult', 'Tuner',
           'default_encoding', 'encoding_for', 'tune_setpoint_weight', 'SETPOINT_WEIGHT_CHOICES',
           'up_125', 'search_bounds', 'bounded_encoding',
           'linear_spectral_radius', 'paper_encoding', 'ultimate_gain', 'json_safe',
           'parameter_defaults', 'flatten_parameters', 'specs_from_parameters',
           'tuner_from_parameters']

PARETO_POINTS = 40
"""Most points of a Pareto front in a tune result (:meth:`Tuner.pareto_front`)."""

BOUND_FACTORS = {'kp': 2.0, 'ki': 2.0, 'kd': 0.15}
"""Search bounds as multiples of the sampled plant's ultimate gains, before rounding up to a
1-2-5 value (module docstring): ``2 Ku``, ``2 Ki_u``, ``0.15 Ku Tu``."""


class TuneError(ValueError):
    """A tune that cannot return gains (one line): no candidate of the search passed (says
    how many were evaluated and what failed), or the best gains found are unstable on the
    loop they are for (says at which rate and delay). ``details``: the figures, JSON-ready."""

    def __init__(self, message: str, details: dict | None = None) -> None:
        super().__init__(message)
        self.details = dict(details or {})


FAILURES = ('unstable', 'margins', 'not_settled', 'refused')
"""Why a candidate fails, first reason counted (:meth:`Tuner.cost_fn`): its small-signal loop
is unstable, its margins are below the requirement (:meth:`Tuner.margin_shortfall`: on the
model, and on the measured response when the tuner has one), its simulated response does
not settle (or is not finite), the law refuses its gains."""

_FAILURE_TEXT = {'unstable': 'unstable small-signal loop', 'margins': 'below the margins',
                 'not_settled': 'not settled', 'refused': 'gains the law refuses'}

TARGETS = controllers.names()
# Digits before the decimal point per gain, for the default encoding (5 digits each).
DEFAULT_POINTS = {n: g.point for n, g in controllers.GAINS.items()}


def default_encoding(target: str = controllers.DEFAULT, digits: int = 5,
                     setpoint_weight: bool = False) -> Encoding:
    """The default encoding of a target: ``DEFAULT_POINTS`` of its gains, scale 1; with
    ``setpoint_weight`` b last (``0.ddddd``)."""
    points = controllers.default_points(target)
    enc = Encoding(points=points, scales=(1.0,) * len(points), digits=digits)
    return _with_b_line(enc) if setpoint_weight else enc


def _with_b_line(encoding: Encoding) -> Encoding:
    # ``encoding`` and b's default line after it (``0.ddddd``, scale 1)
    b = controllers.SETPOINT_WEIGHT
    return Encoding(points=tuple(encoding.points) + (b.point,),
                    scales=tuple(encoding.scales) + (1.0,), digits=encoding.digits)


def encoding_for(encoding: Encoding, names) -> Encoding:
    """``encoding`` for the tuned ``names``: one with a line for each of the type's gains but
    none for a tuned ``setpoint_weight`` (the last name) gets b's default line (``0.ddddd``,
    scale 1) appended; any other is returned as it is."""
    names = tuple(names)
    if names and names[-1] == controllers.SETPOINT_WEIGHT.name and \
            encoding.n_gains == len(names) - 1:
        return _with_b_line(encoding)
    return encoding


def paper_encoding(speed_per_volt: float = DRIVE.speed_per_volt) -> Encoding:
    """The paper's encoding: ``d.dddd`` per gain, read in its units (V per speed-volt).

    A gain of ``K`` V per speed-volt is ``K / speed_per_volt`` V s/rad on the topic plant, so
    the scale ``1 / speed_per_volt`` lets the digits be read exactly as in the paper.
    """
    s = 1.0 / float(speed_per_volt)
    return Encoding(points=(1, 1, 1), scales=(s, s, s), digits=5)


def json_safe(v):
    """Floats made JSON-safe (non-finite -> None), recursively."""
    if isinstance(v, dict):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    if isinstance(v, np.ndarray):
        return json_safe(v.tolist())
    if isinstance(v, (np.floating, float)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def linear_spectral_radius(model, kp: float, ki: float, kd: float, d_filter_tau: float) -> float:
    """Spectral radius of the unsaturated closed loop: plant (with its I/O delay when
    ``model`` is a :class:`pmsm_acs_tuner.margins.SampledPlant`) + the law's PID
    (:func:`pmsm_acs_tuner.margins.loop_matrix` has the equations).

    A radius above 1 means the loop diverges as long as the command stays inside the limits
    (with the clamp it then ends in a limit cycle between them).
    """
    return float(_margins.spectral_radius(model, kp, ki, kd, d_filter_tau)[0])


def up_125(x: float) -> float:
    """The smallest value of the 1-2-5 series (``{1, 2, 5} 10^n``) that is ``>= x > 0``."""
    if not (math.isfinite(x) and x > 0.0):
        return x
    e = math.floor(math.log10(x))
    for m in (1.0, 2.0, 5.0, 10.0):
        v = m * 10.0**e
        if v >= x * (1.0 - 1e-12):
            return v
    return 10.0 ** (e + 1)


def search_bounds(plant) -> dict[str, float]:
    """Upper bounds of Kp, Ki, Kd for the search on ``plant`` (a sampled plant with its
    delay): :data:`BOUND_FACTORS` times its ultimate gains, rounded up to a 1-2-5 value
    (inf where there is none)."""
    ku, tu = _margins.ultimate_gain(plant)
    kiu = _margins.integral_ultimate_gain(plant)
    f = BOUND_FACTORS
    kd = f['kd'] * ku * tu if math.isfinite(ku) and math.isfinite(tu) else math.inf
    return {'kp': up_125(f['kp'] * ku), 'ki': up_125(f['ki'] * kiu), 'kd': up_125(kd)}


def bounded_encoding(encoding: Encoding, names, plant) -> Encoding:
    """``encoding`` with the range of Kp, Ki, Kd (``scale 10^point``: the gains lie below it)
    cut to :func:`search_bounds` of ``plant``; a range already within its bound is kept."""
    bounds = search_bounds(plant)
    span = encoding.max_value + encoding.resolution
    scales = list(encoding.scales)
    for i, n in enumerate(names):
        bound = bounds.get(n, math.inf)
        if math.isfinite(bound) and bound < span[i] * (1.0 - 1e-9):
            scales[i] *= bound / span[i]
    return Encoding(points=encoding.points, scales=tuple(scales), digits=encoding.digits)


@dataclass
class TuneResult:
    """Outcome of :meth:`Tuner.tune` (``to_dict`` gives the JSON summary).

    Attributes
    ----------
    gains : dict
        Best gains by name, topic units.
    cost : float
    metrics : dict
        Step metrics of the best gains (SI units).
    j1 : float or None
        The published J1 = 1 / D of the best gains (None where D <= 0).
    evaluations, iterations : int
    seconds : float
    stopped_early : bool
    history : list of dict
    settings : dict
    margins : dict
        Discrete margins of the returned gains on the unsaturated loop at the loop's period
        and I/O delay (:meth:`Tuner.margins`): ``gain_margin_db``, ``phase_margin_deg``,
        ``modulus_margin``, ``max_pole_magnitude``, ``stable``, ...; ``meets_requirement``:
        at least the required gain and phase margins (``cost.min_*``).
    scenarios : dict
        With a scenario set: :meth:`Tuner.scenario_report` of the returned gains.
    held_out : dict
        With held-out scenarios: their :meth:`Tuner.scenario_report`, and ``cost_ratio``:
        the tuned (scenario-set) cost over the held-out cost.
    pareto : dict
        With a scenario set: :meth:`Tuner.pareto_front` of every candidate the colony
        evaluated (its archive), with the returned gains' point.
    seed : dict
        The feasible seed of the colony's first iteration, when there was one: ``from``
        (``'pid'``: the tune of the PID on the same settings), ``gains`` (as the target's
        gains), ``cost`` (the PID tune's).
    """

    gains: dict
    cost: float
    metrics: dict
    j1: float | None
    evaluations: int
    iterations: int
    seconds: float
    stopped_early: bool
    history: list = field(default_factory=list)
    settings: dict = field(default_factory=dict)
    margins: dict = field(default_factory=dict)
    scenarios: dict = field(default_factory=dict)
    held_out: dict = field(default_factory=dict)
    pareto: dict = field(default_factory=dict)
    seed: dict = field(default_factory=dict)

    def to_dict(self, history: bool = True) -> dict:
        d = {'gains': self.gains, 'cost': self.cost, 'metrics': self.metrics, 'j1': self.j1,
             'margins': self.margins, 'evaluations': self.evaluations,
             'iterations': self.iterations, 'seconds': self.seconds,
             'stopped_early': self.stopped_early, 'settings': self.settings}
        if self.scenarios:
            d['scenarios'] = self.scenarios
        if self.held_out:
            d['held_out'] = self.held_out
        if self.pareto:
            d['pareto'] = self.pareto
        if self.seed:
            d['seed'] = self.seed
        if history:
            d['history'] = [[h['iteration'], h['best_cost'], h['iteration_median'],
                             h['evaluations']] for h in self.history]
            d['history_fields'] = ['iteration', 'best_cost', 'iteration_median',
                                   'evaluations']
        return json_safe(d)


class Tuner:
    """ACS tuning of the controller law on an identified model.

    Parameters
    ----------
    num, den : sequence of float
        Model [rad/s per V] (stable, strictly proper, positive static gain). With ``den``
        None, ``num`` is the model as zeros-poles-gain or state space
        (:class:`pmsm_acs_tuner.closed_loop.ClosedLoop` takes it alike).
    loop : LoopSpec, optional
        The experiment (period, horizon, reference, limits, law options, load step); its
        ``mode`` is set from ``target``.
    cost_spec : CostSpec, optional
    encoding : Encoding, optional
        Default :func:`default_encoding` of the target, its Kp, Ki, Kd box shrunk to the
        plant sampled at ``loop.ts`` with ``loop.io_delay`` (:func:`bounded_encoding`).
    acs : AcsParams, optional
    target : str
        A controller type (pmsm_controller.controllers: 'pid', 'fstpid').
    threads : int >= 0
        Threads of the closed-loop evaluation (:meth:`ClosedLoop.simulate`; 1: one core).
    tables : FuzzyTables, optional
        Fuzzy rule base of the law (default: pmsm_controller's default rules).
    scenarios : ScenarioSet, optional
        Score each candidate on these scenarios (:mod:`pmsm_acs_tuner.scenarios`; the loop's
        law settings, period and delay, each scenario's profiles, duration and model) instead
        of the single step of ``loop``; costs combined as the set says.
    held_out : ScenarioSet, optional
        Scenarios scored after the tune only (:meth:`tune`: ``held_out`` in the result).
    measurement : Measurement, optional
        The drive's measured frequency response, trusted band and the model's error bound
        (:mod:`pmsm_acs_tuner.robust`): candidates must meet the margins on it too, keep their
        crossover in the band and pass the robust-stability test. Its period must be the
        loop's.
    seed_from_pid : bool
        For a fuzzy target: seed the search with the best PID of the same settings (module
        docstring; :meth:`pid_seed`).

    Raises
    ------
    ValueError
        A bad model, target or an encoding with the wrong number of gains, or a measurement
        at another period than the loop's.
    """

    def __init__(self, num, den=None, loop: LoopSpec | None = None,
                 cost_spec: CostSpec | None = None, encoding: Encoding | None = None,
                 acs: AcsParams | None = None, target: str = controllers.DEFAULT,
                 threads: int = 1,
                 tables=None, scenarios: ScenarioSet | None = None,
                 held_out: ScenarioSet | None = None,
                 measurement: Measurement | None = None, seed_from_pid: bool = True) -> None:
        loop = LoopSpec() if loop is None else loop
        cost_spec = CostSpec() if cost_spec is None else cost_spec
        acs = AcsParams() if acs is None else acs
        if target not in TARGETS:
            raise ValueError(f'target must be one of {TARGETS}, got {target!r}')
        if loop.mode != target:
            loop = LoopSpec(**{**asdict(loop), 'mode': target})
        self.loop = ClosedLoop(num, den, loop, tables=tables)
        self.failures = dict.fromkeys(FAILURES, 0)
        self.spec = loop
        self.cost_spec = cost_spec
        if encoding is None:
            base = default_encoding(target, setpoint_weight=loop.tune_setpoint_weight)
            encoding = bounded_encoding(base, self.loop.gain_names, self.loop.plant)
        self.encoding = encoding_for(encoding, self.loop.gain_names)
        self._model = (num, den)
        self._acs_given = acs
        self.seed_from_pid = bool(seed_from_pid)
        self.acs = acs.for_gains(self.encoding.n_gains)
        self.target = target
        names = self.loop.gain_names
        if self.encoding.n_gains != len(names):
            raise ValueError(f'encoding has {self.encoding.n_gains} gains, target {target!r} '
                             f'needs {len(names)} ({", ".join(names)})')
        self.threads = int(threads)
        self.evaluations = 0
        self._m1: tuple[float, float, float] | None = None
        self.scenarios = scenarios
        self.held_out = held_out
        self._loops: dict[str, ClosedLoop] = {}
        if measurement is not None and abs(measurement.ts / loop.ts - 1.0) > 1e-6:
            raise ValueError(f'the measured frequency response is at {1 / measurement.ts:g} Hz '
                             f'and the loop runs at {1 / loop.ts:g} Hz: identify at the '
                             "loop's rate")
        self.measurement = measurement

    def _scenario_loop(self, sc) -> ClosedLoop:
        # The closed loop of one scenario: the tuner's law settings, period and delay, the
        # scenario's model, duration and input profiles (cached by scenario).
        key = repr(sc) if sc.system is None else (repr(sc), id(sc.system))
        cl = self._loops.get(key)
        if cl is None:
            spec = LoopSpec(**{**asdict(self.spec), 'horizon': sc.duration,
                               'load_time': -1.0, 'load_torque': 0.0})
            if sc.system is not None:
                cl = ClosedLoop(sc.system, None, spec, tables=self.loop.tables)
                cl.scenario_system = sc.system   # held: its id stays this key's while cached
            elif self.loop.given_as_tf:
                num, den = sc.perturbed_model(self.loop.num, self.loop.den)
                cl = ClosedLoop(num, den, spec, tables=self.loop.tables)
            else:
                cl = ClosedLoop(sc.perturbed_system(self.loop.continuous), None, spec,
                                tables=self.loop.tables)
            cl.r, cl.dist = sc.profile(spec.ts, spec.volts_per_newton_metre)
            self._loops[key] = cl
        return cl

    def evaluate_scenarios(self, gains, scenarios: ScenarioSet | None = None
                           ) -> tuple[np.ndarray, list[tuple[np.ndarray, dict]]]:
        """Combined cost ``(B,)`` of gains ``(B, G)`` on a scenario set (default the tuner's)
        and per scenario ``(cost (B,), window metrics)`` (:func:`pmsm_acs_tuner.cost.
        window_metrics`); refused gains score worst as in :meth:`evaluate`."""
        sset = self.scenarios if scenarios is None else scenarios
        if sset is None:
            raise ValueError('no scenario set')
        g, ok = self._checked(gains)
        safe = g.copy()
        safe[~ok] = 1.0
        per = []
        for sc in sset.scenarios:
            cl = self._scenario_loop(sc)
            res = cl.simulate(safe, record=True, threads=self.threads)
            wm = window_metrics(res.y, sc, cl.spec.ts, cl.spec.band)
            c = scenario_cost(wm, sc, self.cost_spec)
            c[~ok] = self.cost_spec.worst
            per.append((c, wm))
        combined = sset.combine_costs(np.stack([c for c, _ in per]), self.cost_spec.worst)
        return combined, per

    def scenario_report(self, gains, scenarios: ScenarioSet | None = None) -> dict:
        """JSON-ready results of one gain set ``(G,)`` on a scenario set: the combined cost
        and per scenario its cost, step metrics of the tracking window and the disturbance
        metrics."""
        sset = self.scenarios if scenarios is None else scenarios
        c, per = self.evaluate_scenarios(np.atleast_2d(gains), sset)
        rows = {}
        for sc, (cs, wm) in zip(sset.scenarios, per, strict=True):
            row = {'cost': float(cs[0]), **wm['step'].row(0)}
            for k in ('peak_deviation_percent', 'recovery_time', 'disturbance_iae'):
                if k in wm:
                    row[k] = float(wm[k][0])
            row['weight'] = sc.weight
            rows[sc.name] = row
        return json_safe({'set': sset.name, 'combine': sset.combine, 'cost': float(c[0]),
                          'scenarios': rows})

    def pareto_front(self, gains, costs, chosen=None, max_points: int = PARETO_POINTS) -> dict:
        """The non-dominated candidates among ``gains (B, G)`` (an ACS archive) with their
        ``costs (B,)``, on two objectives over the tuner's scenario set (both minimized):

        * ``settling_time_max`` [s]: the longest tracking-window settling time (2 % band) of
          the scenarios (the paper's claim compares settling times);
        * ``iae_sum`` [rad]: the error integral of every window of every scenario (tracking,
          and the load step's window where there is one), summed.

        Only candidates that passed (cost below ``cost.worst``: stable, settled, margins met)
        enter; duplicates count once. Returns ``{'objectives', 'candidates' (distinct
        passing candidates), 'front': [{gains, cost, settling_time_max, iae_sum}, ...] by
        increasing settling time (at most ``max_points``, evenly spaced along it), 'chosen':
        the same for ``chosen (G,)``}``; ``{}`` without a scenario set.
        """
        if self.scenarios is None:
            return {}
        g = np.atleast_2d(np.asarray(gains, dtype=float))
        c = np.asarray(costs, dtype=float).reshape(-1)
        keep = np.isfinite(c) & (c < self.cost_spec.worst)
        g, c = g[keep], c[keep]
        if g.shape[0]:
            g, first = np.unique(g, axis=0, return_index=True)
            c = c[first]
        names = self.gain_names

        def objectives(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            c, per = self.evaluate_scenarios(x)
            ts = np.max(np.stack([wm['step'].settling_time for _, wm in per]), axis=0)
            iae = np.sum(np.stack([wm['step'].iae + wm.get('disturbance_iae', 0.0)
                                   for _, wm in per]), axis=0)
            return c, ts, iae

        def point(x, cost_, t, d) -> dict:
            return {'gains': dict(zip(names, map(float, x), strict=True)),
                    'cost': float(cost_), 'settling_time_max': float(t), 'iae_sum': float(d)}

        front: list[dict] = []
        if g.shape[0]:
            _c, ts, dist = objectives(g)
            fin = np.isfinite(ts) & np.isfinite(dist)
            idx = np.nonzero(fin)[0]
            idx = idx[np.lexsort((dist[idx], ts[idx]))]
            best = np.inf
            nd = []
            for i in idx:                       # by settling time; keep what lowers the IAE
                if dist[i] < best:
                    best = dist[i]
                    nd.append(i)
            if len(nd) > max_points:
                nd = [nd[j] for j in np.unique(np.linspace(0, len(nd) - 1, max_points)
                                               .round().astype(int))]
            front = [point(g[i], c[i], ts[i], dist[i]) for i in nd]
        out = {'objectives': ['settling_time_max', 'iae_sum'],
               'candidates': int(g.shape[0]), 'front': front}
        if chosen is not None:
            x = np.asarray(chosen, dtype=float)[None, :]
            c_x, ts, dist = objectives(x)
            out['chosen'] = point(x[0], c_x[0], ts[0], dist[0])
        return json_safe(out)

    def _checked(self, gains) -> tuple[np.ndarray, np.ndarray]:
        g = np.atleast_2d(np.asarray(gains, dtype=float))
        if g.ndim != 2 or g.shape[1] != len(self.gain_names):
            raise ValueError(f'gains must have shape (B, {len(self.gain_names)})')
        ok = np.all(np.isfinite(g), axis=1) & np.all(g >= 0, axis=1)
        positive = [controllers.TUNABLE[n].positive for n in self.gain_names]
        ok &= np.all(g[:, positive] > 0, axis=1)
        return g, ok

    @property
    def gain_names(self) -> tuple[str, ...]:
        return self.loop.gain_names

    @property
    def horizon(self) -> float:
        """Time of the last simulated sample [s]."""
        return float(self.loop.t[-1])

    def evaluate(self, gains, early_exit: bool = False) -> tuple[np.ndarray, StepMetrics]:
        """Cost ``(B,)`` and metrics of gains ``(B, G)``.

        Candidates the law refuses (a negative gain, or ke / kde of 0 for fstpid) score
        ``worst`` with infinite metrics. With ``early_exit``, a candidate still outside the
        band after ``(1 - cost.hold)`` of the horizon stops there (it scores worst whatever
        follows) and gets infinite metrics; the cost of every candidate is unchanged.
        """
        if self.scenarios is not None:
            c, per = self.evaluate_scenarios(gains)
            self.evaluations += c.shape[0]
            return c, per[0][1]['step']
        g, ok = self._checked(gains)
        safe = g.copy()
        safe[~ok] = 1.0
        res = self.loop.simulate(safe, exit_hold=self.cost_spec.hold if early_exit else None,
                                 threads=self.threads)
        m = res.metrics
        if not ok.all():
            for a in m.as_arrays().values():
                a[~ok] = np.inf
        c = cost(m, self.spec.reference, self.cost_spec, self.horizon)
        self.evaluations += g.shape[0]
        return c, m

    def cost_fn(self, gains) -> np.ndarray:
        """Cost only (the function ACS minimizes; hopeless candidates end early), with the
        candidates whose small-signal loop is unstable (:meth:`spectral_radius` >= 1) scored
        ``worst``: a limit cycle inside the settling band does not count as settled."""
        g = np.atleast_2d(np.asarray(gains, dtype=float))
        c = self.evaluate(g, early_exit=True)[0]
        worst = self.cost_spec.worst
        failed = c >= worst
        with np.errstate(all='ignore'):
            unstable = ~(self.spectral_radius(g) < 1.0)
        c[unstable] = np.maximum(c[unstable], worst)
        short = self.margin_shortfall(g)
        low = short > 0.0
        # Rejected: worst, raised by the shortfall so that the search still moves towards
        # the margins while no candidate meets them.
        c[low] = worst * (1.0 + short[low])
        # Tally of the failures, first reason only (FAILURES; TuneError quotes it).
        _, ok = self._checked(g)
        f = self.failures
        f['refused'] += int(np.sum(~ok))
        f['unstable'] += int(np.sum(ok & unstable))
        f['margins'] += int(np.sum(ok & ~unstable & low))
        f['not_settled'] += int(np.sum(ok & ~unstable & ~low & failed))
        return c

    def margin_shortfall(self, gains) -> np.ndarray:
        """Relative shortfall ``(B,)`` of the gain and phase margins of gains ``(B, G)``
        against ``cost.min_gain_margin_db`` and ``cost.min_phase_margin_deg``:
        ``max(0, 1 - GM / GM_min) + max(0, 1 - PM / PM_min)`` (capped at 10; 0: both met),
        on the small-signal loop at the loop's period and I/O delay
        (:func:`pmsm_acs_tuner.margins.grid_margins` of :meth:`linear_gains`)."""
        g = np.atleast_2d(np.asarray(gains, dtype=float))
        gm_min = self.cost_spec.min_gain_margin_db
        pm_min = self.cost_spec.min_phase_margin_deg
        mm_min = self.cost_spec.min_modulus_margin
        out = np.zeros(g.shape[0])
        if gm_min <= 0.0 and pm_min <= 0.0 and mm_min <= 0.0 and self.measurement is None:
            return out
        fin = np.all(np.isfinite(g), axis=1)
        out[~fin] = 10.0
        if fin.any():
            kp, ki, kd = self._linear_batch(g[fin])
            tf = self.spec.d_filter_tau
            with np.errstate(all='ignore'):
                gm, pm = _margins.grid_margins(self.loop.plant, kp, ki, kd, tf)
                s = np.zeros(gm.shape)
                if gm_min > 0.0:
                    s += np.maximum(0.0, 1.0 - gm / gm_min)
                if pm_min > 0.0:
                    s += np.maximum(0.0, 1.0 - pm / pm_min)
                if mm_min > 0.0:
                    mm = model_figures(self.loop.plant, kp, ki, kd, tf)['modulus_margin']
                    s += np.maximum(0.0, 1.0 - mm / mm_min)
                if self.measurement is not None:
                    s += robust_check(self.measurement, self.loop.plant, kp, ki, kd, tf,
                                      self._robust_spec())['shortfall']
            out[fin] = np.minimum(np.where(np.isfinite(s), s, 10.0), 10.0)
        return out

    def _robust_spec(self) -> RobustSpec:
        c = self.cost_spec
        return RobustSpec(min_gain_margin_db=c.min_gain_margin_db,
                          min_phase_margin_deg=c.min_phase_margin_deg,
                          min_modulus_margin=c.min_modulus_margin,
                          crossover_room=c.crossover_room)

    def measured_margins(self, gains) -> dict:
        """The figures of one gain set ``(G,)`` against the measurement
        (:func:`pmsm_acs_tuner.robust.check` of :meth:`linear_gains`): measured gain, phase and
        modulus margin over the trusted band, the model loop's crossover, the robust peak
        ``max |T Delta|``, the band and ``meets_requirement``; ``{}`` without a measurement."""
        if self.measurement is None:
            return {}
        kp, ki, kd = self.linear_gains(gains)
        r = robust_check(self.measurement, self.loop.plant, kp, ki, kd,
                         self.spec.d_filter_tau, self._robust_spec())
        out = {k: float(v[0]) for k, v in r.items() if k != 'shortfall'}
        out['band_rad_s'] = list(self.measurement.band)
        out['shortfall'] = float(r['shortfall'][0])
        out['meets_requirement'] = bool(r['shortfall'][0] == 0.0)
        return json_safe(out)

    def predict(self, gains, reference) -> tuple[np.ndarray, np.ndarray]:
        """Speed [rad/s] and command [V] the model predicts for one gain set ``(G,)`` and a
        piecewise-constant ``reference`` [rad/s] per sample, from rest, no load (the law, its
        limits, the period and the delay of the tune): what a verification on the plant is
        judged against (:mod:`pmsm_acs_tuner.verify`)."""
        from .scenarios import Scenario

        r = np.asarray(reference, dtype=float)
        ts = self.spec.ts
        edges = np.flatnonzero(np.diff(r) != 0.0) + 1
        pairs = [(0.0, float(r[0]))] + [(float(k * ts), float(r[k])) for k in edges]
        sc = Scenario(name='prediction', reference=tuple(pairs), duration=r.size * ts)
        cl = self._scenario_loop(sc)
        g = np.atleast_2d(np.asarray(gains, dtype=float))
        res = cl.simulate(g, record=True, threads=self.threads)
        n = min(r.size, res.y.shape[1])
        return res.y[0, :n], res.u[0, :n]

    def at_search_edge(self, gains) -> list[str]:
        """The gains of ``(G,)`` within 0.1 % of the top of their search range (the range
        may need to grow, or the answer is suspect)."""
        g = np.ravel(np.asarray(gains, dtype=float))
        top = self.encoding.max_value
        natural = controllers.SETPOINT_WEIGHT.name     # [0, 1] is its whole range
        return [n for n, v, m in zip(self.gain_names, g, top, strict=True)
                if m > 0 and v >= 0.999 * m and n != natural]

    def margins_ok(self, gains) -> np.ndarray:
        """Whether gains ``(B, G)`` meet the required margins (:meth:`margin_shortfall` 0)."""
        return self.margin_shortfall(gains) == 0.0

    def _linear_batch(self, g: np.ndarray):
        cols = dict(zip(self.gain_names, g.T, strict=True))
        kp, ki, kd = cols['kp'], cols['ki'], cols['kd']
        if controllers.get(self.target).fuzzy:
            m1 = self._setpoint_multipliers()
            # the law's output scaling of the multipliers about 1 (pmsm_controller.law)
            sc = [cols.get(f'{o}1_scale', 1.0) for o in ('kp', 'ki', 'kd')]
            m = [1.0 + s * (m0 - 1.0) for s, m0 in zip(sc, m1, strict=True)]
            kp, ki, kd = kp * m[0], ki * m[1], kd * m[2]
        return kp, ki, kd

    def spectral_radius(self, gains) -> np.ndarray:
        """Largest closed-loop pole magnitude ``(B,)`` of the small-signal loops of gains
        ``(B, G)`` at the loop's period and I/O delay (:meth:`linear_gains`; nan for gains
        that are not finite)."""
        g = np.atleast_2d(np.asarray(gains, dtype=float))
        ok = np.all(np.isfinite(g), axis=1)
        out = np.full(g.shape[0], np.nan)
        if ok.any():
            kp, ki, kd = self._linear_batch(g[ok])
            out[ok] = _margins.spectral_radius(self.loop.plant, kp, ki, kd,
                                               self.spec.d_filter_tau)
        return out

    def _setpoint_multipliers(self) -> tuple[float, float, float]:
        if self._m1 is None:
            from pmsm_controller.fuzzy import fuzzy_multipliers

            m1 = fuzzy_multipliers(0.0, 0.0, self.loop.tables)[0]
            self._m1 = (float(m1[0]), float(m1[1]), float(m1[2]))
        return self._m1

    def summary(self, gains) -> dict:
        """Gains, cost, metrics, J1 and, for PID, the unsaturated loop's spectral radius."""
        g = np.atleast_2d(np.asarray(gains, dtype=float))
        c, m = self.evaluate(g)
        out = {'gains': dict(zip(self.gain_names, map(float, g[0]), strict=True)),
               'cost': float(c[0]), 'metrics': m.row(0),
               'j1': float(j1_paper(m, self.cost_spec, self.horizon)[0]),
               'scored': bool(c[0] < self.cost_spec.worst)}
        kind = controllers.get(self.target)
        if not kind.fuzzy and kind.gains == ('kp', 'ki', 'kd'):    # the plain linear PID
            out['linear_spectral_radius'] = linear_spectral_radius(      # b: not in the loop
                self.loop.plant, *self.linear_gains(g[0]), self.spec.d_filter_tau)
        out['margins'] = self.margins(g[0])
        return json_safe(out)

    def linear_gains(self, gains) -> tuple[float, float, float]:
        """The PID gains of the small-signal loop at the setpoint for one gain set ``(G,)``:
        Kp, Ki, Kd themselves; for a fuzzy target times its multipliers at ``E = DE = 0``
        (``u = Kp Kp1(E, DE) e + ...`` linearized about ``e = 0``)."""
        g = np.asarray(gains, dtype=float).reshape(1, -1)
        kp, ki, kd = self._linear_batch(g)
        return float(kp[0]), float(ki[0]), float(kd[0])

    def margins(self, gains) -> dict:
        """Discrete margins and poles of one gain set ``(G,)`` on the unsaturated loop at the
        loop's period and I/O delay (:func:`pmsm_acs_tuner.margins.loop_margins` of
        :meth:`linear_gains`), with ``ts``, ``rate_hz``, ``io_delay`` and the linear gains."""
        kp, ki, kd = self.linear_gains(gains)
        m = _margins.loop_margins(self.loop.plant, kp, ki, kd, self.spec.d_filter_tau)
        return json_safe({'ts': self.spec.ts, 'rate_hz': 1.0 / self.spec.ts,
                          'io_delay': self.spec.io_delay, 'linear_gains':
                          {'kp': kp, 'ki': ki, 'kd': kd}, **m.as_dict()})

    def check_stable(self, gains, settled: bool = True) -> dict:
        """:meth:`margins` of ``gains``; raises :class:`TuneError` when the loop is unstable
        (a closed-loop pole on or outside the unit circle). ``settled`` False: no candidate
        of the search settled (said in the message)."""
        m = self.margins(gains)
        if not m['stable']:
            why = ('' if settled else '; no candidate of the search settled')
            shown = ', '.join(f'{k}={v:.4g}' for k, v in
                              zip(self.gain_names, np.ravel(gains), strict=True))
            raise TuneError(
                f'refused: the best gains found ({shown}) are unstable at '
                f'{m["rate_hz"]:g} Hz with {self.spec.io_delay * 1e3:g} ms I/O delay (max '
                f'|pole| {m["max_pole_magnitude"]:.4g}){why}; narrow the search '
                f'(encoding.scales) or lengthen loop.horizon')
        return m

    def check_passed(self, gains, best_cost: float, evaluations: int) -> None:
        """Raise :class:`TuneError` when the best cost of a search is ``cost.worst`` or more:
        no candidate passed (stable, margins met, settled). The message and ``details`` give
        the number of evaluations, the tally of :attr:`failures` (first reason per
        candidate, :data:`FAILURES`) and what failed most."""
        worst = self.cost_spec.worst
        if np.isfinite(best_cost) and best_cost < worst:
            return
        f = dict(self.failures)
        most = max(FAILURES, key=lambda k: f[k])
        cs = self.cost_spec
        req = {'margins': f' (required {cs.min_gain_margin_db:g} dB / '
                          f'{cs.min_phase_margin_deg:g} deg / modulus '
                          f'{cs.min_modulus_margin:g}'
                          + (', on the measured response too' if self.measurement else '')
                          + ')'}
        tally = ', '.join(f'{_FAILURE_TEXT[k]} {f[k]}{req.get(k, "")}' for k in FAILURES
                          if f[k])
        shown = ', '.join(f'{k}={v:.4g}' for k, v in
                          zip(self.gain_names, np.ravel(gains), strict=True))
        details = {'evaluations': int(evaluations), 'failures': f, 'most': most,
                   'best_cost': json_safe(float(best_cost)), 'worst': worst,
                   'best_gains': dict(zip(self.gain_names, map(float, np.ravel(gains)),
                                          strict=True)),
                   'rate_hz': 1.0 / self.spec.ts, 'io_delay': self.spec.io_delay}
        raise TuneError(
            f'refused: no candidate passed in {evaluations} evaluations at '
            f'{1.0 / self.spec.ts:g} Hz with {self.spec.io_delay * 1e3:g} ms I/O delay '
            f'({tally}; most: {_FAILURE_TEXT[most]}); the best ({shown}) scores '
            f'{best_cost:.4g} >= cost.worst {worst:g}: nothing kept', details)

    def settings(self) -> dict:
        return json_safe({
            'target': self.target, 'model': self.loop.model_summary(),
            'loop': asdict(self.spec), 'cost': asdict(self.cost_spec),
            'encoding': asdict(self.encoding),
            'search_max': dict(zip(self.gain_names, self.encoding.max_value.tolist(),
                                   strict=True)),
            'acs': asdict(self.acs),
            'scenarios': None if self.scenarios is None else self.scenarios.to_dict(),
            'held_out': None if self.held_out is None else self.held_out.name})

    def pid_tuner(self) -> Tuner:
        """The PID tuner of this tuner's settings: the same model, loop (mode pid), cost,
        scenarios, measurement and ACS settings (its budget resolved for its gains), the
        Kp, Ki, Kd (and b) lines of this encoding."""
        names = self.gain_names
        pid_names = LoopSpec(**{**asdict(self.spec), 'mode': 'pid'}).gain_names
        idx = [names.index(n) for n in pid_names]
        enc = self.encoding
        pid_enc = Encoding(points=tuple(enc.points[i] for i in idx),
                           scales=tuple(enc.scales[i] for i in idx), digits=enc.digits)
        t = Tuner(*self._model, loop=self.spec, cost_spec=self.cost_spec, encoding=pid_enc,
                  acs=self._acs_given, target='pid', threads=self.threads,
                  tables=self.loop.tables, scenarios=self.scenarios,
                  measurement=self.measurement)
        return t

    def pid_seed(self, should_stop: Callable[[], bool] | None = None) -> dict:
        """The best PID of this tuner's settings (:meth:`pid_tuner`) as gains of this
        fuzzy target: Kp, Ki, Kd of the PID tune, the loop's Ke, Kde, every output scale 0
        (the plain PID exactly). ``{'from': 'pid', 'gains', 'cost', 'evaluations'}``; ``{}``
        for a target that is not fuzzy, or when no PID passed."""
        if not controllers.get(self.target).fuzzy:
            return {}
        pt = self.pid_tuner()
        try:
            r = pt.tune(should_stop=should_stop, pareto=False)
        except TuneError:
            return {}
        fixed = {'ke': self.spec.ke, 'kde': self.spec.kde}
        gains = {n: float(r.gains.get(n, fixed.get(n, 0.0))) for n in self.gain_names}
        return {'from': 'pid', 'gains': gains, 'cost': float(r.cost),
                'evaluations': int(r.evaluations)}

    def tune(self, progress: Callable[[dict], None] | None = None,
             should_stop: Callable[[], bool] | None = None,
             pareto: bool = True) -> TuneResult:
        """Run ACS; ``progress`` gets each iteration's history entry. With ``pareto`` and a
        scenario set, every candidate evaluated is archived and the result carries
        :meth:`pareto_front` of the archive.

        A fuzzy target with :attr:`seed_from_pid` first tunes the PID (:meth:`pid_seed`) and
        starts from it; its evaluations are not counted in the result's.

        Raises
        ------
        TuneError
            No candidate passed (:meth:`check_passed`: the best cost is ``cost.worst`` or
            more), or the best gains are unstable at the loop's period and delay
            (:meth:`check_stable`).
        """
        t0 = time.perf_counter()
        seed = self.pid_seed(should_stop) if self.seed_from_pid else {}
        initial = None if not seed else np.array([[seed['gains'][n]
                                                   for n in self.gain_names]])
        before = self.evaluations
        self.failures = dict.fromkeys(FAILURES, 0)
        archive: list[tuple[np.ndarray, np.ndarray]] = []

        def archived(g):
            c = self.cost_fn(g)
            archive.append((np.array(g, dtype=float, copy=True), c.copy()))
            return c

        r = acs_minimize(archived if pareto else self.cost_fn, self.encoding, self.acs,
                         progress=progress, should_stop=should_stop,
                         feasible_below=self.cost_spec.worst, initial=initial)
        self.check_passed(r.x, r.cost, self.evaluations - before)
        margins = self.check_stable(r.x)
        margins['meets_requirement'] = bool(
            (margins['gain_margin_db'] is None
             or margins['gain_margin_db'] >= self.cost_spec.min_gain_margin_db)
            and (margins['phase_margin_deg'] is None
                 or margins['phase_margin_deg'] >= self.cost_spec.min_phase_margin_deg)
            and (margins['modulus_margin'] is None
                 or margins['modulus_margin'] >= self.cost_spec.min_modulus_margin))
        measured = self.measured_margins(r.x)
        if measured:
            margins['measured'] = measured
        edge = self.at_search_edge(r.x)
        if edge:
            margins['at_search_edge'] = edge
        c, m = self.evaluate(r.x[None, :])
        self.evaluations -= 1
        extra = {}
        if self.scenarios is not None:
            extra['scenarios'] = self.scenario_report(r.x)
        if self.held_out is not None:
            ho = self.scenario_report(r.x, self.held_out)
            with np.errstate(all='ignore'):
                ho['cost_ratio'] = json_safe(float(c[0]) / ho['cost']) if ho['cost'] else None
            extra['held_out'] = ho
        if pareto and archive and self.scenarios is not None:
            extra['pareto'] = self.pareto_front(np.concatenate([a for a, _ in archive]),
                                                np.concatenate([c for _, c in archive]), r.x)
        return TuneResult(**extra, seed=seed,
            gains=dict(zip(self.gain_names, map(float, r.x), strict=True)),
            cost=float(c[0]), metrics=json_safe(m.row(0)),
            j1=json_safe(float(j1_paper(m, self.cost_spec, self.horizon)[0])),
            evaluations=self.evaluations - before, iterations=r.iterations,
            seconds=time.perf_counter() - t0, stopped_early=r.stopped_early,
            history=r.history, settings=self.settings(), margins=margins)


_GROUPS = (('loop', LoopSpec), ('cost', CostSpec), ('acs', AcsParams))


def _group_fields(cls):
    # The loop's law mode follows ``target``.
    return [f for f in fields(cls) if not (cls is LoopSpec and f.name == 'mode')]


def parameter_defaults() -> dict:
    """Flat parameter names of the tuner (as the node declares them) and their defaults.

    ``encoding.points = [0]`` and ``encoding.scales = [0.0]`` stand for the target's default
    encoding (scales: the box of :func:`bounded_encoding` on the loop's sampled plant); an
    empty or all-zero ``model.den`` for "no model"; ``model.delay < 0`` for "the model holds
    no delay of its own" (the loop's ``loop.io_delay`` applies); ``model.frf.w = [0.0]`` for
    "no measured frequency response" (:data:`pmsm_acs_tuner.robust.MEASUREMENT_PARAMETERS`).
    """
    d = {'model.num': [0.0], 'model.den': [0.0], 'model.delay': -1.0, 'model.ts': 0.0,
         'model.frf.w': [0.0], 'model.frf.re': [0.0], 'model.frf.im': [0.0],
         'model.frf.coherence': [0.0], 'model.band': [0.0], 'model.error_bound': [0.0],
         'target': controllers.DEFAULT}
    for prefix, cls in _GROUPS:
        for f in _group_fields(cls):
            d[f'{prefix}.{f.name}'] = f.default
    # 'auto': b tuned with the gains where the loop has the load at the command
    # (:func:`tune_setpoint_weight`; doc/tuner.md, "Setpoint weight")
    d['loop.tune_setpoint_weight'] = 'auto'
    d.update({'encoding.digits': 5, 'encoding.points': [0], 'encoding.scales': [0.0]})
    d.update({'scenarios.set': 'paper', 'scenarios.combine': 'sum',
              'scenarios.held_out': 'default', 'seed.from_pid': True})
    return d


def flatten_parameters(tree: dict, prefix: str = '') -> dict:
    """``{'acs': {'ants': 20}}`` -> ``{'acs.ants': 20}`` (dotted keys pass through)."""
    out = {}
    for k, v in tree.items():
        name = f'{prefix}{k}'
        if isinstance(v, dict):
            out.update(flatten_parameters(v, name + '.'))
        else:
            out[name] = v
    return out


def _as(f, v, name: str):
    if isinstance(f.default, float) and isinstance(v, int) and not isinstance(v, bool):
        return float(v)
    if isinstance(f.default, bool) != isinstance(v, bool) or (
            isinstance(f.default, str) != isinstance(v, str)):
        raise ValueError(f'{name}: wrong type {type(v).__name__}')
    return v


SETPOINT_WEIGHT_CHOICES = ('auto', 'true', 'false')


def tune_setpoint_weight(value, volts_per_newton_metre: float) -> bool:
    """Whether the setpoint weight b is tuned with the gains (``loop.tune_setpoint_weight``:
    true / false, or ``'auto'``, the default).

    ``'auto'`` tunes b where the loop has the load at the command (``volts_per_newton_metre``
    > 0, the LTI plant of Table 1): there the paper's Tests 2-3 step the reference and the load
    at once, into different points of the loop, and a one-degree-of-freedom PID must trade the
    step from rest (Test 1) for them; b shapes the reference step apart from the load, and the
    margins do not depend on it. Where the drive takes the load up in its own speed loop (the
    physical drive, the rig: no load at the command) every test is a reference step alone; a
    tuned b there buys a larger Ki, which winds up while the drive accelerates at its current
    limit, a limit the outer loop does not see (doc/tuner.md, "Setpoint weight"): b stays
    the controller's.

    Raises
    ------
    ValueError
        Not a bool nor one of :data:`SETPOINT_WEIGHT_CHOICES`.
    """
    if isinstance(value, bool):
        return value
    if value not in SETPOINT_WEIGHT_CHOICES:
        raise ValueError(f'loop.tune_setpoint_weight must be one of '
                         f'{", ".join(SETPOINT_WEIGHT_CHOICES)}, got {value!r}')
    return value == 'true' or (value == 'auto' and float(volts_per_newton_metre) > 0.0)


def specs_from_parameters(values: dict) -> dict:
    """LoopSpec, CostSpec, AcsParams and Encoding from flat parameter values (defaults for
    the missing ones); ValueError names the parameter at fault. ``'bounded'``: the scales are
    the default ``[0.0]`` (the tuner then shrinks the box to :func:`search_bounds`)."""
    vals = {**parameter_defaults(), **values}
    unknown = sorted(set(values) - set(parameter_defaults()))
    if unknown:
        raise ValueError(f'unknown parameter(s): {", ".join(unknown)}')
    target = vals['target']
    if target not in TARGETS:
        raise ValueError(f'target must be one of {TARGETS}, got {target!r}')
    built = {}
    for prefix, cls in _GROUPS:
        kw = {f.name: _as(f, vals[f'{prefix}.{f.name}'], f'{prefix}.{f.name}')
              for f in _group_fields(cls) if f.name != 'tune_setpoint_weight'}
        if cls is LoopSpec:
            kw['mode'] = target
            kw['tune_setpoint_weight'] = tune_setpoint_weight(
                vals['loop.tune_setpoint_weight'], kw['volts_per_newton_metre'])
        built[prefix] = cls(**kw)
    digits = vals['encoding.digits']
    if isinstance(digits, bool) or not isinstance(digits, int):
        raise ValueError(f'encoding.digits must be an integer, got {digits!r}')
    tuned_b = built['loop'].tune_setpoint_weight
    base = default_encoding(target, digits, tuned_b)
    points = [int(p) for p in vals['encoding.points']]
    scales = [float(x) for x in vals['encoding.scales']]
    points = list(base.points) if points == [0] else points
    scales = [1.0] * base.n_gains if scales == [0.0] else scales
    if tuned_b:             # either list may leave b's line out: its default (encoding_for's)
        if len(points) == base.n_gains - 1:
            points = [*points, controllers.SETPOINT_WEIGHT.point]
        if len(scales) == base.n_gains - 1:
            scales = [*scales, 1.0]
    if len(points) != base.n_gains or len(scales) != base.n_gains:
        raise ValueError(f'encoding.points and encoding.scales need {base.n_gains} entries '
                         f'for target {target!r}'
                         + (f' ({", ".join(built["loop"].gain_names)}; the last may be left '
                            'out: b\'s default line)' if tuned_b else ''))
    built['encoding'] = Encoding(points=tuple(points), scales=tuple(scales), digits=digits)
    built['bounded'] = [float(x) for x in vals['encoding.scales']] == [0.0]
    built['scenarios'], built['held_out'] = _scenario_sets(vals)
    return built


def _scenario_sets(vals: dict):
    # scenarios.set: 'paper', 'paper_full', a YAML path, or '' / 'none' (the single step of
    # loop.*); scenarios.held_out: 'default' (held_out_scenarios), 'none', or a YAML path.
    from .scenarios import COMBINE, held_out_scenarios, resolve_scenarios

    for k in ('scenarios.set', 'scenarios.combine', 'scenarios.held_out'):
        if not isinstance(vals[k], str):
            raise ValueError(f'{k} must be a string, got {vals[k]!r}')
    combine = vals['scenarios.combine']
    if combine not in COMBINE:
        raise ValueError(f'scenarios.combine must be one of {COMBINE}, got {combine!r}')
    spv = DRIVE.speed_per_volt
    sset = resolve_scenarios(vals['scenarios.set'], spv, combine)
    ho = vals['scenarios.held_out']
    if ho == 'none' or sset is None:
        held = None
    elif ho == 'default':
        held = held_out_scenarios(spv)
    else:
        held = resolve_scenarios(ho, spv)
    return sset, held


def tuner_from_parameters(values: dict, tables=None, threads: int = 1,
                          model=None) -> Tuner:
    """A :class:`Tuner` from flat parameter values (the node's, or a parameter YAML's).

    The identified model's own input delay (``model.delay`` >= 0 [s]: what the
    identification measured from the command topic to the speed topic, the I/O delay
    included) replaces ``loop.io_delay``; its measured frequency response (``model.frf.*``,
    ``model.band``, ``model.error_bound``, ``model.ts``) makes the tuner check every candidate
    against it (:mod:`pmsm_acs_tuner.robust`).
    ``model``: the model as zeros-poles-gain or state space (:class:`Tuner` with ``den``
    None), instead of ``model.num`` / ``model.den``.

    Raises
    ------
    ValueError
        No model, a bad model, or a bad setting (the message says which).
    """
    vals = {**parameter_defaults(), **values}
    if model is None:
        num = [float(x) for x in vals['model.num']]
        den = [float(x) for x in vals['model.den']]
        if not any(den) or not any(num):
            raise ValueError('no model: set model.num and model.den')
    else:
        num, den = model, None
    specs = specs_from_parameters(values)
    loop = specs['loop']
    delay = float(vals['model.delay'])
    if not math.isfinite(delay):
        raise ValueError(f'model.delay must be finite [s], got {delay!r}')
    if delay >= 0.0:
        loop = LoopSpec(**{**asdict(loop), 'io_delay': delay})
    meas = measurement_from_parameters(vals)
    if not isinstance(vals['seed.from_pid'], bool):
        raise ValueError(f'seed.from_pid must be true or false, got {vals["seed.from_pid"]!r}')
    tuner = Tuner(num, den, loop=loop, cost_spec=specs['cost'],
                  encoding=specs['encoding'], acs=specs['acs'], target=vals['target'],
                  threads=threads, tables=tables, scenarios=specs['scenarios'],
                  held_out=specs['held_out'], measurement=meas,
                  seed_from_pid=vals['seed.from_pid'])
    if specs['bounded']:
        tuner.encoding = bounded_encoding(tuner.encoding, tuner.gain_names, tuner.loop.plant)
    return tuner
