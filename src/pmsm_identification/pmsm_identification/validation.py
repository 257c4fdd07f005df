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

The input delay (``0..max_delay`` samples, default 5: software-timed I/O adds at least one)
is chosen by the same rule, first within each structure: a delay counts as one parameter,
so a structure keeps delay 0 unless a delayed fit gains more than ``tol`` points, and then
takes its best delay. The structures, each at its delay, are then chosen as above (``p2d2``
has as many parameters as ``p3``: the better fit of the two wins).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .nls import DEFAULT_MAX_DELAY, DEFAULT_STRUCTURES, FittedModel, check_data, fit_candidates

__all__ = ['fit_percent', 'sum_abs_error', 'Score', 'IdentificationResult', 'validate',
           'choose_model', 'identify']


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
    """

    models: list[FittedModel]
    scores: dict[str, dict[str, Score]]
    best: str
    explanation: str
    ts: float
    candidates: list[list[FittedModel]] = field(default_factory=list)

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


def identify(u, y, ts: float, validation: dict[str, tuple[np.ndarray, np.ndarray]]
             | None = None, structures=DEFAULT_STRUCTURES, max_delay: int = DEFAULT_MAX_DELAY,
             tol: float = 0.5, min_samples: int = 200) -> IdentificationResult:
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
    """
    cands = fit_candidates(u, y, ts, structures, max_delay=max_delay, min_samples=min_samples)
    records = {}
    for sig, rec in (validation or {}).items():
        uv, yv = check_data(rec[0], rec[1], min_samples=min(min_samples, 20),
                            min_input_span=0.0, what=f'validation record {sig!r}')
        records[sig] = (uv, yv, *rec[2:])
    scores = validate([m for cs in cands for m in cs], records, ts)
    picks = [choose_delay(cs, scores, tol) for cs in cands]
    models = [m for m, _ in picks]
    best, why = choose_model(models, scores, tol)
    notes = [n for _, n in picks if n]
    if notes:
        why += ('. Delays by the same rule (a delay is one parameter): ' + ', '.join(notes))
    return IdentificationResult(models, scores, best, why, float(ts), cands)
