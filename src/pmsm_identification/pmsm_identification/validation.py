"""Model validation (the paper's Figs. 7-10) and the choice of structure.

Every fitted model is simulated against fresh records (step, square, sine inputs) from rest at
the record's first input, and scored per record with

* the fit percent of MATLAB's ``compare`` (normalized root-mean-square error)::

      fit = 100 (1 - ||y - yhat|| / ||y - mean(y)||)

* the sum of absolute error ``SAE = sum_n |y[n] - yhat[n]|`` [output unit x samples] (the
  quantity the paper plots, cumulatively, in Figs. 8 and 10).

Choice with a parsimony rule: structures are visited from the fewest parameters up; the
current choice starts at the smallest, and a larger structure replaces it only when its mean
validation fit exceeds the current one by more than ``tol`` percentage points (default 0.5).
Among structures of the same size the better fit is visited last, so it wins ties of size.

The input delay (``0..max_delay`` samples, default 5: software-timed I/O adds at least one;
and a fitted fractional delay) is chosen by the same rule, first within each structure: a
delay counts as one parameter, so a structure keeps delay 0 unless a delayed fit gains more
than ``tol`` points, and then takes its best delay. The structures, each at its delay, are
then chosen as above (``p2d2`` has as many parameters as ``p3``: the better fit of the two
wins).

With a measured frequency response (``identify(..., frf=...)``, :mod:`.frequency`) the
choice weighs agreement with it where the loop's gain crossover will lie
(:func:`pmsm_identification.frequency.crossover_region`: coherent points whose measured phase
is between -210 and -90 deg): a candidate is *consistent* when its RMS phase error there is
at most ``phase_tol`` (default 5 deg) and its RMS gain error at most ``gain_tol`` (1.5 dB).
The rule above then runs among the consistent candidates only (per structure for the delay,
then across structures); a structure without a consistent candidate is left out, and when
no candidate at all is consistent, the one with the smallest phase error is chosen and the
explanation says so. The validation fit of time records barely sees a delay of a sample or
two; the phase near the crossover, which decides the loop's margin, does. The chosen model's
trusted band, error bound and implied delay come with the result (:func:`model_trust`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .frequency import (
    FrequencyResponse,
    crossover_region,
    error_bound,
    implied_delay,
    relative_error,
    trusted_band,
)
from .nls import DEFAULT_MAX_DELAY, DEFAULT_STRUCTURES, FittedModel, check_data, fit_candidates

__all__ = ['fit_percent', 'sum_abs_error', 'Score', 'FrequencyCheck', 'IdentificationResult',
           'validate', 'choose_model', 'identify', 'frequency_checks', 'model_trust',
           'PHASE_TOL', 'GAIN_TOL', 'MIN_COHERENCE', 'MAX_MODEL_ERROR']

PHASE_TOL = 5.0
"""RMS phase error [deg] around the crossover within which a candidate is consistent."""
GAIN_TOL = 1.5
"""RMS gain error [dB] around the crossover within which a candidate is consistent."""
MIN_COHERENCE = 0.9
"""Least coherence of a measured point the choice and the trusted band use."""
MAX_MODEL_ERROR = 0.3
"""Largest relative model error ``|P_model / H - 1|`` inside the trusted band."""


def fit_percent(y, yhat) -> float:
    """MATLAB ``compare`` fit ``100 (1 - ||y - yhat|| / ||y - mean(y)||)`` [percent]."""
    y = np.asarray(y, float)
    yhat = np.asarray(yhat, float)
    den = float(np.linalg.norm(y - np.mean(y)))
    if den == 0.0:
        return float('-inf')
    return float(100.0 * (1.0 - np.linalg.norm(y - yhat) / den))


def sum_abs_error(y, yhat) -> float:
    """``sum |y - yhat|`` [output unit x samples]."""
    return float(np.sum(np.abs(np.asarray(y, float) - np.asarray(yhat, float))))


@dataclass
class Score:
    """Validation of one model on one record."""

    signal: str
    fit_percent: float
    sae: float
    yhat: np.ndarray = field(repr=False)


@dataclass(frozen=True)
class FrequencyCheck:
    """A model against the measured frequency response around the crossover.

    Attributes
    ----------
    phase_rms_deg, gain_rms_db : float
        RMS phase [deg] and gain [dB] error over the crossover region.
    phase_max_deg : float
        Largest phase error there [deg].
    points : int
        Grid points of the region.
    consistent : bool
        Within ``phase_tol`` and ``gain_tol``.
    """

    phase_rms_deg: float
    gain_rms_db: float
    phase_max_deg: float
    points: int
    consistent: bool

    def as_dict(self) -> dict:
        return {'phase_rms_deg': self.phase_rms_deg, 'gain_rms_db': self.gain_rms_db,
                'phase_max_deg': self.phase_max_deg, 'points': self.points,
                'consistent': self.consistent}


def frequency_checks(models: list[FittedModel], frf: FrequencyResponse, region,
                     phase_tol: float = PHASE_TOL, gain_tol: float = GAIN_TOL
                     ) -> dict[str, FrequencyCheck]:
    """:class:`FrequencyCheck` of each model on the points ``region`` (a mask of the grid)."""
    region = np.asarray(region, dtype=bool)
    out = {}
    w = frf.w[region]
    h = frf.h[region]
    for m in models:
        if not w.size:
            out[m.name] = FrequencyCheck(np.inf, np.inf, np.inf, 0, False)
            continue
        r = m.response(w) / h
        ph = np.degrees(np.angle(r))
        gn = 20.0 * np.log10(np.abs(r))
        prms = float(np.sqrt(np.mean(ph ** 2)))
        grms = float(np.sqrt(np.mean(gn ** 2)))
        out[m.name] = FrequencyCheck(prms, grms, float(np.max(np.abs(ph))), int(w.size),
                                     bool(prms <= phase_tol and grms <= gain_tol))
    return out


def model_trust(frf: FrequencyResponse, model: FittedModel,
                min_coherence: float = MIN_COHERENCE, max_error: float = MAX_MODEL_ERROR
                ) -> dict:
    """Where ``model`` is trusted against the measurement and by how much it may be off:
    ``{'band': [w_lo, w_hi] or None [rad/s], 'error_bound': (M,) on the grid,
    'relative_error': (M,), 'implied_delay_s': delay of the measurement beyond the model's
    delay-free part [s], 'coherence_band': the band by coherence alone}``
    (:func:`pmsm_identification.frequency.trusted_band`, :func:`error_bound`,
    :func:`implied_delay`)."""
    from .nls import frequency_response

    hm = model.response(frf.w)
    band = trusted_band(frf, hm, min_coherence, max_error)
    cband = trusted_band(frf, None, min_coherence)
    h0 = frequency_response(model.num, model.den, model.ts, frf.w, 0.0)
    tau = implied_delay(frf, h0, cband, max_delay=10.0 * model.ts + model.delay_s)
    return {'band': None if band is None else [band[0], band[1]],
            'coherence_band': None if cband is None else [cband[0], cband[1]],
            'error_bound': error_bound(frf, hm), 'relative_error': relative_error(frf, hm),
            'implied_delay_s': tau}


@dataclass
class IdentificationResult:
    """Everything :func:`identify` found.

    Attributes
    ----------
    models : list of FittedModel
    scores : dict
        ``scores[model_name][signal] -> Score``.
    best : str
        Name of the chosen model.
    explanation : str
        Why it was chosen, in one paragraph.
    ts : float [s]
    candidates : list of list of FittedModel
        Per structure its fits at each delay searched (``models`` holds the chosen ones);
        ``scores`` covers them all.
    frf : FrequencyResponse or None
        The measured frequency response the choice used.
    checks : dict
        ``name -> FrequencyCheck`` of every candidate (with ``frf``).
    region : ndarray of bool or None
        The crossover region of the grid the checks used.
    trust : dict
        :func:`model_trust` of the chosen model (with ``frf``).
    """

    models: list[FittedModel]
    scores: dict[str, dict[str, Score]]
    best: str
    explanation: str
    ts: float
    candidates: list[list[FittedModel]] = field(default_factory=list)
    frf: FrequencyResponse | None = None
    checks: dict[str, FrequencyCheck] = field(default_factory=dict)
    region: np.ndarray | None = None
    trust: dict = field(default_factory=dict)

    def model(self, name: str | None = None) -> FittedModel:
        name = self.best if name is None else name
        for m in self.models:
            if m.name == name:
                return m
        raise KeyError(name)

    def mean_fit(self, name: str) -> float:
        s = self.scores[name]
        return float(np.mean([v.fit_percent for v in s.values()])) if s else float('nan')


def validate(models: list[FittedModel], records: dict[str, tuple],
             ts: float | None = None) -> dict[str, dict[str, Score]]:
    """Score each model on each record ``name -> (u, y)`` or ``(u, y, start)``.

    The model is simulated over the whole record from rest at ``u[0]``; the scores (and
    ``Score.yhat``) cover samples ``start:`` (a held-out tail of the estimation record, say).
    """
    out: dict[str, dict[str, Score]] = {}
    for m in models:
        out[m.name] = {}
        for sig, rec in records.items():
            u, y = rec[0], np.asarray(rec[1], float)
            start = int(rec[2]) if len(rec) > 2 else 0
            yhat = m.simulate(u, ts)[start:]
            out[m.name][sig] = Score(sig, fit_percent(y[start:], yhat),
                                     sum_abs_error(y[start:], yhat), yhat)
    return out


def _mean_fit(m: FittedModel, scores: dict[str, dict[str, Score]]) -> float:
    s = scores.get(m.name, {})
    return float(np.mean([v.fit_percent for v in s.values()])) if s else m.fit_percent


def _parsimony(models: list[FittedModel], scores: dict[str, dict[str, Score]], tol: float
               ) -> tuple[FittedModel, list[str]]:
    """The rule: (choice, one note per model visited)."""
    ranked = sorted(models, key=lambda m: (m.structure.n_params, _mean_fit(m, scores)))
    ranked = [m for m in ranked if np.isfinite(_mean_fit(m, scores))]
    if not ranked:
        raise ValueError('no model has a finite validation fit')
    cur = ranked[0]
    notes = [f'{cur.name} {_mean_fit(cur, scores):.2f}%']
    for m in ranked[1:]:
        gain = _mean_fit(m, scores) - _mean_fit(cur, scores)
        same_size = m.structure.n_params == cur.structure.n_params
        if gain > tol or (same_size and gain > 0):
            notes.append(f'{m.name} {_mean_fit(m, scores):.2f}% (+{gain:.2f}, taken)')
            cur = m
        else:
            notes.append(f'{m.name} {_mean_fit(m, scores):.2f}% ({gain:+.2f}, not enough)')
    return cur, notes


def choose_model(models: list[FittedModel], scores: dict[str, dict[str, Score]],
                 tol: float = 0.5) -> tuple[str, str]:
    """Pick a model by mean validation fit with the parsimony rule; returns (name, why)."""
    if not models:
        raise ValueError('no model to choose from')
    cur, notes = _parsimony(models, scores, tol)
    kind = 'mean validation fit' if any(scores.get(m.name) for m in models) else 'estimation fit'
    why = (f'{cur.name} chosen by {kind}; a larger structure must gain more than {tol:g} '
           f'points over the current choice: ' + ', '.join(notes))
    return cur.name, why


def choose_delay(candidates: list[FittedModel], scores: dict[str, dict[str, Score]],
                 tol: float = 0.5) -> tuple[FittedModel, str]:
    """One structure's delay by the parsimony rule (a delay counts as one parameter: a
    delayed fit must gain more than ``tol`` points over delay 0); returns (model, note)."""
    if not candidates:
        raise ValueError('no candidate to choose the delay from')
    if len(candidates) == 1:
        return candidates[0], ''
    cur, _ = _parsimony(candidates, scores, tol)
    zero = next((m for m in candidates if m.delay == 0), None)
    if zero is None or cur is zero:
        return cur, f'{cur.name} (delays 1..{max(m.delay for m in candidates)} no better)'
    gain = _mean_fit(cur, scores) - _mean_fit(zero, scores)
    return cur, f'{cur.name} ({gain:+.2f} over delay 0)'


def _consistent_first(models: list[FittedModel], scores, tol: float,
                      checks: dict[str, FrequencyCheck] | None):
    """The parsimony rule among the candidates consistent with the measurement (all of them
    without ``checks``); (choice, notes, whether the choice is consistent)."""
    if not checks:
        cur, notes = _parsimony(models, scores, tol)
        return cur, notes, None
    ok = [m for m in models if checks[m.name].consistent]
    if ok:
        cur, notes = _parsimony(ok, scores, tol)
        return cur, notes, True
    cur = min(models, key=lambda m: (checks[m.name].phase_rms_deg, m.structure.n_params))
    return cur, [f'{cur.name} {_mean_fit(cur, scores):.2f}%'], False


def identify(u, y, ts: float, validation: dict[str, tuple[np.ndarray, np.ndarray]]
             | None = None, structures=DEFAULT_STRUCTURES, max_delay: int = DEFAULT_MAX_DELAY,
             tol: float = 0.5, min_samples: int = 200, frf: FrequencyResponse | None = None,
             phase_tol: float = PHASE_TOL, gain_tol: float = GAIN_TOL,
             min_coherence: float = MIN_COHERENCE, max_error: float = MAX_MODEL_ERROR,
             fractional: bool = True) -> IdentificationResult:
    """Fit every structure on ``(u, y)`` at each delay, validate on ``validation``, choose the
    delay of each structure and then one structure (module docstring).

    Parameters
    ----------
    u, y : array_like, shape (N,)
        Estimation record (chirp) [V], [output unit], from rest at ``u[0]``.
    ts : float > 0 [s]
    validation : dict, optional
        ``signal name -> (u, y)`` fresh records (or ``(u, y, start)``: scored from sample
        ``start`` on, simulated from the record's start); without it the choice uses the estimation
        fit (and says so).
    structures : sequence of str
        A name with a delay (``p2d1``) fixes that structure's delay.
    max_delay : int >= 0 [samples]
        Input delays searched, ``0..max_delay`` (0: none).
    tol : float [percentage points]
        Parsimony margin.
    frf : FrequencyResponse, optional
        The measured frequency response (module docstring: the candidates consistent with it
        around the crossover are chosen from).
    phase_tol, gain_tol : float [deg], [dB]
        Consistency tolerances.
    min_coherence, max_error : float
        For the crossover region and the trusted band (:func:`model_trust`).
    fractional : bool
        Also fit each structure's delay as a continuous parameter
        (:func:`pmsm_identification.nls.fit_candidates`).
    """
    cands = fit_candidates(u, y, ts, structures, max_delay=max_delay, min_samples=min_samples,
                           fractional=fractional)
    records = {}
    for sig, rec in (validation or {}).items():
        uv, yv = check_data(rec[0], rec[1], min_samples=min(min_samples, 20),
                            min_input_span=0.0, what=f'validation record {sig!r}')
        records[sig] = (uv, yv, *rec[2:])
    every = [m for cs in cands for m in cs]
    scores = validate(every, records, ts)
    checks, region = None, None
    if frf is not None:
        region = crossover_region(frf, min_coherence=min_coherence)
        checks = frequency_checks(every, frf, region, phase_tol, gain_tol)
    if not checks:
        picks = [choose_delay(cs, scores, tol) for cs in cands]
        models = [m for m, _ in picks]
        best, why = choose_model(models, scores, tol)
        notes = [n for _, n in picks if n]
        if notes:
            why += ('. Delays by the same rule (a delay is one parameter): ' + ', '.join(notes))
        return IdentificationResult(models, scores, best, why, float(ts), cands)
    # with the measurement: the consistent candidates first, per structure, then across
    models, dnotes = [], []
    for cs in cands:
        m, _, ok = _consistent_first(cs, scores, tol, checks)
        models.append(m)
        c = checks[m.name]
        dnotes.append(f'{m.name} ({c.phase_rms_deg:.1f} deg, {c.gain_rms_db:.2f} dB'
                      + ('' if ok else ', none of its delays consistent') + ')')
    cur, notes, ok = _consistent_first(models, scores, tol, checks)
    kind = 'mean validation fit' if records else 'estimation fit'
    npts = int(np.count_nonzero(region))
    w_reg = frf.w[region]
    where = (f'{w_reg.min():.4g}..{w_reg.max():.4g} rad/s, {npts} points' if npts else
             'no points')
    if ok:
        why = (f'{cur.name} chosen by {kind} among the candidates that agree with the measured '
               f'frequency response around the crossover ({where}: RMS phase error <= '
               f'{phase_tol:g} deg, gain error <= {gain_tol:g} dB); a larger structure must gain '
               f'more than {tol:g} points over the current choice: ' + ', '.join(notes))
    else:
        why = (f'{cur.name} chosen by the smallest phase error around the crossover ({where}): '
               f'no candidate agrees with the measured frequency response within '
               f'{phase_tol:g} deg and {gain_tol:g} dB')
    why += '. Per structure, the delay chosen the same way (RMS phase, gain error): ' + \
        ', '.join(dnotes)
    res = IdentificationResult(models, scores, cur.name, why, float(ts), cands, frf=frf,
                               checks=checks, region=region)
    res.trust = model_trust(frf, cur, min_coherence, max_error)
    return res
