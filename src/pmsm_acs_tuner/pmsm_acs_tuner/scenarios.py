"""Scenarios the tuner scores a candidate on: reference and load profiles, a perturbed model.

A :class:`Scenario` is one closed-loop experiment on the model: a piecewise-constant
reference ``r(t)`` [rad/s] and load torque ``T_L(t)`` [N m] over ``duration``, on the model
perturbed by the factors ``k``, ``b``, ``c`` (for the second-order model
``k0 / (s^2 + b0 s + c0)`` of Table 1 these scale its gain, damping and stiffness; for any
model ``k`` scales the numerator, ``b`` and ``c`` the last two denominator coefficients)::

    num' = k num,   den'[-2] = b den[-2],   den'[-1] = c den[-1]

Each scenario is measured on two windows (:func:`pmsm_acs_tuner.cost.scenario_cost`):

* the *tracking* window, from the last reference change ``t_m`` (0: the step from rest) up
  to the disturbance window or the end: the step metrics of the step from the previous
  reference ``y0`` (0 from rest) to the final reference ``r``;
* the *disturbance* window, from the last load change ``t_d > t_m`` (if any) to the end: the
  peak deviation ``max |r - y|`` [% of |r|] and the recovery time (back inside the settling
  band ``band |r|`` for good, from ``t_d``).

A :class:`ScenarioSet` is the scenarios with their weights and the way their costs combine:
``'sum'`` (weighted mean) or ``'worst'`` (largest weighted cost).

Sets: :func:`paper_scenarios` (the paper's Tests 1-3, :mod:`pmsm_common.paper_tests`, the very
definitions the experiments run), :func:`held_out_scenarios` (other reference levels, a pure
load step, a perturbed plant: scored after tuning only), :func:`uncertainty_scenarios` (a set
again on perturbed models) and :func:`load_scenarios` (a YAML file)::

    combine: sum                 # or worst
    scenarios:
      - paper: 1                 # a paper test (optional overrides below apply to it)
      - name: load_step          # or a scenario of its own
        duration: 1.0            # [s]
        reference: [[0.0, 62.83]]            # (t [s], r [rad/s]) pairs, first at t = 0
        load: [[0.0, 1.0], [0.5, 1.5]]       # (t [s], T_L [N m]) pairs (default none)
        model: {k: 1.0, b: 1.0, c: 1.0}      # perturbation factors (default 1)
        weight: 1.0

No rclpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from pmsm_common.drive import DRIVE
from pmsm_common.paper_tests import (
    DURATION,
    LOAD_STEP,
    NORMAL_LOAD,
    T_STEP,
    TESTS,
    Experiment,
    make_experiment,
)

__all__ = ['COMBINE', 'Scenario', 'ScenarioSet', 'from_experiment', 'paper_scenarios',
           'held_out_scenarios', 'uncertainty_scenarios', 'load_scenarios',
           'resolve_scenarios', 'SCENARIO_SETS']

COMBINE = ('sum', 'worst')
SCENARIO_SETS = ('paper', 'paper_full')
"""Named sets :func:`resolve_scenarios` knows (besides a YAML path)."""


def _pairs(name: str, v) -> tuple[tuple[float, float], ...]:
    try:
        out = tuple((float(t), float(x)) for t, x in v)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a list of [t, value] pairs, got {v!r}') from None
    if not out:
        raise ValueError(f'{name} needs at least one [t, value] pair')
    if out[0][0] != 0.0:
        raise ValueError(f'{name}: the first pair must be at t = 0, got t = {out[0][0]!r}')
    ts = [t for t, _ in out]
    if not all(math.isfinite(t) and math.isfinite(x) for t, x in out):
        raise ValueError(f'{name}: times and values must be finite')
    if any(b <= a for a, b in zip(ts, ts[1:], strict=False)):
        raise ValueError(f'{name}: times must increase, got {ts}')
    return out


@dataclass(frozen=True)
class Scenario:
    """One closed-loop experiment (see the module docstring).

    Attributes
    ----------
    name : str
    reference : tuple of (t [s], r [rad/s])
        Piecewise-constant reference, first pair at t = 0, times increasing; consecutive
        values differ (each pair is a step).
    load : tuple of (t [s], T_L [N m])
        Piecewise-constant load torque (default none), first pair at t = 0.
    duration : float > 0 [s]
    k, b, c : float > 0
        Model perturbation factors (numerator, ``den[-2]``, ``den[-1]``).
    weight : float > 0
    system : model, optional
        The scenario's own plant (anything :func:`pmsm_identification.lti.as_state_space`
        takes: zeros-poles-gain, state space), replacing the tuner's model for this scenario
        (a drive variant, e.g. the physical drive's small-signal model at another inertia);
        ``k``, ``b``, ``c`` must then be 1. Not compared, not in :meth:`to_dict` beyond a
        marker.
    """

    name: str
    reference: tuple[tuple[float, float], ...]
    load: tuple[tuple[float, float], ...] = ((0.0, 0.0),)
    duration: float = 1.0
    k: float = 1.0
    b: float = 1.0
    c: float = 1.0
    weight: float = 1.0
    system: object = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f'scenario name must be a non-empty string, got {self.name!r}')
        what = f'scenario {self.name!r}'
        object.__setattr__(self, 'reference', _pairs(f'{what}: reference', self.reference))
        object.__setattr__(self, 'load', _pairs(f'{what}: load', self.load))
        for f in ('duration', 'k', 'b', 'c', 'weight'):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                    math.isfinite(v) and v > 0):
                raise ValueError(f'{what}: {f} must be a finite number > 0, got {v!r}')
            object.__setattr__(self, f, float(v))
        vals = [r for _, r in self.reference]
        if any(a == b for a, b in zip(vals, vals[1:], strict=False)):
            raise ValueError(f'{what}: consecutive reference values must differ (each is a '
                             'step)')
        if self.r_final == self.y0:
            raise ValueError(f'{what}: the last reference step has no amplitude')
        if self.system is not None and not self.nominal:
            raise ValueError(f'{what}: a scenario with its own system takes no k, b, c '
                             'factors')
        last = max(self.reference[-1][0], self.load[-1][0])
        if last >= self.duration:
            raise ValueError(f'{what}: every change must lie inside the duration '
                             f'({self.duration!r} s), got one at {last!r} s')

    @property
    def t_measure(self) -> float:
        """Start of the tracking window: the last reference change [s]."""
        return self.reference[-1][0]

    @property
    def r_final(self) -> float:
        return self.reference[-1][1]

    @property
    def y0(self) -> float:
        """Value before the measured step: the previous reference, 0 from rest."""
        return self.reference[-2][1] if len(self.reference) > 1 else 0.0

    @property
    def t_disturbance(self) -> float | None:
        """Start of the disturbance window: the last load change after ``t_measure`` (None:
        no disturbance window)."""
        t = self.load[-1][0]
        return t if len(self.load) > 1 and t > self.t_measure else None

    def profile(self, ts: float, volts_per_newton_metre: float = DRIVE.load_gain
                ) -> tuple[np.ndarray, np.ndarray]:
        """Reference [rad/s] and input disturbance [V] per sample ``t_k = k ts`` (``k <
        round(duration / ts)``); the load acts as ``d = -volts_per_newton_metre T_L`` (as in
        :class:`pmsm_acs_tuner.closed_loop.LoopSpec`)."""
        n = int(round(self.duration / ts))
        t = np.arange(n) * ts
        r = np.full(n, self.reference[0][1])
        for t0, v in self.reference[1:]:
            r[t >= t0 - 1e-12] = v
        load = np.full(n, self.load[0][1])
        for t0, v in self.load[1:]:
            load[t >= t0 - 1e-12] = v
        return r, -volts_per_newton_metre * load

    def window_samples(self, ts: float) -> tuple[int, int, int]:
        """``(k_m, k_d, n)``: first sample of the tracking window, of the disturbance window
        (``n`` if none) and the number of samples."""
        n = int(round(self.duration / ts))
        t = np.arange(n) * ts
        km = int(np.argmax(t >= self.t_measure - 1e-12))
        td = self.t_disturbance
        kd = n if td is None else int(np.argmax(t >= td - 1e-12))
        return km, kd, n

    def perturbed_model(self, num, den) -> tuple[np.ndarray, np.ndarray]:
        """The model this scenario runs on (factors ``k``, ``b``, ``c``)."""
        num = np.asarray(num, dtype=float) * self.k
        den = np.array(den, dtype=float)
        if den.size < 2:
            raise ValueError('model denominator needs at least two coefficients')
        if den.size >= 3:
            den[-2] *= self.b
        den[-1] *= self.c
        return num, den

    def perturbed_system(self, model):
        """:meth:`perturbed_model` of a model given as zeros-poles-gain or state space
        (anything :func:`pmsm_identification.lti.as_state_space` takes): ``k`` scales the
        gain; ``b`` and ``c`` the last two coefficients of the denominator, on the monic
        polynomial of the poles scaled by their geometric-mean magnitude ``alpha`` (the
        same relative change; no polynomial in ``s`` of high order is formed). Returns a
        ``Zpk`` (the model itself when nominal)."""
        from pmsm_identification.lti import Zpk, as_state_space

        if self.nominal:
            return model
        zpk = as_state_space(model).zpk()
        poles = zpk.poles
        mags = np.abs(poles[np.abs(poles) > 0])
        alpha = float(np.exp(np.mean(np.log(mags)))) if mags.size else 1.0
        q = np.real(np.poly(poles / alpha))
        q[-1] *= self.c
        if q.size >= 3:
            q[-2] *= self.b
        return Zpk(zpk.zeros, np.roots(q) * alpha, zpk.gain * self.k)

    @property
    def nominal(self) -> bool:
        return self.k == self.b == self.c == 1.0

    def to_dict(self) -> dict:
        return {'name': self.name, 'duration': self.duration,
                'reference': [list(p) for p in self.reference],
                'load': [list(p) for p in self.load],
                'model': ({'k': self.k, 'b': self.b, 'c': self.c} if self.system is None
                          else 'own system'), 'weight': self.weight}


@dataclass(frozen=True)
class ScenarioSet:
    """Scenarios scored together.

    Attributes
    ----------
    scenarios : tuple of Scenario
        At least one, distinct names.
    combine : {'sum', 'worst'}
        ``'sum'``: ``J = sum w_s J_s / sum w_s``; ``'worst'``: ``J = max_s w_s J_s``. A
        candidate that scores worst in any scenario scores worst.
    name : str
    """

    scenarios: tuple[Scenario, ...]
    combine: str = 'sum'
    name: str = 'custom'

    def __post_init__(self) -> None:
        object.__setattr__(self, 'scenarios', tuple(self.scenarios))
        if not self.scenarios:
            raise ValueError('a scenario set needs at least one scenario')
        if not all(isinstance(s, Scenario) for s in self.scenarios):
            raise ValueError('a scenario set holds Scenario objects')
        names = [s.name for s in self.scenarios]
        if len(set(names)) != len(names):
            raise ValueError(f'scenario names must be distinct, got {names}')
        if self.combine not in COMBINE:
            raise ValueError(f'combine must be one of {COMBINE}, got {self.combine!r}')

    def __len__(self) -> int:
        return len(self.scenarios)

    @property
    def weights(self) -> np.ndarray:
        return np.array([s.weight for s in self.scenarios])

    def combine_costs(self, costs: np.ndarray, worst: float) -> np.ndarray:
        """Combine per-scenario costs ``(S, B)`` into ``(B,)`` (see :attr:`combine`)."""
        c = np.asarray(costs, dtype=float)
        w = self.weights[:, None]
        if self.combine == 'sum':
            j = (w * c).sum(axis=0) / w.sum()
        else:
            j = (w * c).max(axis=0)
        bad = (c >= worst).any(axis=0) | ~np.isfinite(j)
        return np.where(bad, worst, np.minimum(j, worst))

    def with_combine(self, combine: str) -> ScenarioSet:
        return replace(self, combine=combine)

    def to_dict(self) -> dict:
        return {'name': self.name, 'combine': self.combine,
                'scenarios': [s.to_dict() for s in self.scenarios]}


def from_experiment(exp: Experiment, name: str | None = None, **overrides) -> Scenario:
    """The scenario of a paper test (:class:`pmsm_common.paper_tests.Experiment`)."""
    ref, load = [], []
    for t0, r, tl in exp.segments:
        if not ref or ref[-1][1] != r:
            ref.append((t0, r))
        if not load or load[-1][1] != tl:
            load.append((t0, tl))
    kw = {'name': name or f'test{exp.test}', 'reference': tuple(ref), 'load': tuple(load),
          'duration': exp.duration}
    kw.update(overrides)
    return Scenario(**kw)


def paper_scenarios(speed_per_volt: float = DRIVE.speed_per_volt, combine: str = 'sum',
                    duration: float = 1.0, t_step: float = 0.5) -> ScenarioSet:
    """The paper's Tests 1-3 (:func:`pmsm_common.paper_tests.make_experiment`).

    The default timing is shorter than the experiments' (``duration`` 1 s, the second step at
    ``t_step`` 0.5 s instead of 3 s and 1.5 s: the loop is settled long before, and the tune
    simulates a third of the samples); :data:`pmsm_common.paper_tests.DURATION` and
    :data:`pmsm_common.paper_tests.T_STEP` give the experiments' own (set ``'paper_full'``).
    """
    return ScenarioSet(tuple(from_experiment(make_experiment(
        t, speed_per_volt, duration=duration, t_step=t_step)) for t in TESTS),
        combine=combine, name='paper' if (duration, t_step) == (1.0, 0.5) else 'paper_full')


def uncertainty_scenarios(base: ScenarioSet, factors=((0.8, 1.0, 1.0), (1.2, 1.0, 1.0)),
                          weight: float = 1.0) -> ScenarioSet:
    """``base`` plus each of its scenarios on the models perturbed by ``(k, b, c)`` factors
    (default: the gain 20 % off either way)."""
    extra = []
    for k, b, c in factors:
        for s in base.scenarios:
            extra.append(replace(s, name=f'{s.name}_k{k:g}_b{b:g}_c{c:g}', k=s.k * k,
                                 b=s.b * b, c=s.c * c, weight=s.weight * weight))
    return ScenarioSet(base.scenarios + tuple(extra), base.combine, base.name + '+uncertainty')


def held_out_scenarios(speed_per_volt: float = DRIVE.speed_per_volt,
                       duration: float = 1.0, t_half: float = 0.5) -> ScenarioSet:
    """Scenarios the tuner never sees, scored after tuning (:meth:`Tuner.tune`):

    * ``step_3v``: a step from rest to 3 V of speed signal under normal load;
    * ``down_1v``: 2 V, then 1 V at ``t_half``, normal load throughout;
    * ``load_step``: 2 V, the load rises by 1.5 dT at ``t_half`` (a pure disturbance);
    * ``test2_perturbed`` / ``test3_perturbed``: Tests 2 and 3 on a plant with 25 % less
      gain and 20 % more damping (``k = 0.75``, ``b = 1.2``).
    """
    r0 = 2.0 * speed_per_volt
    tn = NORMAL_LOAD
    sc = [
        Scenario('step_3v', ((0.0, 3.0 * speed_per_volt),), ((0.0, tn),), duration),
        Scenario('down_1v', ((0.0, r0), (t_half, 1.0 * speed_per_volt)), ((0.0, tn),),
                 duration),
        Scenario('load_step', ((0.0, r0),), ((0.0, tn), (t_half, tn + 1.5 * LOAD_STEP)),
                 duration),
    ]
    for t in (2, 3):
        exp = make_experiment(t, speed_per_volt, duration=duration, t_step=t_half)
        sc.append(from_experiment(exp, f'test{t}_perturbed', k=0.75, b=1.2))
    return ScenarioSet(tuple(sc), 'sum', 'held_out')


def _scenario_from_doc(doc, speed_per_volt: float, where: str) -> Scenario:
    if not isinstance(doc, dict):
        raise ValueError(f'{where}: a scenario must be a mapping, got {doc!r}')
    known = {'paper', 'name', 'duration', 'reference', 'load', 'model', 'weight', 't_step'}
    unknown = sorted(set(doc) - known)
    if unknown:
        raise ValueError(f'{where}: unknown key {unknown[0]!r} '
                         f'(known: {", ".join(sorted(known))})')
    model = doc.get('model', {}) or {}
    if not isinstance(model, dict) or set(model) - {'k', 'b', 'c'}:
        raise ValueError(f'{where}: model must be a mapping of k, b, c factors, got {model!r}')
    kw = {k: model[k] for k in ('k', 'b', 'c') if k in model}
    for key in ('name', 'duration', 'weight', 'reference', 'load'):
        if key in doc:
            kw[key] = doc[key]
    if 'paper' in doc:
        test = doc['paper']
        timing = {k: doc[k] for k in ('duration', 't_step') if k in doc}
        exp = make_experiment(test, speed_per_volt, **timing)
        kw.pop('duration', None)
        return from_experiment(exp, **kw)
    if 't_step' in doc:
        raise ValueError(f'{where}: t_step is for a paper test')
    if 'reference' not in kw:
        raise ValueError(f'{where}: a scenario needs a reference (or paper: N)')
    if 'name' not in kw:
        raise ValueError(f'{where}: a scenario needs a name')
    return Scenario(**kw)


def load_scenarios(path, speed_per_volt: float = DRIVE.speed_per_volt) -> ScenarioSet:
    """A :class:`ScenarioSet` from a YAML file (format in the module docstring).

    Raises
    ------
    ValueError
        Unreadable file or a bad entry (one line naming the file and the entry).
    """
    import yaml

    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f'cannot read scenario file {path}: '
                         f'{str(exc).splitlines()[0]}') from None
    if not isinstance(doc, dict) or not isinstance(doc.get('scenarios'), list):
        raise ValueError(f'{path}: a scenario file needs a "scenarios:" list')
    unknown = sorted(set(doc) - {'scenarios', 'combine', 'name'})
    if unknown:
        raise ValueError(f'{path}: unknown key {unknown[0]!r}')
    items = []
    for i, entry in enumerate(doc['scenarios']):
        try:
            items.append(_scenario_from_doc(entry, speed_per_volt, f'{path}: scenario {i + 1}'))
        except ValueError as exc:
            msg = str(exc)
            raise ValueError(msg if msg.startswith(str(path)) else
                             f'{path}: scenario {i + 1}: {msg}') from None
    try:
        return ScenarioSet(tuple(items), doc.get('combine', 'sum'),
                           str(doc.get('name', path.stem)))
    except ValueError as exc:
        raise ValueError(f'{path}: {exc}') from None


UNCERTAINTY = '+uncertainty'
"""Suffix of a scenario set name: the set, plus each scenario on the plant with its gain
20 % off either way (``paper+uncertainty``)."""


def resolve_scenarios(spec: str, speed_per_volt: float = DRIVE.speed_per_volt,
                      combine: str | None = None) -> ScenarioSet | None:
    """A set by name (``'paper'``, ``'paper_full'``), a YAML path, or ``''`` / ``'none'``
    (None: the single-step loop of the tuner's ``loop.*``). ``combine`` overrides the set's.
    ``+uncertainty`` after any of them adds each scenario on the plant with 20 % less and 20 %
    more gain (:func:`uncertainty_scenarios`)."""
    if spec in ('', 'none'):
        return None
    if spec.endswith(UNCERTAINTY):
        base = resolve_scenarios(spec[:-len(UNCERTAINTY)], speed_per_volt, combine)
        if base is None:
            raise ValueError(f'scenarios: {spec!r}: no set to add the uncertainty to')
        return uncertainty_scenarios(base)
    if spec == 'paper':
        s = paper_scenarios(speed_per_volt)
    elif spec == 'paper_full':
        s = paper_scenarios(speed_per_volt, duration=DURATION, t_step=T_STEP)
    else:
        p = Path(spec)
        if not p.exists():
            raise ValueError(f'scenarios: {spec!r} is neither a set ({", ".join(SCENARIO_SETS)}'
                             ', none) nor an existing file')
        s = load_scenarios(p, speed_per_volt)
    return s if combine is None else s.with_combine(combine)
